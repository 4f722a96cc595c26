# Worlds of the PyBullet simulator, hand-drawn Gazebo SDF 1.6 files in this folder.
#
# <world name>:             name used to pick a world (e.g. the `world` launch argument)
#   file:         the .world file, relative to worlds/ (its models come from worlds/models/)
#   spawn: [x, y, yaw]      where the robot starts: metres and radians in the world
#                           frame (x east, y north, yaw from +x counter-clockwise);
#                           a free spot at least 0.6 m from any geometry
#   description:  one line about the world
#
# Every world has a mapping route in config/routes/<world name>.yaml that starts
# at the spawn pose.

obstacles:
  file: obstacles.world
  spawn: [-4.1, -4.1, 0.0]
  description: Open 10 m x 10 m space enclosed by four walls with nine obstacles (boxes, a rotated box, cylinders, an L shape).

rooms:
  file: rooms.world
  spawn: [1.3, 1.7, 0.0]
  description: Two furnished rooms (6.85 m x 5.85 m each) joined by a 1.1 m doorway; tables, chairs, bookshelves with recesses, desks, sofa, bed, wardrobes.

willow_garage:
  file: willow_garage.world
  spawn: [13.0, 21.5, 3.141593]
  description: Simplified hand-drawn floor plan of the Willow Garage office (54 m x 59 m) with corridors, rooms and two big open areas.

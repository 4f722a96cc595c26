# Round room A, through the doorway, round room B and back through the doorway (about 32 m); waypoints in the world frame, metres.
world: rooms
waypoints:
  - [1.3, 1.7]     # start at the spawn pose (room A, south-west, between wardrobe and table)
  - [5.3, 1.7]     # room A: between the sofa and the table
  - [5.3, 3.0]     # in front of the doorway
  - [8.0, 3.0]     # through the doorway into room B
  - [8.0, 4.2]     # room B: west of the dining table
  - [11.3, 4.2]    # between the wardrobe / bed and the table
  - [12.7, 3.0]    # between the bed and the desk
  - [11.3, 1.3]    # past the desk
  - [8.0, 1.3]     # along the bookshelf
  - [8.0, 3.0]     # back in front of the doorway
  - [5.3, 3.0]     # through the doorway into room A
  - [5.3, 4.1]     # room A: east of the table
  - [1.3, 4.1]     # between the table and the desk, to the bookshelves
  - [1.3, 1.7]     # back to the start

# Loop round the open space and between its obstacles (about 44 m); waypoints in the world frame, metres.
world: obstacles
waypoints:
  - [-4.1, -4.1]   # start at the spawn pose (south-west corner)
  - [4.1, -4.1]    # along the south wall
  - [4.1, 4.1]     # along the east wall
  - [-4.1, 4.1]    # along the north wall
  - [-4.1, 1.3]    # down the west wall
  - [1.3, 1.3]     # inner lane north of the pillar
  - [1.3, -1.3]    # inner lane east of the pillar
  - [-1.3, -1.3]   # inner lane south of the pillar
  - [-1.3, -4.1]   # between the L-shape and the bucket
  - [-4.1, -4.1]   # back to the start

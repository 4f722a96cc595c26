"""ndt2d_mapping: 2D laser mapping with the Normal Distributions Transform.

Layout (only ``nodes`` imports rospy):
  geometry, scan, ndt, mapfile, occupancy, metrics, viz  - the numpy core
  sim                                                    - the PyBullet simulator core
  nodes                                                  - the ROS nodes and conversions
"""
__version__ = "0.1.0"

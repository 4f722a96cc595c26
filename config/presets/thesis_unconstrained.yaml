# The thesis's first map (Fig. 3.6-3.8): no constraints.  Overrides of the defaults
# (default.yaml lists every parameter with its meaning).
# Every scan is used with the latest odometry; a cell's direction is the line through
# its extreme points; sigma is the mean of the previous and the new fit; a cell is
# parametrised once it holds 2 points (the minimum for a line).
# Expected: walls and objects doubled where the robot turned while scanning.

# The poses given are trusted (no SLAM: the thesis had none).
backend: known_poses
cells:
  # The line through the points of smallest and largest x.
  line_fit: extreme_points
  # Fit the points gathered since the last fit, delete them; sigma = (old + new) / 2.
  cell_update: thesis
  # A line needs two points.
  min_points: 2
  # One Gaussian per cell, as in the thesis.
  split_mixed_cells: false
frontend:
  # The latest odometry for the whole scan, as the thesis did.
  pose_source: odom

# The thesis's second map (Fig. 3.9-3.10): constraints added.  Overrides of the defaults
# (default.yaml lists every parameter with its meaning).
# No map building while the robot rotates; the direction from a least-squares line
# (eq. 3.5) over all points of the cell; a cell is parametrised only once it holds at
# least 10 points.  sigma is still the mean of the previous and the new fit.

backend: known_poses
cells:
  # Regression line y = a x + b, (b, a) = (X^T X)^-1 X^T y, beta = atan(a).
  line_fit: least_squares
  # Fit the points gathered since the last fit, delete them; sigma = (old + new) / 2.
  cell_update: thesis
  # At least 10 points per fit.
  min_points: 10
  split_mixed_cells: false
frontend:
  # The latest odometry for the whole scan, as the thesis did.
  pose_source: odom
  # Scans taken while |angular speed| > gating_angular_speed (0.05 rad/s: heading
  # corrections while driving straight stay below) are skipped.
  gating: no_rotation

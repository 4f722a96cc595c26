# The thesis's third and best map (Fig. 3.11-3.12): scanning only while standing still.
# Overrides of the defaults (default.yaml lists every parameter with its meaning).
# Map building only while the robot does not move; mean, sigma and beta drawn as the
# arithmetic mean of the cell's last 5 parametrisations.  Drive the route with
# stop-and-scan (drive_route ~stop_and_scan:=true); every stop costs mapping time.

backend: known_poses
cells:
  # Regression line y = a x + b (kept from the second map).
  line_fit: least_squares
  # Each fit uses the points since the last fit; drawn = mean of the last window_size (5) fits.
  cell_update: window
  # At least 10 points per fit (kept from the second map).
  min_points: 10
  split_mixed_cells: false
frontend:
  # The latest odometry for the whole scan (harmless when standing still).
  pose_source: odom
  # Only scans taken while standing still are used: below 0.02 rad/s and 0.01 m/s.
  gating: stationary_only
  gating_angular_speed: 0.02

# The thesis's third and best map (Fig. 3.11-3.12): scanning only while standing still.
# Map building only while the robot does not move; mean, sigma and beta drawn as the
# arithmetic mean of the cell's last 5 parametrisations.  Drive the route with
# stop-and-scan (drive_route ~stop_and_scan:=true); every stop costs mapping time.

# Side of the square cells [m].
cell_size: 0.5
# Regression line y = a x + b (kept from the second map).
line_fit: least_squares
# Each fit uses the points since the last fit; drawn = mean of the last window_size fits.
cell_update: window
# The last 5 parametrisations.
window_size: 5
# At least 10 points per fit (kept from the second map).
min_points: 10
# Covariance floor on every sigma [m] (not in the thesis).
min_stddev: 0.01
# Points beyond this [m] are refused.
max_extent: 2000.0
# The latest odometry for the whole scan (harmless when standing still).
pose_source: odom
# Only scans taken while standing still are used.
gating: stationary_only
# Below these the robot counts as standing still [rad/s, m/s].
gating_angular_speed: 0.02
gating_linear_speed: 0.01
# Semi-axes 3 sigma.
ellipse_sigma: 3.0
max_range: .inf

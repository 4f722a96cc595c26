# The thesis's second map (Fig. 3.9-3.10): constraints added.
# No map building while the robot rotates; the direction from a least-squares line
# (eq. 3.5) over all points of the cell; a cell is parametrised only once it holds at
# least 10 points.  sigma is still the mean of the previous and the new fit.

# Side of the square cells [m].
cell_size: 0.5
# Regression line y = a x + b, (b, a) = (X^T X)^-1 X^T y, beta = atan(a).
line_fit: least_squares
# Fit the points gathered since the last fit, delete them; sigma = (old + new) / 2.
cell_update: thesis
# Unused by cell_update: thesis.
window_size: 5
# At least 10 points per fit.
min_points: 10
# Covariance floor on every sigma [m] (not in the thesis).
min_stddev: 0.01
# Points beyond this [m] are refused.
max_extent: 2000.0
# The latest odometry for the whole scan, as the thesis did.
pose_source: odom
# Scans taken while |angular speed| > gating_angular_speed are skipped.
gating: no_rotation
# [rad/s]: faster counts as rotating (heading corrections while driving straight stay below).
gating_angular_speed: 0.05
# Unused by gating: no_rotation [m/s].
gating_linear_speed: 0.01
# Semi-axes 3 sigma.
ellipse_sigma: 3.0
max_range: .inf

# The thesis's first map (Fig. 3.6-3.8): no constraints.
# Every scan is used with the latest odometry; a cell's direction is the line through
# its extreme points; sigma is the mean of the previous and the new fit; a cell is
# parametrised once it holds 2 points (the minimum for a line).
# Expected: walls and objects doubled where the robot turned while scanning.

# Side of the square cells [m].
cell_size: 0.5
# The line through the points of smallest and largest x.
line_fit: extreme_points
# Fit the points gathered since the last fit, delete them; sigma = (old + new) / 2.
cell_update: thesis
# Unused by cell_update: thesis.
window_size: 5
# A line needs two points.
min_points: 2
# Covariance floor on every sigma [m] (not in the thesis; only so that every cell can
# be drawn and matched against).
min_stddev: 0.01
# Points beyond this [m] are refused.
max_extent: 2000.0
# The latest odometry for the whole scan, as the thesis did.
pose_source: odom
# Every scan is used.
gating: none
gating_angular_speed: 0.05
gating_linear_speed: 0.01
# Semi-axes 3 sigma.
ellipse_sigma: 3.0
max_range: .inf

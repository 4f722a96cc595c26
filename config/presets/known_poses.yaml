# Known poses: the map exactly as good as the poses it is given (no scan matching).
# For poses that are already right: a simulator's true pose, a log corrected by a SLAM
# back end, a motion-capture system.  This was the package's default before SLAM; every
# key may be overridden by a parameter of the data_handle node (same name).
#
# What it changes from the thesis, and why (the thesis summary's "Known weaknesses
# worth fixing"):
# - pose per ray from tf at the ray's own time, so scans taken while driving and
#   turning land where they were taken (the thesis's doubled walls came from using the
#   latest odometry for a whole 0.1 s sweep);
# - exact cell statistics (running n, sum p, sum p p^T of every point ever seen)
#   instead of averaging sigma with the previous fit or the last five fits;
# - the direction from the covariance's eigenvectors, which has no singularity at
#   vertical walls (y = a x + b cannot represent them).

# ---------------------------------------------------------------- cells
# Side of the square cells [m] (thesis: 0.5).
cell_size: 0.5
# How a cell's direction is found: pca (major eigenvector of the covariance) |
# least_squares (regression line y = a x + b, eq. 3.5) | extreme_points (the line
# through the points of smallest and largest x; needs cell_update thesis or window).
line_fit: pca
# What a cell keeps: exact (running sums of all points: exact mean and covariance) |
# thesis (fit the points since the last fit, forget them, sigma = mean of old and new) |
# window (fit as thesis; mean, sigma, beta = mean of the last window_size fits).
cell_update: exact
# Fits averaged by cell_update: window (thesis: 5).
window_size: 5
# Points a cell needs before it is parametrised and drawn (thesis: 2, then 10).
min_points: 5
# Covariance floor: every standard deviation used for drawing and matching is at
# least this [m] (the laser's range noise), so collinear points stay drawable.
min_stddev: 0.01
# Points with |x| or |y| beyond this [m] are refused, so garbage cannot exhaust memory.
max_extent: 2000.0
# A cell whose points lie on separate objects (two chair legs) or on a corner has its
# one Gaussian's mean in the empty space between them: true draws such a "mixed" cell -
# its mean outside the 3-sigma ellipse of each of its quarters, or over 3 times as thick
# across as its quarters - as its quarters (0.25 m) instead.  Needs cell_update exact
# (README, "Mixed cells").
split_mixed_cells: true

# ---------------------------------------------------------------- pipeline
# Where each ray's laser pose comes from: tf (the pose at the ray's own time,
# stamp + i * time_increment, interpolated from tf) | odom (the thesis: the latest
# odometry when the scan is processed, for the whole scan).
pose_source: tf
# Which scans are used, judged from odometry over the sweep: none | no_rotation
# (skip scans while |angular speed| > gating_angular_speed) | stationary_only (also
# skip while |linear speed| > gating_linear_speed).
gating: none
# Below these the robot counts as not rotating / standing still [rad/s, m/s].
gating_angular_speed: 0.05
gating_linear_speed: 0.01
# Ellipses are drawn with semi-axes k * sigma (thesis: 3; 2 left gaps between cells).
ellipse_sigma: 3.0
# Ranges beyond this are not used [m] (.inf: every valid range up to range_max).
max_range: .inf

# ---------------------------------------------------------------- SLAM
# Off: the poses (odometry, tf, a log's pose fields) are trusted as they are.
scan_matching: false
loop_closure: false

# The default mapping preset: SLAM.  The odometry is corrected by NDT scan matching
# against a local map of recent keyframes, keyframes form a pose graph with loop
# closures (GTSAM ISAM2), and the map is every keyframe's points at its optimised pose.
# On top of the cell model that improves on every variant of the thesis (the preset
# known_poses is the same without SLAM).  Every key may be overridden by a parameter
# of the data_handle node (same name).
#
# What the cells change from the thesis, and why (the thesis summary's "Known
# weaknesses worth fixing"):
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
# De-skewing with smoothed motion [s]: > 0 takes a sweep's motion (what straightens a
# scan taken while moving) from local linear fits of the odometry over the sweep +-
# half this window, instead of the odometry's own wobble within 0.1 s; 0: as measured
# (default).  On replayed demos 0.3 took the keyframe edges' heading error from 0.11 to
# 0.06 deg RMS, but the maps did not improve, and live at 12x the extra tf lookups
# made the mapper drop 3-8 % of the scans (README, "The presets").  (0 to 2.)
deskew_window: 0.0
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

# ---------------------------------------------------------------- SLAM: scan matching
# Correct the odometry by matching each scan to the local map (false: trust the poses).
scan_matching: true
# Scans after less motion than this since the last matched one (by odometry) are not
# matched: the odometry carries the pose from there [m, rad] (default 0.1, 0.035).
match_min_distance: 0.1
match_min_angle: 0.035
# Scan points are thinned to one per this square before matching [m] (default 0.1) ...
match_resolution: 0.1
# ... and to at most this many points (default 400).
match_max_points: 400
# NDT levels, coarse to fine: cell sizes of the local map's normal distributions [m]
# (default [1.0, 0.5]; each with four grids offset by half a cell).
match_cell_sizes: [1.0, 0.5]
# A match needs this share of its points within 3 sigma of a cell, else the
# odometry is kept and the scan counted as failed (default 0.35).
match_min_overlap: 0.35
# A direction constrained less than this fraction of the best-constrained one (a
# corridor's axis) is degenerate: the odometry is kept along it (default 0.04).
degeneracy_ratio: 0.04
# A sweeping laser's keyframes: also estimate a yaw-rate error of the motion the scan
# was de-skewed with (odometry whose heading wobbles within one sweep bends the scan)
# and remove it before the points join the map (default false: measured on Willow
# Garage it halves the keyframes' heading error with wobbly odometry, but adds
# 0.01 deg of noise with smooth odometry, and the maps' scores did not improve).
skew_correction: false
# The odometry prediction's uncertainty, the prior of each match: a base standard
# deviation [m, rad] (default 0.03, 0.0175) ...
prediction_stddev_xy: 0.03
prediction_stddev_yaw: 0.0175
# ... growing with the motion: sigma_xy += this x distance [m/m] (default 0.1),
# sigma_yaw += this x rotation [rad/rad] (default 0.1) + this x distance [rad/m]
# (default 0.035, 2 deg per metre).
odometry_error_distance: 0.1
odometry_error_rotation: 0.1
odometry_error_yaw_per_metre: 0.035
# Without odometry (a laser-only bag or log): constant velocity, with this standard
# deviation [m, rad] (default 0.3, 0.175).
no_odometry_stddev_xy: 0.3
no_odometry_stddev_yaw: 0.175

# ---------------------------------------------------------------- SLAM: keyframes
# A new keyframe after this much travel or turn since the last one [m, rad]
# (default 0.5, 0.35).
keyframe_distance: 0.5
keyframe_angle: 0.35
# A keyframe keeps its scan thinned to one point per this square [m] (default 0.05) ...
keyframe_resolution: 0.05
# ... and at most this many points: at most 8 x this + 56 bytes per keyframe (default 1000).
keyframe_max_points: 1000
# The edge between consecutive keyframes in the pose graph: the match's covariance plus
# this standard deviation [m, rad] (default 0.003, 0.001).  Loop closures get the
# matcher's larger 0.01 m / 0.004 rad for NDT's bias, which consecutive keyframes,
# matched against the same local map, share, so it cancels in their relative pose.
keyframe_edge_stddev_xy: 0.003
keyframe_edge_stddev_yaw: 0.001
# The local map that scans are matched to: the last this many keyframes (default 15) ...
local_map_keyframes: 15
# ... within this distance of the robot; farther scan points are mapped but not matched
# (bounds the matcher's memory whatever the ranges) [m] (default 50).
local_map_radius: 50.0

# ---------------------------------------------------------------- SLAM: loop closure
# Search for loop closures (old keyframes the robot is back at) (default true).
loop_closure: true
# Only keyframes at least this far back along the path are candidates [m] (default 10).
loop_min_travel: 10.0
# Candidates lie within this radius of the current estimate [m] (default 1.5) ...
loop_search_radius: 1.5
# ... plus this x the path travelled since the robot last closed a loop [m/m] (default 0.05) ...
loop_drift_rate: 0.05
# ... at most this [m] (default 8).  The correlative search covers the same window.
loop_max_search_radius: 8.0
# Headings searched around the estimate [rad] (default 0.436, 25 deg).
loop_search_yaw: 0.436
# Keyframes between two searches (default 3).
loop_search_interval: 3
# Keyframes around a candidate that form its submap (default 10) ...
loop_submap_keyframes: 10
# ... and the current keyframes matched against it (default 5).
loop_query_keyframes: 5
# A closure needs this share of the query within 3 sigma of the submap (default 0.55) ...
loop_min_overlap: 0.55
# ... and no other place (1 m or 10 deg away) scoring above this fraction of the best
# (default 0.9): a corridor or a row of identical rooms is not a place.
loop_max_ambiguity: 0.9
# Robust kernel of loop edges, so that one wrong closure cannot fold the map:
# cauchy | huber | none (default cauchy).
loop_kernel: cauchy

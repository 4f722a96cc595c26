# The default preset: SLAM.  The odometry is corrected by NDT scan matching against a
# local map of recent keyframes, keyframes form a pose graph with loop closures (GTSAM
# ISAM2), and the map is every keyframe's points at its optimised pose.  Every other
# preset is a file of overrides of these values; every key may also be set per run
# (build_map --set section.key=value) or as a private parameter of the data_handle node
# (~section/key; the node section's keys directly under ~).
#
# GENERATED from the code's defaults (python -m ndt2d_mapping.presets --write); a test
# checks that it agrees.  Edit the defaults in the code, not here.
# the preset these settings came from (recorded in map files)
preset: default
# slam: correct the odometry by scan matching, keyframes in a pose graph with loop closure
# | known_poses: trust the poses given (the thesis's setting) (slam | known_poses)
backend: slam

# ----------------------------------------------------------------------------
# NDT cells: what a cell keeps and how it is drawn (ndt/cells.py)
cells:
  # side of the square cells (thesis: 0.5) [m]
  cell_size: 0.5
  # how a cell's direction is found: the major eigenvector of the covariance, the
  # regression line y = a x + b (eq. 3.5), or the line through the points of smallest and
  # largest x (needs cell_update thesis or window) (pca | least_squares | extreme_points)
  line_fit: pca
  # what a cell keeps: the running sums of every point (exact mean and covariance) | the
  # thesis's fit of the points since the last fit, sigma averaged with the previous one |
  # the mean of the last window_size fits (exact | thesis | window)
  cell_update: exact
  # fits averaged by cell_update window (thesis: 5)
  window_size: 5
  # points a cell needs before it is parametrised and drawn (thesis: 2, then 10)
  min_points: 5
  # covariance floor: every standard deviation used for drawing and matching is at least
  # this (the laser's range noise), so collinear points stay drawable [m]
  min_stddev: 0.01
  # points with |x| or |y| beyond this are refused, so garbage cannot exhaust memory [m]
  max_extent: 2000.0
  # a cell whose points lie on separate objects (two chair legs) or on a corner is drawn as
  # its four quarters (needs cell_update exact)
  split_mixed_cells: true
  # ellipses are drawn with semi-axes k sigma (thesis: 3)
  ellipse_sigma: 3.0

# ----------------------------------------------------------------------------
# which scans are used and with what laser poses (frontend.py)
frontend:
  # where each ray's laser pose comes from: tf (the pose at the ray's own time, stamp + i
  # time_increment, interpolated) | odom (the thesis: the latest odometry for the whole
  # scan) (tf | odom)
  pose_source: tf
  # de-skewing with smoothed motion: > 0 takes a sweep's motion from local linear fits of
  # the odometry over the sweep +- half this window (0: as measured; 0.2 to 2) [s]
  deskew_window: 0.0
  # which scans are used, judged from the odometry over the sweep: all | not while rotating
  # faster than gating_angular_speed | only while standing still (none | no_rotation |
  # stationary_only)
  gating: none
  # slower than this counts as standing still [m/s]
  gating_linear_speed: 0.01
  # slower than this counts as not rotating [rad/s]
  gating_angular_speed: 0.05
  # ranges beyond this are not used (.inf: every valid range up to the laser's range_max)
  # [m]
  max_range: .inf
  # scans whose laser plane leans more than this from the map's plane are skipped (a robot
  # on a ramp or tipping) [rad]
  max_tilt: 0.08726646259971647
  # odometry messages further apart than this (m or rad) are reported as a jump
  max_odom_jump: 0.5

# ----------------------------------------------------------------------------
# SLAM and localization: the odometry prior of each match (slam/motion.py)
motion:
  # base standard deviation of a prediction ... [m]
  stddev_xy: 0.03
  # ... and of its heading [rad]
  stddev_yaw: 0.017453292519943295
  # sigma_xy grows by this times the distance moved [m/m]
  xy_per_metre: 0.1
  # sigma_yaw grows by this times the rotation ... [rad/rad]
  yaw_per_radian: 0.1
  # ... plus this times the distance moved [rad/m]
  yaw_per_metre: 0.03490658503988659
  # without odometry (a laser-only log or bag): constant velocity, with this standard
  # deviation ... [m]
  no_odometry_stddev_xy: 0.3
  # ... and this [rad]
  no_odometry_stddev_yaw: 0.17453292519943295
  # ... and, besides, the hypotheses of the last step once more and of standing still, with
  # this prior weight against the constant velocity's 1 (a tie goes to the constant
  # velocity)
  no_odometry_alternative_weight: 0.7
  # ... and the search covers at least this heading either side (between two scans of a log
  # thinned by distance a robot may have turned any amount) [rad]
  no_odometry_window_yaw: 3.141592653589793
  # learn the prior's width from the matches' innovations (the coefficients above are then
  # its floor)
  adaptive: true
  # the learnt width starts at this times the floor (wide: nothing is known of the odometry
  # yet)
  initial_scale: 3.0
  # ... and never exceeds this times it
  max_scale: 30.0
  # weight of each new innovation in the running mean (about 1/rate matches of memory)
  learning_rate: 0.05

# ----------------------------------------------------------------------------
# SLAM and localization: NDT scan matching (slam/matcher.py)
matcher:
  # NDT levels of the local map, coarse to fine: cell sizes (each with `grids` grids offset
  # by half a cell) [m]
  cell_sizes: [1.0, 0.5]
  # overlapping grids per level (1, 2 or 4)
  grids: 4
  # points a local-map cell needs
  min_cell_points: 3
  # floor on a local-map cell's sigma at the finest level [m]
  min_stddev: 0.02
  # floor on sigma at the coarser levels, times their cell size
  coarse_stddev_ratio: 0.1
  # share of the uniform outlier term in a point's score (PCL's)
  outlier_ratio: 0.55
  # Newton iterations per level
  max_iterations: 30
  # a step that moves less than this ... [m]
  translation_tolerance: 0.0005
  # ... and turns less than this ends the iterations [rad]
  rotation_tolerance: 0.0005
  # largest translation of one iteration [m]
  max_translation_step: 0.3
  # largest rotation of one iteration [rad]
  max_rotation_step: 0.15
  # a direction constrained less than this fraction of the best-constrained one (a
  # corridor's axis) is degenerate: the prediction is kept along it
  degeneracy_ratio: 0.04
  # fewer scan points than this: no match
  min_points: 20
  # a match needs this share of its points within 3 sigma of a cell, else the prediction is
  # kept and the scan counted as failed
  min_overlap: 0.35
  # sigma added to a match's covariance for NDT's own bias [m, rad]
  covariance_floor: [0.01, 0.004]
  # heading step of a rotation search [rad]
  yaw_search_step: 0.08726646259971647
  # point-to-line refinement iterations after NDT (0: none)
  line_iterations: 5
  # cells whose eigenvalue ratio is below this are lines
  line_flatness: 0.1
  # Cauchy scale of a point's distance to its line [m]
  line_scale: 0.05
  # refinements larger than this are not trusted [m, rad]
  line_max_correction: [0.05, 0.017453292519943295]
  # scan points are thinned to one per this square before matching [m]
  query_resolution: 0.1
  # ... and to at most this many points
  query_max_points: 400
  # scans after less motion than this since the last matched one (by odometry) ... [m]
  min_distance: 0.1
  # ... and less turn than this are not matched: the odometry carries the pose [rad]
  min_angle: 0.03490658503988659
  # a sweeping laser's keyframes: also estimate a yaw-rate error of the motion the scan was
  # de-skewed with and remove it before the points join the map
  skew_correction: false
  # correlative search: the likelihood raster's pixel (the finest translation step) [m]
  search_resolution: 0.1
  # ... its coarse levels (the coarsest step is 2^levels pixels)
  search_levels: 2
  # ... the likelihood's standard deviation around a map point [m]
  search_sigma: 0.1
  # ... the raster covers the local map this far around the robot [m]
  search_radius: 30.0
  # ... scan points scored (a subset of the matched ones)
  search_points: 150
  # ... translation window around the prediction: at least, at most [m]
  search_window_xy: [0.5, 2.0]
  # ... heading window: at least, at most [rad]
  search_window_yaw: [0.4363323129985824, 3.141592653589793]
  # a scan seeing new ground is registered on the points where the map is known
  # (min_overlap of them) with odometry too, not only without (where a failed match leaves
  # only a guess)
  partial_overlap_with_odometry: false
  # ... between them, this many standard deviations of the motion prior (translation,
  # heading)
  search_window_sigmas: [3.0, 3.0]
  # ... its best distinct poses refined by NDT (the best refined one wins) ...
  search_refine: 3
  # ... poses this far apart in translation or heading being distinct (other hypotheses)
  # [m, rad] ...
  search_distinct: [0.5, 0.08726646259971647]
  # ... those scoring at least this fraction of the best
  search_refine_within: 0.0
  # NDT refines a searched pose under the motion prior this many times wider in standard
  # deviation (the search has bounded the pose already)
  search_refine_prior: 2.0
  # a best score below this fraction of the recent good matches' widens the window (twice
  # as large, up to its maximum) and searches again
  search_widen_below: 0.6
  # a match is accepted only if its correlative score weighed by the prior reaches this
  # fraction of the recent good matches' scores
  search_min_posterior: 0.3
  # scores are weighed by the heavy-tailed (1 + m^2 / 3)^(-3 / k^2), m the Mahalanobis
  # distance to the prediction under the motion prior: this k (larger: a weaker prior)
  search_prior_softness: 3.0

# ----------------------------------------------------------------------------
# SLAM: keyframes and the local map (slam/keyframes.py)
keyframes:
  # a new keyframe after this much travel since the last one ... [m]
  distance: 0.5
  # ... or this much turn [rad]
  angle: 0.35
  # a keyframe keeps its scan thinned to one point per this square ... [m]
  resolution: 0.05
  # ... and at most this many points (at most 8 x this + 56 bytes a keyframe)
  max_points: 1000
  # the edge between consecutive keyframes: the match's covariance plus this (loop closures
  # get the matcher's larger covariance_floor for NDT's bias, which consecutive keyframes
  # share, so it cancels in their relative pose) [m]
  edge_stddev_xy: 0.003
  # ... and this [rad]
  edge_stddev_yaw: 0.001
  # the local map that scans are matched to: the last this many keyframes ...
  local_map_keyframes: 15
  # ... within this distance of the robot; farther scan points are mapped but not matched
  # [m]
  local_map_radius: 50.0

# ----------------------------------------------------------------------------
# SLAM: loop closure (slam/loop_closure.py)
loop_closure:
  # search for loop closures (old keyframes the robot is back at)
  enabled: true
  # only keyframes at least this far back along the path are candidates [m]
  min_travel: 10.0
  # candidates lie within this radius of the current estimate ... [m]
  search_radius: 1.5
  # ... plus this times the path travelled since the robot last closed a loop ... [m/m]
  drift_rate: 0.05
  # ... at most this; the correlative search covers the same window [m]
  max_search_radius: 8.0
  # headings searched around the estimate [rad]
  search_yaw: 0.4363323129985824
  # heading step of the correlative search [rad]
  yaw_step: 0.03490658503988659
  # keyframes around a candidate that form its submap ...
  submap_keyframes: 10
  # ... and the current keyframes matched against it
  query_keyframes: 5
  # keyframes between two searches
  search_interval: 3
  # keyframes after an accepted closure before the next search
  closed_interval: 10
  # candidates verified per search
  max_candidates: 2
  # a closure needs its refined pose's correlative score (the likelihood of the query's
  # points near the submap) to reach this ...
  min_overlap: 0.55
  # ... a best correlative peak scoring at least this (mean raster likelihood per point)
  # ...
  min_correlative_score: 0.35
  # ... and no other place (ambiguity_distance or 10 deg away) scoring above this fraction
  # of the best: a corridor or a row of identical rooms is not a place
  max_ambiguity: 0.9
  # peaks closer than this are the same place [m]
  ambiguity_distance: 1.0
  # kept for older presets: closures are decided by GNC over the whole graph
  # (pose_graph.py) (cauchy | huber | none)
  kernel: cauchy
  # the chain's drift per edge: translation floor ... [m]
  drift_xy: 0.01
  # ... plus this times the edge's distance ... [m/m]
  drift_xy_per_metre: 0.02
  # ... plus this times its turn [m/rad]
  drift_xy_per_radian: 0.01
  # the chain's drift per edge: heading floor ... [rad]
  drift_yaw: 0.002
  # ... plus this times the edge's turn ... [rad/rad]
  drift_yaw_per_radian: 0.01
  # ... plus this times its distance [rad/m]
  drift_yaw_per_metre: 0.004
  # a closure whose correction, against the chain's drift between its keyframes, has a
  # chi-square (3 dof) above this is refused (99.9 %: 16.27)
  max_correction: 16.27

# ----------------------------------------------------------------------------
# localization in a saved map (slam/localizer.py)
localization:
  # map around the robot that scans are matched to [m]
  window_radius: 30.0
  # failed matches in a row before the pose counts as lost
  lost_after: 10
  # scans between two recovery searches while lost
  recovery_interval: 10
  # the largest recovery search window [m]
  max_recovery_radius: 10.0
  # share of the scan within 3 sigma of the map to recover
  recovery_min_overlap: 0.6
  # the best other place must score below this times the best
  recovery_max_ambiguity: 0.85
  # sigma added per failed match in a row (linear growth) [m]
  lost_growth_xy: 0.05
  # ... and to the heading [rad]
  lost_growth_yaw: 0.026179938779914945
  # the uncertainty of a pose set by hand (/initialpose without one) [m]
  initial_stddev_xy: 0.5
  # ... of its heading [rad]
  initial_stddev_yaw: 0.2617993877991494

# ----------------------------------------------------------------------------
# the data_handle node: frames, files, rates (nodes/config.py)
node:
  # mapping: build the map (continue map_file if given) | localization: localize in
  # map_file, add nothing (mapping | localization)
  mode: mapping
  # the map's frame: /map, ~markers, ~pose, ~trajectory (REP 105)
  map_frame: map
  # the odometry frame: laser poses are looked up in it
  odom_frame: odom
  # the robot frame (~pose, /initialpose, pose_source odom)
  base_frame: base_footprint
  # publish tf map -> odom (false: another node does; presets that trust their poses only)
  publish_map_to_odom: true
  # time between tf map -> odom messages [s]
  transform_publish_period: 0.05
  # the map -> odom stamp is dated this far ahead (gmapping's tf_delay) [s]
  transform_tolerance: 0.1
  # relative map_file, save_path and trajectory_file are resolved against this folder (the
  # launch files pass the one roslaunch was started in); empty: the node's own
  working_directory: ''
  # a saved map to continue (or to localize in)
  map_file: ''
  # where ~save_map and the shutdown write (default: map_file if set)
  save_path: ndt_map.yaml
  # save the map when the node stops
  save_on_shutdown: true
  # on shutdown, the robot's trajectory (every scan) as TUM here
  trajectory_file: ''
  # the matplotlib map window (Agg and PNG snapshots without a display)
  show_window: true
  # map window refresh rate [Hz]
  window_rate: 2.0
  # time between PNG snapshots without a display (0: none) [s]
  snapshot_period: 10.0
  # ~markers rate (changed cells only) [Hz]
  marker_rate: 2.0
  # ~pose_graph and ~trajectory rate [Hz]
  pose_graph_rate: 1.0
  # /map rate [Hz]
  map_rate: 0.5
  # size of a /map pixel [m]
  map_resolution: 0.05
  # /diagnostics rate [Hz]
  diagnostics_rate: 1.0
  # time to wait for tf at a scan's times before skipping it [s]
  transform_timeout: 0.3
  # the LaserScan topic (slam_toolbox's scan_topic; or remap scan, e.g. to /laser)
  scan_topic: scan
  # use one scan of every this many (gmapping's and slam_toolbox's throttle_scans; the
  # others are counted as scans_throttled)
  throttle_scans: 1

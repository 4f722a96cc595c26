# The default cell model without SLAM: the poses given (tf, odometry, a log's corrected
# poses) are trusted.  Overrides of the defaults (default.yaml lists every parameter).
backend: known_poses

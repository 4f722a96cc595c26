"""SLAM: NDT scan matching, keyframes, a pose graph with loop closure (numpy, GTSAM; no rospy)."""

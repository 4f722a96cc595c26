"""The PyBullet simulator core: robot description, worlds, physics, laser, odometry.

No rospy here: ``ndt2d_mapping.nodes.simulator_node`` wires it to ROS topics.
"""

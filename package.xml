<?xml version="1.0"?>
<package format="3">
  <name>ndt2d_mapping</name>
  <version>0.1.0</version>
  <description>
    2D laser mapping with the Normal Distributions Transform: a grid of 0.5 m cells,
    each a 2D normal distribution drawn as an ellipse, with its own PyBullet simulator
    (differential-drive robot, 360 degree laser, Gazebo SDF worlds) in place of Gazebo.
  </description>
  <maintainer email="ndt2d-mapping@example.org">ndt2d_mapping team</maintainer>
  <license>BSD-3-Clause</license>

  <buildtool_depend>catkin</buildtool_depend>
  <build_depend>python3-setuptools</build_depend>
  <test_depend>rostest</test_depend>
  <test_depend>python3-pytest</test_depend>

  <exec_depend>rospy</exec_depend>
  <exec_depend>roslaunch</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>rosbag</exec_depend>
  <exec_depend>robot_state_publisher</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- pybullet and xacro come from PyPI (see requirements.txt): Debian has neither
       pybullet nor a ROS 1 xacro. -->
</package>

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
  <!-- srv/: the node's own services (~save_map_as, ~serialize_map, ~deserialize_map) -->
  <build_depend>message_generation</build_depend>
  <exec_depend>message_runtime</exec_depend>
  <test_depend>rostest</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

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
  <exec_depend>xacro</exec_depend>
  <!-- Keys of rosdistro's rosdep/python.yaml.  On Noetic (Ubuntu 20.04) apt's numpy 1.17
       and matplotlib 3.1 are older than the package needs (numpy >= 1.20): pip puts
       the pinned releases of requirements.txt in front of them (docs/noetic.md). -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tk</exec_depend>
  <!-- A pip key: `pip install pybullet` (unpinned; requirements.txt pins 3.2.7). -->
  <exec_depend>python3-pybullet-pip</exec_depend>
  <!-- GTSAM's Python wheel (the pose graph) has no rosdep key: pip installs it from
       requirements-nodeps.txt without its declared dependencies (docs/noetic.md).
       Debian 12, where `make setup` runs, has no ROS xacro and no pybullet: there
       tools/setup.sh takes both from PyPI and does not use rosdep. -->
</package>

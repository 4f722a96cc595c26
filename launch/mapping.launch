<launch>
  <!-- Nodes on loopback only unless ROS_IP or ROS_HOSTNAME is set (ROS 1 has no authentication;
       README, Security).  ROS_HOSTNAME, when set, takes precedence over this ROS_IP. -->
  <env name="ROS_IP" value="$(optenv ROS_IP 127.0.0.1)"/>
  <!-- The mapping half: the data_handle node (NDT map from scan and /odom).
       Start it separately from sim.launch, so it can be restarted alone. -->
  <!-- A preset of config/presets (default = SLAM, known_poses, thesis_unconstrained,
       thesis_constrained, thesis_stationary) or the path of a preset YAML -->
  <arg name="preset" default="default"/>
  <!-- mapping: build the map (continue map_file if given); localization: localize in map_file, add nothing -->
  <arg name="mode" default="mapping"/>
  <!-- The map's frame and the odometry frame (REP 105); the node publishes tf map -> odom -->
  <arg name="map_frame" default="map"/>
  <arg name="odom_frame" default="odom"/>
  <!-- false: another node publishes map -> odom (presets that trust their poses only) -->
  <arg name="publish_map_to_odom" default="true"/>
  <!-- Override the preset's pose source: tf (pose per ray) or odom (latest odometry); empty = the preset's -->
  <arg name="pose_source" default=""/>
  <!-- Open the matplotlib map window (without a display: PNG snapshots) -->
  <arg name="show_window" default="true"/>
  <!-- Relative map_file, save_path and trajectory_file are taken from this folder: the one
       roslaunch was started in (a node's own is $ROS_HOME) -->
  <arg name="working_directory" default="$(optenv PWD)"/>
  <!-- A saved map to continue (mode mapping) or to localize in (mode localization); empty = a new map -->
  <arg name="map_file" default=""/>
  <!-- Where ~save_map and shutdown write the map (map_file, if given, is overwritten instead) -->
  <arg name="save_path" default="maps/ndt_map.yaml"/>
  <!-- On shutdown, write the robot's trajectory (every scan, TUM) here; empty = none -->
  <arg name="trajectory_file" default=""/>
  <!-- The LaserScan topic (a real robot's /laser: scan_topic:=/laser) -->
  <arg name="scan_topic" default="scan"/>
  <arg name="use_sim_time" default="true"/>
  <!-- Also start RViz with config/ndt2d_mapping.rviz (robot, laser, ellipses, /map); needs the rviz package -->
  <arg name="rviz" default="false"/>
  <!-- screen: the node's output in this terminal; log: in $ROS_HOME/log (as roslaunch's output="log") -->
  <arg name="output" default="screen"/>

  <param name="/use_sim_time" value="$(arg use_sim_time)"/>
  <!-- clear_params: no private parameter of an earlier run survives into this one -->
  <node pkg="ndt2d_mapping" type="data_handle" name="data_handle" output="$(arg output)" required="true"
        clear_params="true">
    <param name="preset" value="$(arg preset)"/>
    <param name="mode" value="$(arg mode)"/>
    <param name="map_frame" value="$(arg map_frame)"/>
    <param name="odom_frame" value="$(arg odom_frame)"/>
    <param name="publish_map_to_odom" value="$(arg publish_map_to_odom)"/>
    <param name="pose_source" value="$(arg pose_source)" if="$(eval pose_source != '')"/>
    <param name="show_window" value="$(arg show_window)"/>
    <param name="working_directory" value="$(arg working_directory)"/>
    <param name="map_file" value="$(arg map_file)"/>
    <param name="save_path" value="$(arg save_path)"/>
    <param name="trajectory_file" value="$(arg trajectory_file)"/>
    <param name="scan_topic" value="$(arg scan_topic)"/>
  </node>
  <node if="$(arg rviz)" pkg="rviz" type="rviz" name="rviz" clear_params="true"
        args="-d $(find ndt2d_mapping)/config/ndt2d_mapping.rviz"/>
</launch>

<launch>
  <!-- Nodes on loopback only unless ROS_IP or ROS_HOSTNAME is set (ROS 1 has no authentication;
       README, Security).  ROS_HOSTNAME, when set, takes precedence over this ROS_IP. -->
  <env name="ROS_IP" value="$(optenv ROS_IP 127.0.0.1)"/>
  <!-- Simulation + mapping + a route driver: maps a world with no keyboard.
       Ends when the route is finished; the map is then saved to maps/<world>.yaml. -->
  <arg name="world" default="willow_garage"/>
  <arg name="preset" default="default"/>
  <arg name="gui" default="false"/>
  <arg name="gui_camera" default="follow"/>
  <arg name="show_window" default="false"/>
  <!-- 4x real time (0: as fast as the machine can).  The route driver keeps up: it answers
       each pose as it arrives, and the robot stays level when a late command lets the
       watchdog stop it.  The SLAM front end's correlative search costs the mapper about
       10-20 ms a scan in-process and several times that in the node, so it maps a share of
       the scans (the rest dropped, counted as queue_full, with a warning): on 2 cores at 4x,
       1,802 of 7,574 scans, 100 % of cell means within 10 cm, ATE 0.019 m; at 12x, under
       load, 416 of 7,774. -->
  <arg name="real_time_factor" default="4"/>
  <arg name="stop_and_scan" default="false"/>
  <arg name="rolling_scan" default="true"/>
  <arg name="ideal_odometry" default="false"/>
  <!-- encoders: the wheel odometry, with the error of odometry_noise (SLAM corrects it); world: the
       true pose, as the thesis's Gazebo runs -->
  <arg name="odometry_source" default="encoders"/>
  <!-- none | low | moderate | bad; ideal, realistic: aliases of none, moderate (README, "Odometry levels") -->
  <arg name="odometry_noise" default="moderate"/>
  <!-- Relative paths below are taken from this folder: the one roslaunch was started in -->
  <arg name="working_directory" default="$(optenv PWD)"/>
  <arg name="save_path" default="maps/$(arg world).yaml"/>
  <!-- The robot's trajectory (SLAM, every scan) and the simulator's truth, as TUM files, for the ATE -->
  <arg name="trajectory_file" default="maps/$(arg world).tum"/>
  <arg name="truth_file" default="maps/$(arg world).truth.tum"/>
  <!-- A bag of the drive (scan, odometry, tf, truth) to replay with build_map (an absolute path); empty: none -->
  <arg name="record_bag" default=""/>

  <include file="$(find ndt2d_mapping)/launch/sim.launch">
    <arg name="world" value="$(arg world)"/>
    <arg name="gui" value="$(arg gui)"/>
    <arg name="gui_camera" value="$(arg gui_camera)"/>
    <arg name="real_time_factor" value="$(arg real_time_factor)"/>
    <arg name="rolling_scan" value="$(arg rolling_scan)"/>
    <arg name="ideal_odometry" value="$(arg ideal_odometry)"/>
    <arg name="odometry_source" value="$(arg odometry_source)"/>
    <arg name="odometry_noise" value="$(arg odometry_noise)"/>
  </include>
  <include file="$(find ndt2d_mapping)/launch/mapping.launch">
    <arg name="preset" value="$(arg preset)"/>
    <arg name="show_window" value="$(arg show_window)"/>
    <arg name="working_directory" value="$(arg working_directory)"/>
    <arg name="save_path" value="$(arg save_path)"/>
    <arg name="trajectory_file" value="$(arg trajectory_file)"/>
  </include>
  <node pkg="ndt2d_mapping" type="record_trajectory" name="record_truth" output="screen" clear_params="true">
    <param name="topic" value="/ground_truth/odom"/>
    <param name="working_directory" value="$(arg working_directory)"/>
    <param name="output" value="$(arg truth_file)"/>
  </node>
  <node if="$(eval record_bag != '')" pkg="rosbag" type="record" name="record_bag" clear_params="true"
        args="-O $(arg record_bag) /scan /odom /tf /tf_static /ground_truth/odom"/>
  <node pkg="ndt2d_mapping" type="drive_route" name="drive_route" output="screen" required="true"
        clear_params="true">
    <!-- start once the mapper has taken its first scan: the map begins where the robot stands -->
    <param name="wait_for" value="/data_handle/pose"/>
    <param name="route" value="$(arg world)"/>
    <param name="stop_and_scan" value="$(arg stop_and_scan)"/>
  </node>
</launch>

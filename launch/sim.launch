<launch>
  <!-- Nodes on loopback only unless ROS_IP or ROS_HOSTNAME is set (ROS 1 has no authentication;
       README, Security).  ROS_HOSTNAME, when set, takes precedence over this ROS_IP. -->
  <env name="ROS_IP" value="$(optenv ROS_IP 127.0.0.1)"/>
  <!-- The simulation half: PyBullet simulator (in place of Gazebo) + robot_state_publisher.
       Start the mapping separately (mapping.launch), so either can be restarted alone. -->
  <!-- A shipped world (obstacles, rooms, willow_garage), an SDF .world path, or a map_server .yaml -->
  <arg name="world" default="willow_garage"/>
  <!-- true: open PyBullet's window (needs a display) -->
  <arg name="gui" default="false"/>
  <!-- The window's camera: follow (behind the robot), top (the whole world) or free (the mouse's);
       keys 1, 2, 3 in the window switch it -->
  <arg name="gui_camera" default="follow"/>
  <!-- 1 real time, N times faster, 0 as fast as possible -->
  <arg name="real_time_factor" default="1.0"/>
  <!-- Spawn pose in the world frame; empty = the world's default (worlds/worlds.yaml) -->
  <arg name="spawn_x" default=""/>
  <arg name="spawn_y" default=""/>
  <arg name="spawn_yaw" default=""/>
  <!-- The wheel odometry's error: none | low | moderate (what wheel odometry on a real floor does:
       1.5 % distance, 0.84 deg/m yaw drift) | bad (about three times that); the former names ideal and
       realistic are aliases of none and moderate; README, "Odometry levels" -->
  <arg name="odometry_noise" default="moderate"/>
  <!-- true: no added odometry noise (as odometry_noise:=none) -->
  <arg name="ideal_odometry" default="false"/>
  <!-- encoders: integrate the wheels (with the noise of config/simulator.yaml); world: the true pose,
       as Gazebo's diff drive with odometrySource world (the thesis's setting) -->
  <arg name="odometry_source" default="encoders"/>
  <!-- Standard deviation of the laser's range noise [m] -->
  <arg name="laser_noise" default="0.01"/>
  <!-- true: each ray at its own moment of the 0.1 s sweep (a spinning lidar) -->
  <arg name="rolling_scan" default="true"/>
  <!-- Random seed of all noise -->
  <arg name="seed" default="0"/>
  <!-- The LaserScan topic (scan, as the ROS drivers publish it; scan_topic:=laser for the earlier /laser) -->
  <arg name="scan_topic" default="scan"/>

  <param name="/use_sim_time" value="true"/>
  <param name="robot_description" command="xacro '$(find ndt2d_mapping)/urdf/myrobot.xacro'"/>

  <node pkg="ndt2d_mapping" type="simulator" name="simulator" output="screen" required="true" clear_params="true">
    <remap from="scan" to="$(arg scan_topic)"/>
    <rosparam command="load" file="$(find ndt2d_mapping)/config/simulator.yaml"/>
    <param name="world" value="$(arg world)"/>
    <param name="gui" value="$(arg gui)"/>
    <param name="gui_view/camera" value="$(arg gui_camera)"/>
    <param name="real_time_factor" value="$(arg real_time_factor)"/>
    <param name="spawn_x" value="$(arg spawn_x)"/>
    <param name="spawn_y" value="$(arg spawn_y)"/>
    <param name="spawn_yaw" value="$(arg spawn_yaw)"/>
    <param name="ideal_odometry" value="$(arg ideal_odometry)"/>
    <param name="odometry_level" value="$(arg odometry_noise)"/>
    <param name="odometry_source" value="$(arg odometry_source)"/>
    <param name="laser/range_noise_stddev" value="$(arg laser_noise)"/>
    <param name="laser/rolling_scan" value="$(arg rolling_scan)"/>
    <param name="seed" value="$(arg seed)"/>
  </node>

  <node pkg="robot_state_publisher" type="robot_state_publisher" name="robot_state_publisher" clear_params="true">
    <param name="publish_frequency" value="20.0"/>
  </node>
</launch>

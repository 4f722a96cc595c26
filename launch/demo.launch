<launch>
  <!-- Simulation + mapping + a route driver: maps a world with no keyboard.
       Ends when the route is finished; the map is then saved to maps/<world>.yaml. -->
  <arg name="world" default="willow_garage"/>
  <arg name="preset" default="default"/>
  <arg name="gui" default="false"/>
  <arg name="gui_camera" default="follow"/>
  <arg name="show_window" default="false"/>
  <!-- Up to 20x real time (0: as fast as the machine can).  The route driver keeps up: it
       answers each pose as it arrives, and the robot stays level when a late command lets
       the watchdog stop it.  20 rather than 0 leaves the mapper and the driver some CPU. -->
  <arg name="real_time_factor" default="20"/>
  <arg name="stop_and_scan" default="false"/>
  <arg name="rolling_scan" default="true"/>
  <arg name="ideal_odometry" default="false"/>
  <!-- world: perfect odometry, as the thesis's Gazebo runs (the map then shows the mapping, not the
       odometry's drift); encoders: the simulator's realistic, noisy wheel odometry -->
  <arg name="odometry_source" default="world"/>
  <arg name="save_path" default="$(find ndt2d_mapping)/maps/$(arg world).yaml"/>

  <include file="$(find ndt2d_mapping)/launch/sim.launch">
    <arg name="world" value="$(arg world)"/>
    <arg name="gui" value="$(arg gui)"/>
    <arg name="gui_camera" value="$(arg gui_camera)"/>
    <arg name="real_time_factor" value="$(arg real_time_factor)"/>
    <arg name="rolling_scan" value="$(arg rolling_scan)"/>
    <arg name="ideal_odometry" value="$(arg ideal_odometry)"/>
    <arg name="odometry_source" value="$(arg odometry_source)"/>
  </include>
  <include file="$(find ndt2d_mapping)/launch/mapping.launch">
    <arg name="preset" value="$(arg preset)"/>
    <arg name="show_window" value="$(arg show_window)"/>
    <arg name="save_path" value="$(arg save_path)"/>
  </include>
  <node pkg="ndt2d_mapping" type="drive_route" name="drive_route" output="screen" required="true">
    <param name="route" value="$(arg world)"/>
    <param name="stop_and_scan" value="$(arg stop_and_scan)"/>
  </node>
</launch>

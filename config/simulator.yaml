# Parameters of the `simulator` node (PyBullet in place of Gazebo).
# Loaded by launch/sim.launch into the node's private namespace; launch arguments
# override some of them (world, gui, real_time_factor, spawn, noise, rolling_scan).
# Units are SI: metres, seconds, radians, Hz.  Defaults are in
# src/ndt2d_mapping/sim/config.py; an invalid value stops the node with a message
# that names the parameter.

# ---------------------------------------------------------------- time
# Physics steps per simulated second [Hz] (default 240).
physics_rate: 240.0
# Rate of /odom, tf odom->base_footprint, /joint_states and of the drive controller [Hz] (default 50).
odom_rate: 50.0
# Rate of /joint_states (the wheels, for robot_state_publisher) [Hz] (default 20).
joint_states_rate: 20.0
# Rate of /clock in simulated time [Hz] (default 50); a tick that publishes anything
# else also publishes /clock first.  Every node with use_sim_time subscribes to it, so
# a higher rate costs real time for each of them.
clock_rate: 50.0
# 1 = real time, N = N times faster, 0 = as fast as the machine can (default 1).
real_time_factor: 1.0

# ---------------------------------------------------------------- noise
# Random seed of the laser and odometry noise (default 0): the same seed, the same run.
seed: 0
# true: no added odometry noise (odometry still comes from the wheel encoders) (default false).
ideal_odometry: false
# encoders: integrate the wheel encoders (default; small physical errors plus the noise
# below) | world: report the true pose, as Gazebo's diff drive plugin with
# odometrySource world (what the thesis's maps were built with).
odometry_source: encoders
# A named level of odometry error: none | low | moderate | bad, the package's one
# vocabulary (ndt2d_mapping.odometry_noise.LEVELS, README "Odometry levels"; ideal and
# realistic are aliases of none and moderate); the wheel noise below is then derived from
# the level's numbers and this robot's wheel separation.  sim.launch sets it from its
# odometry_noise argument (default moderate); empty: the odometry_noise values below
# (default empty).
odometry_level: ""
odometry_noise:
  # Random error of each wheel's travel, m per sqrt(m) travelled (default 0.002):
  # after s metres its standard deviation is wheel_slip_stddev * sqrt(s).
  wheel_slip_stddev: 0.002
  # Systematic heading error per metre travelled, rad/m; positive turns the estimate
  # counter-clockwise (default 0.0005).
  yaw_drift: 0.0005
  # The wheel radius the odometry assumes relative to the true one, minus 1 (both
  # wheels): +0.015 reports 1.5 % more distance and turn than driven (default 0).
  scale_error: 0.0
  # The right wheel's assumed radius relative to the left's, minus 1: a systematic turn
  # of radius_mismatch / wheel separation rad per metre (0.005: 0.84 deg/m) (default 0).
  radius_mismatch: 0.0

# ---------------------------------------------------------------- laser (/laser)
laser:
  # Rays per revolution, evenly spaced over 360 deg with no duplicated first/last ray (default 720).
  beams: 720
  # Revolutions per second [Hz] (default 10).
  rate: 10.0
  # Rays start range_min from the laser, outside the robot's own body [m] (default 0.10).
  range_min: 0.10
  # No hit within range_max gives +inf (REP 117) [m] (default 30).
  range_max: 30.0
  # Ranges are rounded to multiples of this [m] (default 0.01, the thesis's Hokuyo).
  range_resolution: 0.01
  # Standard deviation of the Gaussian range noise [m] (default 0.01).
  range_noise_stddev: 0.01
  # true: ray i is cast at stamp + i*time_increment from the pose the robot has then,
  # as a spinning lidar does, so scans taken while moving are distorted like real ones;
  # false: every ray at the stamp (time_increment 0) (default true).
  rolling_scan: true
  # Direction of the first ray in the laser frame [rad] (default -pi: behind the robot).
  angle_min: -3.141592653589793
  # Threads PyBullet casts the rays with; 0 = all cores (default 1: measured on 2 cores,
  # PyBullet's thread pool cost more than it saved - willow_garage 1.1 ms per scan with
  # one thread, 1.7 ms with both - and it takes the CPU the other nodes need).
  ray_threads: 1

# ---------------------------------------------------------------- drive (/cmd_vel)
drive:
  # Commands beyond these are clamped (with a throttled warning) [m/s, rad/s].
  max_linear_speed: 1.0
  max_angular_speed: 2.0
  # Acceleration limits of the controller, as in Gazebo's diff drive plugin [m/s^2, rad/s^2].
  max_linear_acceleration: 1.0
  max_angular_acceleration: 3.0
  # Torque limit of each wheel's velocity motor [N m] (the URDF joint effort limit caps it).
  wheel_torque: 5.0
  # Without a new /cmd_vel for this long the robot stops [s] (default 0.5).
  cmd_timeout: 0.5

# ---------------------------------------------------------------- the window (gui: true)
# PyBullet's window, set by the `gui` launch argument, shows no debug panels; keys in it:
# 1 camera behind the robot, 2 top view of the whole world, 3 free camera (PyBullet's
# mouse controls move it), 4 laser drawing on/off (PyBullet's own keys stay: w
# wireframe, g its panels back).
gui_view:
  # follow (behind the robot, turning with it) | top (the whole world from above) |
  # free (where the mouse puts it) (default follow; launch argument gui_camera).
  camera: follow
  # Distance from the camera to the robot [m] and its look down from the horizontal
  # [rad] when following (defaults 3.5 and -0.95, about 54 deg).
  follow_distance: 3.5
  follow_pitch: -0.95
  # Draw the laser: its hits as red points and laser_lines of its rays dotted (default true, 48).
  show_laser: true
  laser_lines: 48
  # Rate at which the camera follows and the laser drawing is renewed [Hz of wall time] (default 20).
  refresh_rate: 20.0

# ---------------------------------------------------------------- worlds
# Height of the walls extruded from a map_server image world (world:=map.yaml) [m].
map_wall_height: 1.0

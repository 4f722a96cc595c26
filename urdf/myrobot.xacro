<?xml version="1.0"?>
<!--
  myrobot: a class (2,0) mobile robot - two independently driven wheels on one axle
  and two passive casters, one in front of it and one behind (as a Kobuki / TurtleBot 2)
  - with a 360 degree 2D laser scanner at its origin, above the body.  Frames (REP 105 /
  REP 120):
    base_footprint  on the ground, midway between the wheels; x forward, z up
    base_link       the same point at axle height (z = wheel_radius)
    left_wheel_link, right_wheel_link   continuous joints about the wheel axle (y)
    rear_caster_link   a frictionless ball on the ground behind the axle
    front_caster_link  a frictionless ball 1 mm above the ground ahead of the axle: the
                    robot rests on three points (wheels and rear caster), and the front
                    caster catches it before it can pitch forward by more than
                    atan(0.001 / 0.12) = 0.48 degrees, whatever its load and however
                    hard it brakes or bumps into something.  Four points on the ground
                    would share the weight indeterminately: PyBullet then left the driven
                    wheels 8 % of it, they slipped, and odometry was off by 0.77 m over
                    the obstacles route (a real robot has a suspension for that).
    laser           the scan plane, directly above base_footprint
  Top view (x forward = up, y = left; + = base_footprint, the laser above it):
                    o           front caster, x = +0.12 (1 mm clearance)
       [wheel]======+======[wheel]   y = +-0.17, on the axle x = 0
                    o           rear caster, x = -0.20
       body 0.40 x 0.30 m from x = -0.25 to +0.15; centre of mass 4 cm behind the axle
  The simulator reads wheel_radius and wheel_separation back from this description
  (the wheel collision cylinders and the wheel joint origins): one source of truth.
  Includes are relative to this file, so both the ROS 1 and the PyPI xacro read it.
-->
<robot name="myrobot" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:include filename="inertia.xacro"/>

  <!-- Dimensions in metres, masses in kilograms. -->
  <xacro:property name="wheel_radius" value="0.05"/>
  <xacro:property name="wheel_width" value="0.03"/>
  <xacro:property name="wheel_separation" value="0.34"/>   <!-- between wheel centres -->
  <xacro:property name="wheel_mass" value="0.3"/>
  <xacro:property name="body_length" value="0.40"/>
  <xacro:property name="body_width" value="0.30"/>
  <xacro:property name="body_height" value="0.10"/>
  <xacro:property name="body_offset_x" value="-0.05"/>     <!-- body centre behind the axle -->
  <xacro:property name="body_clearance" value="0.02"/>     <!-- ground to body bottom -->
  <xacro:property name="body_mass" value="4.0"/>
  <xacro:property name="caster_radius" value="0.025"/>
  <xacro:property name="front_caster_x" value="0.12"/>   <!-- 3 cm inside the body's front edge -->
  <xacro:property name="front_caster_clearance" value="0.001"/>  <!-- ball to ground at rest -->
  <xacro:property name="rear_caster_x" value="-0.20"/>   <!-- 5 cm inside its rear edge -->
  <xacro:property name="caster_mass" value="0.1"/>       <!-- each -->
  <xacro:property name="laser_height" value="0.20"/>       <!-- scan plane above ground -->
  <xacro:property name="laser_radius" value="0.035"/>
  <xacro:property name="laser_length" value="0.05"/>
  <xacro:property name="laser_mass" value="0.2"/>

  <xacro:property name="body_bottom" value="${body_clearance - wheel_radius}"/>  <!-- in base_link -->
  <xacro:property name="body_top" value="${body_bottom + body_height}"/>
  <xacro:property name="laser_z" value="${laser_height - wheel_radius}"/>          <!-- in base_link -->

  <material name="body_grey"><color rgba="0.55 0.57 0.60 1"/></material>
  <material name="wheel_black"><color rgba="0.1 0.1 0.1 1"/></material>
  <material name="laser_orange"><color rgba="0.95 0.45 0.1 1"/></material>

  <link name="base_footprint"/>

  <joint name="base_footprint_joint" type="fixed">
    <parent link="base_footprint"/>
    <child link="base_link"/>
    <origin xyz="0 0 ${wheel_radius}" rpy="0 0 0"/>
  </joint>

  <link name="base_link">
    <visual>
      <origin xyz="${body_offset_x} 0 ${body_bottom + body_height / 2}" rpy="0 0 0"/>
      <geometry><box size="${body_length} ${body_width} ${body_height}"/></geometry>
      <material name="body_grey"/>
    </visual>
    <collision>
      <origin xyz="${body_offset_x} 0 ${body_bottom + body_height / 2}" rpy="0 0 0"/>
      <geometry><box size="${body_length} ${body_width} ${body_height}"/></geometry>
    </collision>
    <!-- The laser mount: a post from the top of the body up to the scanner. -->
    <visual>
      <origin xyz="0 0 ${(body_top + laser_z - laser_length / 2) / 2}" rpy="0 0 0"/>
      <geometry><box size="0.05 0.05 ${laser_z - laser_length / 2 - body_top}"/></geometry>
      <material name="body_grey"/>
    </visual>
    <xacro:box_inertial mass="${body_mass}" x="${body_length}" y="${body_width}" z="${body_height}">
      <origin xyz="${body_offset_x} 0 ${body_bottom + body_height / 2}" rpy="0 0 0"/>
    </xacro:box_inertial>
  </link>

  <xacro:macro name="wheel" params="side y_sign">
    <link name="${side}_wheel_link">
      <visual>
        <origin xyz="0 0 0" rpy="${-pi / 2} 0 0"/>
        <geometry><cylinder radius="${wheel_radius}" length="${wheel_width}"/></geometry>
        <material name="wheel_black"/>
      </visual>
      <!-- A sphere touches the ground in one point right under the axle, so the
           contact, and the wheel separation, are exact; a flat cylinder's contact
           wanders across its 3 cm width and makes the robot creep when it turns. -->
      <collision>
        <geometry><sphere radius="${wheel_radius}"/></geometry>
      </collision>
      <xacro:cylinder_inertial mass="${wheel_mass}" radius="${wheel_radius}" length="${wheel_width}">
        <origin xyz="0 0 0" rpy="${-pi / 2} 0 0"/>
      </xacro:cylinder_inertial>
    </link>
    <joint name="${side}_wheel_joint" type="continuous">
      <parent link="base_link"/>
      <child link="${side}_wheel_link"/>
      <origin xyz="0 ${y_sign * wheel_separation / 2} 0" rpy="0 0 0"/>
      <axis xyz="0 1 0"/>
      <limit effort="5.0" velocity="30.0"/>
      <dynamics damping="0.0" friction="0.0"/>
    </joint>
  </xacro:macro>
  <xacro:wheel side="left" y_sign="1"/>
  <xacro:wheel side="right" y_sign="-1"/>

  <!-- A caster ball, its lowest point clearance above the ground. -->
  <xacro:macro name="caster" params="position x clearance">
    <link name="${position}_caster_link">
      <visual>
        <geometry><sphere radius="${caster_radius}"/></geometry>
        <material name="wheel_black"/>
      </visual>
      <collision>
        <geometry><sphere radius="${caster_radius}"/></geometry>
      </collision>
      <xacro:sphere_inertial mass="${caster_mass}" radius="${caster_radius}">
        <origin xyz="0 0 0" rpy="0 0 0"/>
      </xacro:sphere_inertial>
    </link>
    <joint name="${position}_caster_joint" type="fixed">
      <parent link="base_link"/>
      <child link="${position}_caster_link"/>
      <origin xyz="${x} 0 ${caster_radius + clearance - wheel_radius}" rpy="0 0 0"/>
    </joint>
  </xacro:macro>
  <xacro:caster position="front" x="${front_caster_x}" clearance="${front_caster_clearance}"/>
  <xacro:caster position="rear" x="${rear_caster_x}" clearance="0"/>

  <link name="laser">
    <visual>
      <geometry><cylinder radius="${laser_radius}" length="${laser_length}"/></geometry>
      <material name="laser_orange"/>
    </visual>
    <collision>
      <geometry><cylinder radius="${laser_radius}" length="${laser_length}"/></geometry>
    </collision>
    <xacro:cylinder_inertial mass="${laser_mass}" radius="${laser_radius}" length="${laser_length}">
      <origin xyz="0 0 0" rpy="0 0 0"/>
    </xacro:cylinder_inertial>
  </link>
  <joint name="laser_joint" type="fixed">
    <parent link="base_link"/>
    <child link="laser"/>
    <origin xyz="0 0 ${laser_z}" rpy="0 0 0"/>
  </joint>
</robot>

<?xml version="1.0"?>
<!-- Inertia matrices of solid primitives (about their centre of mass), SI units. -->
<robot xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:macro name="box_inertial" params="mass x y z *origin">
    <inertial>
      <xacro:insert_block name="origin"/>
      <mass value="${mass}"/>
      <inertia ixx="${mass / 12.0 * (y*y + z*z)}" ixy="0" ixz="0"
               iyy="${mass / 12.0 * (x*x + z*z)}" iyz="0"
               izz="${mass / 12.0 * (x*x + y*y)}"/>
    </inertial>
  </xacro:macro>

  <!-- A cylinder with its axis along the local z axis. -->
  <xacro:macro name="cylinder_inertial" params="mass radius length *origin">
    <inertial>
      <xacro:insert_block name="origin"/>
      <mass value="${mass}"/>
      <inertia ixx="${mass / 12.0 * (3*radius*radius + length*length)}" ixy="0" ixz="0"
               iyy="${mass / 12.0 * (3*radius*radius + length*length)}" iyz="0"
               izz="${mass / 2.0 * radius*radius}"/>
    </inertial>
  </xacro:macro>

  <xacro:macro name="sphere_inertial" params="mass radius *origin">
    <inertial>
      <xacro:insert_block name="origin"/>
      <mass value="${mass}"/>
      <inertia ixx="${2.0 / 5.0 * mass * radius*radius}" ixy="0" ixz="0"
               iyy="${2.0 / 5.0 * mass * radius*radius}" iyz="0"
               izz="${2.0 / 5.0 * mass * radius*radius}"/>
    </inertial>
  </xacro:macro>
</robot>

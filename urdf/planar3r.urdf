<?xml version="1.0"?>
<!--
  3-DOF planar slave arm of the AMCA 2009 paper, Table I.
  The arm moves in the x-y plane (joint axes along z) and hangs along -y at q = 0.
  Link i's frame has its origin on joint i; the link runs along the frame's -y axis.
  Inertias: izz is Table I's I_i about the centre of mass; ixx = izz and a small iyy
  (thin bar along y) keep the tensor physical, and do not act in planar motion.
  Links are aluminium bars 9.525 mm thick (out of plane); the in-plane width, 25 mm, is
  not given by the paper and is this model's assumption.
-->
<robot name="planar3r">
  <material name="aluminium"><color rgba="0.70 0.72 0.75 1.0"/></material>
  <material name="joint"><color rgba="0.20 0.20 0.22 1.0"/></material>

  <link name="base">
    <visual>
      <geometry><cylinder radius="0.02" length="0.02"/></geometry>
      <material name="joint"/>
    </visual>
  </link>

  <joint name="joint1" type="revolute">
    <parent link="base"/><child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.618" upper="2.618" effort="4.0" velocity="10.0"/>
    <dynamics damping="0.1" friction="0.0"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 -0.144 0" rpy="0 0 0"/>
      <mass value="0.7"/>
      <inertia ixx="16.84e-3" ixy="0" ixz="0" iyy="0.1684e-3" iyz="0" izz="16.84e-3"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.0875 0" rpy="0 0 0"/>
      <geometry><box size="0.025 0.175 0.009525"/></geometry>
      <material name="aluminium"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0875 0" rpy="0 0 0"/>
      <geometry><box size="0.025 0.175 0.009525"/></geometry>
    </collision>
  </link>
  <joint name="link1_end_joint" type="fixed">
    <parent link="link1"/><child link="link1_end"/>
    <origin xyz="0 -0.175 0" rpy="0 0 0"/>
  </joint>
  <link name="link1_end"/>

  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0 -0.175 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.618" upper="2.618" effort="3.5" velocity="10.0"/>
    <dynamics damping="0.1" friction="0.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0 -0.108 0" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="8.4e-3" ixy="0" ixz="0" iyy="0.084e-3" iyz="0" izz="8.4e-3"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.065 0.0096" rpy="0 0 0"/>
      <geometry><box size="0.025 0.130 0.009525"/></geometry>
      <material name="aluminium"/>
    </visual>
    <collision>
      <origin xyz="0 -0.065 0" rpy="0 0 0"/>
      <geometry><box size="0.025 0.130 0.009525"/></geometry>
    </collision>
  </link>
  <joint name="link2_end_joint" type="fixed">
    <parent link="link2"/><child link="link2_end"/>
    <origin xyz="0 -0.130 0" rpy="0 0 0"/>
  </joint>
  <link name="link2_end"/>

  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0 -0.130 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.618" upper="2.618" effort="3.0" velocity="10.0"/>
    <dynamics damping="0.1" friction="0.0"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0 -0.060 0" rpy="0 0 0"/>
      <mass value="0.12"/>
      <inertia ixx="0.25e-3" ixy="0" ixz="0" iyy="0.0025e-3" iyz="0" izz="0.25e-3"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.0735 0.0192" rpy="0 0 0"/>
      <geometry><box size="0.025 0.147 0.009525"/></geometry>
      <material name="aluminium"/>
    </visual>
    <collision>
      <origin xyz="0 -0.0735 0" rpy="0 0 0"/>
      <geometry><box size="0.025 0.147 0.009525"/></geometry>
    </collision>
  </link>
  <joint name="link3_end_joint" type="fixed">
    <parent link="link3"/><child link="link3_end"/>
    <origin xyz="0 -0.147 0" rpy="0 0 0"/>
  </joint>
  <link name="link3_end"/>
  <joint name="tip_joint" type="fixed">
    <parent link="link3_end"/><child link="tip"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>

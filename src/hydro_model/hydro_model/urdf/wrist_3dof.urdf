<?xml version="1.0"?>
<!--
  Three-DOF heavy-duty hydraulic wrist (the scenario of the paper's section 5).
  joint1: slew about the vertical axis, driven by a rotary hydraulic motor.
  joint2, joint3: pitch joints, each driven by a single-rod cylinder through the linkage of
  eqs. (9)-(13); positive angles lift the links (axis 0 -1 0), so gravity loads them
  with a positive generalized torque G.
  Masses and inertias are plausible values for a wrist of a heavy-duty manipulator (cast steel
  housing, box-section links, a tool flange), chosen so that the paper's injected 50 N*m
  disturbance (eq. 43) is a fraction of the gravity load of joints 2 and 3.
  The tool_flange frame is where the plant adds its payload mass (params file, plant only).
-->
<robot name="hydro_wrist_3dof">
  <link name="base_link"/>

  <joint name="joint1" type="revolute">
    <parent link="base_link"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.14" upper="3.14" effort="4000" velocity="1.5"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <mass value="120.0"/>
      <inertia ixx="3.0" ixy="0" ixz="0" iyy="3.0" iyz="0" izz="4.0"/>
    </inertial>
  </link>

  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.0" upper="1.0" effort="6000" velocity="1.0"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.4 0 0" rpy="0 0 0"/>
      <mass value="60.0"/>
      <inertia ixx="0.3" ixy="0" ixz="0" iyy="3.3" iyz="0" izz="3.3"/>
    </inertial>
  </link>

  <joint name="joint3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0.8 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-1.0" upper="1.0" effort="4000" velocity="1.0"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0.3 0 0" rpy="0 0 0"/>
      <mass value="40.0"/>
      <inertia ixx="0.2" ixy="0" ixz="0" iyy="1.25" iyz="0" izz="1.25"/>
    </inertial>
  </link>

  <joint name="tool_flange_joint" type="fixed">
    <parent link="link3"/>
    <child link="tool_flange"/>
    <origin xyz="0.6 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tool_flange"/>
</robot>

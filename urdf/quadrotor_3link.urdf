<?xml version="1.0"?>
<robot name="quadrotor_3link">
  <!-- 3-link arm on top: the default's reach (0.9 m) and arm mass (0.5 kg) over three links. Written by uavarm.urdf_gen; SI units. -->
  <uav rotor_arm="0.2" max_thrust_per_side="15" pitch_limit="0.6"/>
  <link name="world"/>
  <link name="base_x_link"/>
  <link name="base_z_link"/>
  <joint name="base_x" type="prismatic">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="world"/>
    <child link="base_x_link"/>
    <axis xyz="1 0 0"/>
    <limit lower="-100" upper="100" effort="1000" velocity="20"/>
  </joint>
  <joint name="base_z" type="prismatic">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="base_x_link"/>
    <child link="base_z_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-100" upper="100" effort="1000" velocity="20"/>
  </joint>
  <joint name="base_pitch" type="revolute">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="base_z_link"/>
    <child link="body"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14159265359" upper="3.14159265359" effort="1000" velocity="20"/>
  </joint>
  <link name="body">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.5"/>
      <inertia ixx="0.015" ixy="0" ixz="0" iyy="0.02" iyz="0" izz="0.03"/>
    </inertial>
  </link>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 0.2" rpy="0 0 0"/>
      <mass value="0.25"/>
      <inertia ixx="0.00333333333333" ixy="0" ixz="0" iyy="0.00333333333333" iyz="0" izz="1.25e-05"/>
    </inertial>
  </link>
  <joint name="shoulder" type="revolute">
    <origin xyz="0 0 0.1" rpy="0 0 0"/>
    <parent link="body"/>
    <child link="link1"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1.4" upper="1.4" effort="6" velocity="5"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 0.15" rpy="0 0 0"/>
      <mass value="0.15"/>
      <inertia ixx="0.001125" ixy="0" ixz="0" iyy="0.001125" iyz="0" izz="7.5e-06"/>
    </inertial>
  </link>
  <joint name="elbow" type="revolute">
    <origin xyz="0 0 0.4" rpy="0 0 0"/>
    <parent link="link1"/>
    <child link="link2"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="2.6" effort="3" velocity="5"/>
  </joint>
  <link name="link3">
    <inertial>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <mass value="0.1"/>
      <inertia ixx="0.000333333333333" ixy="0" ixz="0" iyy="0.000333333333333" iyz="0" izz="5e-06"/>
    </inertial>
  </link>
  <joint name="wrist" type="revolute">
    <origin xyz="0 0 0.3" rpy="0 0 0"/>
    <parent link="link2"/>
    <child link="link3"/>
    <axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="2.6" effort="1.5" velocity="5"/>
  </joint>
  <link name="ee"/>
  <joint name="ee_joint" type="fixed">
    <origin xyz="0 0 0.2" rpy="0 0 0"/>
    <parent link="link3"/>
    <child link="ee"/>
  </joint>
</robot>

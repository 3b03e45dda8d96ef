<?xml version="1.0"?>
<robot name="factr_leader_7dof">
  <link name="base_link">
    <inertial><origin xyz="0 0 0.0400"/><mass value="0.8000"/><inertia ixx="5.516667e-04" ixy="0" ixz="0" iyy="5.516667e-04" iyz="0" izz="2.500000e-04"/></inertial>
  </link>
  <link name="link1">
    <inertial><origin xyz="0 0 0.0300"/><mass value="0.3000"/><inertia ixx="1.368750e-04" ixy="0" ixz="0" iyy="1.368750e-04" iyz="0" izz="9.375000e-05"/></inertial>
  </link>
  <joint name="joint1" type="revolute">
    <parent link="base_link"/><child link="link1"/>
    <origin xyz="0.0 0.0 0.1" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="8.0" velocity="4.0"/>
    <dynamics damping="0.02" friction="0.01"/>
  </joint>
  <link name="link2">
    <inertial><origin xyz="0 0 0.1250"/><mass value="0.2800"/><inertia ixx="1.502083e-03" ixy="0" ixz="0" iyy="1.502083e-03" iyz="0" izz="8.750000e-05"/></inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/><child link="link2"/>
    <origin xyz="0.0 0.0 0.06" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.8" upper="1.8" effort="8.0" velocity="4.0"/>
    <dynamics damping="0.02" friction="0.01"/>
  </joint>
  <link name="link3">
    <inertial><origin xyz="0 0 0.0250"/><mass value="0.2200"/><inertia ixx="8.020833e-05" ixy="0" ixz="0" iyy="8.020833e-05" iyz="0" izz="6.875000e-05"/></inertial>
  </link>
  <joint name="joint3" type="revolute">
    <parent link="link2"/><child link="link3"/>
    <origin xyz="0.0 0.0 0.25" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="4.0" velocity="4.0"/>
    <dynamics damping="0.02" friction="0.01"/>
  </joint>
  <link name="link4">
    <inertial><origin xyz="0 0 0.1100"/><mass value="0.2200"/><inertia ixx="9.217083e-04" ixy="0" ixz="0" iyy="9.217083e-04" iyz="0" izz="6.875000e-05"/></inertial>
  </link>
  <joint name="joint4" type="revolute">
    <parent link="link3"/><child link="link4"/>
    <origin xyz="0.0 0.0 0.05" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-2.6" upper="0.1" effort="4.0" velocity="4.0"/>
    <dynamics damping="0.02" friction="0.01"/>
  </joint>
  <link name="link5">
    <inertial><origin xyz="0 0 0.0250"/><mass value="0.1600"/><inertia ixx="5.833333e-05" ixy="0" ixz="0" iyy="5.833333e-05" iyz="0" izz="5.000000e-05"/></inertial>
  </link>
  <joint name="joint5" type="revolute">
    <parent link="link4"/><child link="link5"/>
    <origin xyz="0.0 0.0 0.22" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="1.5" velocity="6.0"/>
    <dynamics damping="0.02" friction="0.01"/>
  </joint>
  <link name="link6">
    <inertial><origin xyz="0 0 0.0300"/><mass value="0.1400"/><inertia ixx="6.387500e-05" ixy="0" ixz="0" iyy="6.387500e-05" iyz="0" izz="4.375000e-05"/></inertial>
  </link>
  <joint name="joint6" type="revolute">
    <parent link="link5"/><child link="link6"/>
    <origin xyz="0.0 0.0 0.05" rpy="0 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-1.9" upper="1.9" effort="1.5" velocity="6.0"/>
    <dynamics damping="0.02" friction="0.01"/>
  </joint>
  <link name="link7">
    <inertial><origin xyz="0 0 0.0200"/><mass value="0.1200"/><inertia ixx="3.475000e-05" ixy="0" ixz="0" iyy="3.475000e-05" iyz="0" izz="3.750000e-05"/></inertial>
  </link>
  <joint name="joint7" type="revolute">
    <parent link="link6"/><child link="link7"/>
    <origin xyz="0.0 0.0 0.06" rpy="0 0 0"/><axis xyz="0 0 1"/>
    <limit lower="-2.9" upper="2.9" effort="1.5" velocity="6.0"/>
    <dynamics damping="0.02" friction="0.01"/>
  </joint>
  <link name="handle">
    <inertial><origin xyz="0 0 0.0100"/><mass value="0.0500"/><inertia ixx="9.479167e-06" ixy="0" ixz="0" iyy="9.479167e-06" iyz="0" izz="1.562500e-05"/></inertial>
  </link>
  <joint name="handle_joint" type="fixed">
    <parent link="link7"/><child link="handle"/>
    <origin xyz="0 0 0.06" rpy="0 0 0"/>
  </joint>
</robot>

<?xml version="1.0"?>
<!--
  A test arm that exercises every case the URDF loader handles, checked against Pinocchio
  (tools/golden): a fixed mount with an rpy offset between the root and the base, mass on the
  ground (ignored), revolute, prismatic (unaligned axis), continuous and revolute joints,
  inertial origins with rpy, fixed links folded into the chain, a locked side branch (`flap`,
  with mass) and a link with mass fixed beyond the tool. Base "base", tool "tool".
-->
<robot name="mixed_chain">
  <link name="world"/>
  <link name="base">
    <inertial>
      <mass value="3"/>
      <inertia ixx="1" ixy="0" ixz="0" iyy="1" iyz="0" izz="1"/>
    </inertial>
  </link>
  <joint name="mount" type="fixed">
    <parent link="world"/>
    <child link="base"/>
    <origin xyz="0.1 -0.2 0.3" rpy="0.2 -0.1 0.4"/>
  </joint>
  <link name="l1">
    <inertial>
      <origin xyz="0.02 0.01 0.15" rpy="0.3 0.1 -0.2"/>
      <mass value="2.5"/>
      <inertia ixx="0.03" ixy="0.001" ixz="-0.002" iyy="0.025" iyz="0.0015" izz="0.012"/>
    </inertial>
  </link>
  <joint name="j1" type="revolute">
    <parent link="base"/>
    <child link="l1"/>
    <origin xyz="0 0 0.1" rpy="0 0 0.5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.5" upper="2.5" effort="80" velocity="2"/>
  </joint>
  <link name="l2">
    <inertial>
      <origin xyz="0 0.05 0.1" rpy="0 0 0"/>
      <mass value="1.8"/>
      <inertia ixx="0.02" ixy="0" ixz="0" iyy="0.018" iyz="0.001" izz="0.008"/>
    </inertial>
  </link>
  <joint name="j2" type="prismatic">
    <parent link="l1"/>
    <child link="l2"/>
    <origin xyz="0.05 0 0.3" rpy="0.1 0.2 0.3"/>
    <axis xyz="0 3 4"/>
    <limit lower="-0.1" upper="0.25" effort="200" velocity="0.5"/>
  </joint>
  <link name="l2b">
    <inertial>
      <origin xyz="0.1 0 0" rpy="0.5 0 0"/>
      <mass value="0.7"/>
      <inertia ixx="0.004" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.005"/>
    </inertial>
  </link>
  <joint name="l2_to_l2b" type="fixed">
    <parent link="l2"/>
    <child link="l2b"/>
    <origin xyz="0 0.1 0.2" rpy="0 1.2 0"/>
  </joint>
  <link name="l3">
    <inertial>
      <origin xyz="0.12 0 0.02" rpy="0 0 0"/>
      <mass value="1.2"/>
      <inertia ixx="0.006" ixy="0.0005" ixz="0" iyy="0.01" iyz="0" izz="0.009"/>
    </inertial>
  </link>
  <joint name="j3" type="continuous">
    <parent link="l2b"/>
    <child link="l3"/>
    <origin xyz="0.2 0 0.05" rpy="-0.4 0 0.2"/>
    <axis xyz="1 0 0"/>
    <limit effort="40" velocity="3"/>
  </joint>
  <link name="flap_link">
    <inertial>
      <origin xyz="0 0.03 0" rpy="0 0 0"/>
      <mass value="0.4"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.0008" iyz="0" izz="0.0012"/>
    </inertial>
  </link>
  <joint name="flap" type="revolute">
    <parent link="l3"/>
    <child link="flap_link"/>
    <origin xyz="0.05 0.04 0" rpy="0 0 0.7"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" effort="5" velocity="1"/>
  </joint>
  <link name="l4">
    <inertial>
      <origin xyz="0 0 0.06" rpy="0.1 0.2 0.3"/>
      <mass value="0.9"/>
      <inertia ixx="0.003" ixy="0" ixz="0.0002" iyy="0.0035" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <joint name="j4" type="revolute">
    <parent link="l3"/>
    <child link="l4"/>
    <origin xyz="0.25 0 0" rpy="0 -0.3 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="-2" upper="2" effort="20" velocity="3"/>
  </joint>
  <link name="tool"/>
  <joint name="tool_joint" type="fixed">
    <parent link="l4"/>
    <child link="tool"/>
    <origin xyz="0.01 0.02 0.12" rpy="0.3 -0.2 0.1"/>
  </joint>
  <link name="payload">
    <inertial>
      <origin xyz="0 0 0.03" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.0005" ixy="0" ixz="0" iyy="0.0005" iyz="0" izz="0.0003"/>
    </inertial>
  </link>
  <joint name="payload_joint" type="fixed">
    <parent link="tool"/>
    <child link="payload"/>
    <origin xyz="0 0 0.02" rpy="0 0 0"/>
  </joint>
</robot>

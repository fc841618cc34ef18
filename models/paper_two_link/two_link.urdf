<?xml version="1.0"?>
<!--
  The planar two-link arm of the paper's simulation (SPEC section 2), written as a URDF.
  It moves in the world y-z plane; both joint axes are +x, so q1 turns +y towards +z.
  Links are 2 m long along their own +y, centroids at 1 m, 10 kg each, slender-rod inertia
  m l^2 / 12 = 3.3333 kg m^2 about the centroid, normal to the link (ixx, izz); a slender rod
  has none about its own axis (iyy = 0). The tool frame `tip` is at the end of link 2.
  Use base_link = "base", tool_link = "tip". Gravity (0, 0, -9.81) is the loader's default.
-->
<robot name="paper_two_link">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0 1 0" rpy="0 0 0"/>
      <mass value="10"/>
      <inertia ixx="3.3333333333333335" ixy="0" ixz="0" iyy="0" iyz="0" izz="3.3333333333333335"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 1 0" rpy="0 0 0"/>
      <mass value="10"/>
      <inertia ixx="3.3333333333333335" ixy="0" ixz="0" iyy="0" iyz="0" izz="3.3333333333333335"/>
    </inertial>
  </link>
  <link name="tip"/>
  <joint name="joint1" type="continuous">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
  </joint>
  <joint name="joint2" type="continuous">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 2 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0 2 0" rpy="0 0 0"/>
  </joint>
</robot>

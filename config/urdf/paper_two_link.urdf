<?xml version="1.0"?>
<!-- The planar two-link arm of the paper's Section VI (Lichiardopol et al., Fig. 3).

     Two 0.6 m links of 2 kg, each a thin rod with J = m l^2 / 12 = 0.06 kg m^2 about its
     centre of mass (the z axis), joint axes along z: the arm moves in the horizontal x-y
     plane, so gravity along -z does no work and g(q) = 0, as in the paper.

     URDF joint angles are RELATIVE (joint2 is the forearm's angle from the upper arm); the
     paper's q are ABSOLUTE link angles from the x axis (docs/equations.md, errata (44)). Load it with
     robot.angles: absolute (UrdfArm(..., angles='absolute')) to get the paper's coordinates:
     theta1 = q1, theta2 = q2 - q1.

     The 30 kg load of the slave is not in this file: it is robot.payload_kg: 30 at frame
     `tip` (a point mass), so the same file also serves as the light master. -->
<robot name="paper_two_link">
  <link name="base"/>
  <joint name="joint1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1e4" upper="1e4" effort="1000" velocity="1000"/>
  </joint>
  <link name="link1">
    <inertial>
      <origin xyz="0.3 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.06"/>
    </inertial>
  </link>
  <joint name="joint2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0.6 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1e4" upper="1e4" effort="1000" velocity="1000"/>
  </joint>
  <link name="link2">
    <inertial>
      <origin xyz="0.3 0 0" rpy="0 0 0"/>
      <mass value="2.0"/>
      <inertia ixx="1e-9" ixy="0" ixz="0" iyy="0.06" iyz="0" izz="0.06"/>
    </inertial>
  </link>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0.6 0 0" rpy="0 0 0"/>
  </joint>
  <link name="tip"/>
</robot>

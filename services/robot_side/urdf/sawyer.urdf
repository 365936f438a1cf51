<?xml version="1.0"?>
<!--
  Rethink Robotics Sawyer (right arm, pedestal, head) for PyBullet, authored for this project from
  the kinematic and inertial numbers of sawyer_description (non-gazebo values; see docs/robot.md). No meshes: every visual is its collision primitive.
  Deviations from the original tree, none of which moves a frame of the arm chain:
  - the carrier links right_l1_2, right_l2_2, right_l4_2 (identity origins) are folded into their
    parents as second collision shapes, and controller_box / pedestal_feet into pedestal;
  - torso, the itb buttons, the screen and the head camera are left out;
  - every link has an inertial (PyBullet would give a link without one 1 kg): frames that carry
    nothing (base, right_hand, right_hand_camera) get 1e-08 kg.
-->
<robot name="sawyer">
  <!-- root; fixed to the world by the simulator -->
  <link name="base">
    <inertial>
      <origin xyz="1e-08 1e-08 1e-08" rpy="0 0 0"/>
      <mass value="1e-08"/>
      <inertia ixx="1e-08" ixy="0" ixz="0" iyy="1e-08" iyz="0" izz="1e-08"/>
    </inertial>
  </link>
  <joint name="pedestal_fixed" type="fixed">
    <parent link="base"/>
    <child link="pedestal"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="pedestal">
    <inertial>
      <origin xyz="0 0 -0.5" rpy="0 0 0"/>
      <mass value="60.86397744"/>
      <inertia ixx="5.0635929" ixy="0.00103417" ixz="0.80199628" iyy="6.08689388" iyz="0.00105311" izz="4.96191932"/>
    </inertial>
    <visual>
      <!-- pedestal -->
      <origin xyz="-0.02 0 -0.29" rpy="0 0 0"/>
      <geometry><cylinder length="0.62" radius="0.18"/></geometry>
      <material name="grey"><color rgba="0.25 0.25 0.27 1"/></material>
    </visual>
    <collision>
      <origin xyz="-0.02 0 -0.29" rpy="0 0 0"/>
      <geometry><cylinder length="0.62" radius="0.18"/></geometry>
    </collision>
    <visual>
      <!-- controller_box -->
      <origin xyz="-0.325 0 -0.38" rpy="0 0 0"/>
      <geometry><box size="0.22 0.4 0.53"/></geometry>
      <material name="grey"><color rgba="0.25 0.25 0.27 1"/></material>
    </visual>
    <collision>
      <origin xyz="-0.325 0 -0.38" rpy="0 0 0"/>
      <geometry><box size="0.22 0.4 0.53"/></geometry>
    </collision>
    <visual>
      <!-- pedestal_feet -->
      <origin xyz="-0.1225 0 -0.758" rpy="0 0 0"/>
      <geometry><box size="0.77 0.7 0.31"/></geometry>
      <material name="grey"><color rgba="0.25 0.25 0.27 1"/></material>
    </visual>
    <collision>
      <origin xyz="-0.1225 0 -0.758" rpy="0 0 0"/>
      <geometry><box size="0.77 0.7 0.31"/></geometry>
    </collision>
  </link>
  <joint name="right_arm_mount" type="fixed">
    <parent link="base"/>
    <child link="right_arm_base_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="right_arm_base_link">
    <inertial>
      <origin xyz="-0.0006241 -2.8025e-05 0.065404" rpy="0 0 0"/>
      <mass value="2.0687"/>
      <inertia ixx="0.0067599" ixy="-4.2024e-05" ixz="-6.1904e-07" iyy="0.0067877" iyz="1.5888e-05" izz="0.0074031"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><cylinder length="0.24" radius="0.08"/></geometry>
      <material name="grey"><color rgba="0.25 0.25 0.27 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.12" rpy="0 0 0"/>
      <geometry><cylinder length="0.24" radius="0.08"/></geometry>
    </collision>
  </link>
  <joint name="right_j0" type="revolute">
    <parent link="right_arm_base_link"/>
    <child link="right_l0"/>
    <origin xyz="0 0 0.08" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0503" upper="3.0503" velocity="1.74" effort="80.0"/>
  </joint>
  <link name="right_l0">
    <inertial>
      <origin xyz="0.024366 0.010969 0.14363" rpy="0 0 0"/>
      <mass value="5.3213"/>
      <inertia ixx="0.053314" ixy="0.0047093" ixz="0.011734" iyy="0.057902" iyz="0.0080179" izz="0.023659"/>
    </inertial>
    <visual>
      <origin xyz="0.08 0 0.23" rpy="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
      <material name="red"><color rgba="0.72 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0.08 0 0.23" rpy="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
  </link>
  <joint name="head_pan" type="revolute">
    <parent link="right_l0"/>
    <child link="head"/>
    <origin xyz="0 0 0.2965" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-5.0952" upper="0.9064" velocity="1.8" effort="8.0"/>
  </joint>
  <link name="head">
    <inertial>
      <origin xyz="0.0053207 -2.6549e-05 0.1021" rpy="0 0 0"/>
      <mass value="1.5795"/>
      <inertia ixx="0.011833" ixy="-4.4669e-06" ixz="4.9425e-05" iyy="0.0082709" iyz="4.2124e-07" izz="0.0049661"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><sphere radius="0.18"/></geometry>
      <material name="dark"><color rgba="0.1 0.1 0.1 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><sphere radius="0.18"/></geometry>
    </collision>
  </link>
  <joint name="right_j1" type="revolute">
    <parent link="right_l0"/>
    <child link="right_l1"/>
    <origin xyz="0.081 0.05 0.237" rpy="-1.57079632679 1.57079632679 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.8095" upper="2.2736" velocity="1.328" effort="80.0"/>
  </joint>
  <link name="right_l1">
    <inertial>
      <origin xyz="-0.0030849 -0.026811 0.092521" rpy="0 0 0"/>
      <mass value="4.505"/>
      <inertia ixx="0.022398" ixy="-0.00023986" ixz="-0.00029362" iyy="0.014613" iyz="-0.0060875" izz="0.017295"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1225" rpy="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
      <material name="red"><color rgba="0.72 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.1225" rpy="0 0 0"/>
      <geometry><sphere radius="0.07"/></geometry>
    </collision>
    <visual>
      <!-- right_l1_2 -->
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <geometry><cylinder length="0.14" radius="0.07"/></geometry>
      <material name="red"><color rgba="0.72 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.035" rpy="0 0 0"/>
      <geometry><cylinder length="0.14" radius="0.07"/></geometry>
    </collision>
  </link>
  <joint name="right_j2" type="revolute">
    <parent link="right_l1"/>
    <child link="right_l2"/>
    <origin xyz="0 -0.14 0.1425" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0426" upper="3.0426" velocity="1.957" effort="40.0"/>
  </joint>
  <link name="right_l2">
    <inertial>
      <origin xyz="-0.00016044 -0.014967 0.13582" rpy="0 0 0"/>
      <mass value="1.745"/>
      <inertia ixx="0.025506" ixy="4.4101e-06" ixz="1.4955e-05" iyy="0.0253" iyz="-0.0033204" izz="0.0034179"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder length="0.34" radius="0.06"/></geometry>
      <material name="red"><color rgba="0.72 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.08" rpy="0 0 0"/>
      <geometry><cylinder length="0.34" radius="0.06"/></geometry>
    </collision>
    <visual>
      <!-- right_l2_2 -->
      <origin xyz="0 0 0.26" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
      <material name="red"><color rgba="0.72 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.26" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <joint name="right_j3" type="revolute">
    <parent link="right_l2"/>
    <child link="right_l3"/>
    <origin xyz="0 -0.042 0.26" rpy="-1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0439" upper="3.0439" velocity="1.957" effort="40.0"/>
  </joint>
  <link name="right_l3">
    <inertial>
      <origin xyz="-0.0048135 -0.0281 -0.084154" rpy="0 0 0"/>
      <mass value="2.5097"/>
      <inertia ixx="0.01016" ixy="-9.7452e-06" ixz="0.00026624" iyy="0.0065685" iyz="0.0030316" izz="0.0069078"/>
    </inertial>
    <visual>
      <origin xyz="0 -0.01 -0.12" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
      <material name="red"><color rgba="0.72 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 -0.01 -0.12" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <joint name="right_j4" type="revolute">
    <parent link="right_l3"/>
    <child link="right_l4"/>
    <origin xyz="0 -0.125 -0.1265" rpy="1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9761" upper="2.9761" velocity="3.485" effort="9.0"/>
  </joint>
  <link name="right_l4">
    <inertial>
      <origin xyz="-0.0018844 0.0069001 0.1341" rpy="0 0 0"/>
      <mass value="1.1136"/>
      <inertia ixx="0.013557" ixy="1.8109e-05" ixz="0.00013523" iyy="0.013555" iyz="0.0010561" izz="0.0013658"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder length="0.30" radius="0.045"/></geometry>
      <material name="red"><color rgba="0.72 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.11" rpy="0 0 0"/>
      <geometry><cylinder length="0.30" radius="0.045"/></geometry>
    </collision>
    <visual>
      <!-- right_l4_2 -->
      <origin xyz="0 0.01 0.26" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
      <material name="red"><color rgba="0.72 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0.01 0.26" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <joint name="right_j5" type="revolute">
    <parent link="right_l4"/>
    <child link="right_l5"/>
    <origin xyz="0 0.031 0.275" rpy="-1.57079632679 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.9761" upper="2.9761" velocity="3.485" effort="9.0"/>
  </joint>
  <link name="right_l5">
    <inertial>
      <origin xyz="0.0061133 -0.023697 0.076416" rpy="0 0 0"/>
      <mass value="1.5625"/>
      <inertia ixx="0.0047328" ixy="0.00011526" ixz="4.6269e-05" iyy="0.0029676" iyz="-0.0011557" izz="0.0031762"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
      <material name="red"><color rgba="0.72 0.08 0.08 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.1" rpy="0 0 0"/>
      <geometry><sphere radius="0.06"/></geometry>
    </collision>
  </link>
  <joint name="right_hand_camera" type="fixed">
    <parent link="right_l5"/>
    <child link="right_hand_camera"/>
    <origin xyz="0.039552 -0.033 0.0695" rpy="0 1.57079632679 0"/>
  </joint>
  <link name="right_hand_camera">
    <inertial>
      <origin xyz="1e-08 1e-08 1e-08" rpy="0 0 0"/>
      <mass value="1e-08"/>
      <inertia ixx="1e-08" ixy="0" ixz="0" iyy="1e-08" iyz="0" izz="1e-08"/>
    </inertial>
  </link>
  <joint name="right_j6" type="revolute">
    <parent link="right_l5"/>
    <child link="right_l6"/>
    <origin xyz="0 -0.11 0.1053" rpy="-1.57079632679 -0.17453 3.1416"/>
    <axis xyz="0 0 1"/>
    <limit lower="-4.7124" upper="4.7124" velocity="4.545" effort="9.0"/>
  </joint>
  <link name="right_l6">
    <inertial>
      <origin xyz="-8.0726e-06 0.0085838 -0.0049566" rpy="0 0 0"/>
      <mass value="0.3292"/>
      <inertia ixx="0.00031105" ixy="1.4771e-06" ixz="-3.7074e-07" iyy="0.00021549" iyz="-8.4533e-06" izz="0.00035976"/>
    </inertial>
    <visual>
      <origin xyz="0 0.015 -0.01" rpy="0 0 0"/>
      <geometry><cylinder length="0.05" radius="0.055"/></geometry>
      <material name="grey"><color rgba="0.25 0.25 0.27 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0.015 -0.01" rpy="0 0 0"/>
      <geometry><cylinder length="0.05" radius="0.055"/></geometry>
    </collision>
  </link>
  <joint name="right_hand" type="fixed">
    <parent link="right_l6"/>
    <child link="right_hand"/>
    <origin xyz="0 0 0.0245" rpy="0 0 1.570796"/>
  </joint>
  <link name="right_hand">
    <inertial>
      <origin xyz="1e-08 1e-08 1e-08" rpy="0 0 0"/>
      <mass value="1e-08"/>
      <inertia ixx="1e-08" ixy="0" ixz="0" iyy="1e-08" iyz="0" izz="1e-08"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder length="0.03" radius="0.035"/></geometry>
      <material name="grey"><color rgba="0.25 0.25 0.27 1"/></material>
    </visual>
    <collision>
      <origin xyz="0 0 0.02" rpy="0 0 0"/>
      <geometry><cylinder length="0.03" radius="0.035"/></geometry>
    </collision>
  </link>
</robot>

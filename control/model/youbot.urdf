<?xml version="1.0"?>
<!--
  KUKA youBot (omnidirectional base + 5-DOF arm + two-finger gripper) for youbot-hil.

  Written from the published youbot_description geometry (see shared/design/YOUBOT_FACTS.md).

  Conventions
  * Base: three virtual joints from the world-fixed root link `odom`: base_x (prismatic
    along world x), base_y (prismatic along world y), base_yaw (revolute about z). Their
    position limits are placeholders (+-1000 m, +-1000 rad): the base is unbounded and the
    yaw is a plain revolute (nq = 1) so that q and v have the same size. base_link sits
    0.084 m above the floor (youbot_description's base_footprint -> base_link offset).
  * Arm joint angles are the DRIVER convention: 0 at the mechanical stop (home), the real
    limits of the KUKA driver as URDF limits, with the joint origin rotations and axes of
    youbot_description (J1 yaw 170 deg about -z, J2 pitch -65 deg, J3 pitch 146 deg,
    J4 pitch -102.5 deg, J5 yaw 167.5 deg about -z). So a driver angle is used as a URDF
    joint angle unchanged (no offset, no sign flip). The candle pose (arm straight up) is
    q = (2.9496, 1.1345, -2.5482, 1.7890, 2.9234).
  * Velocity limits pi/2 rad/s per arm joint (user manual: 90 deg/s).
  * Gripper: two prismatic fingers, 0 .. 0.0115 m each, 0.046 m beyond the palm.
  * tool_link: the grasp point between the finger pads, 0.066 m beyond the palm
    (fingers 0.046 m + half of a 0.04 m pad). The control layer adds its own
    configurable `tool` frame relative to tool_link.
  * Collision geometry: boxes and cylinders (no meshes), for visualisation and
    coarse checks; the obstacle tasks use the link segments between joint frames.
-->
<robot name="youbot">
  <link name="odom"/>
  <link name="base_x_link"/>
  <link name="base_y_link"/>

  <joint name="base_x" type="prismatic">
    <parent link="odom"/>
    <child link="base_x_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-1000" upper="1000" effort="1000" velocity="0.8"/>
  </joint>
  <joint name="base_y" type="prismatic">
    <parent link="base_x_link"/>
    <child link="base_y_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1000" upper="1000" effort="1000" velocity="0.8"/>
  </joint>
  <joint name="base_yaw" type="revolute">
    <parent link="base_y_link"/>
    <child link="base_footprint"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1000" upper="1000" effort="1000" velocity="1.5707963"/>
  </joint>

  <link name="base_footprint"/>
  <joint name="base_footprint_joint" type="fixed">
    <parent link="base_footprint"/>
    <child link="base_link"/>
    <origin xyz="0 0 0.084" rpy="0 0 0"/>
  </joint>
  <link name="base_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="20.0"/>
      <inertia ixx="0.268" ixy="0" ixz="0" iyy="0.594" iyz="0" izz="0.796"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <geometry><box size="0.58 0.376 0.14"/></geometry>
    </collision>
  </link>

  <!-- arm -->
  <joint name="arm_joint_0" type="fixed">
    <parent link="base_link"/>
    <child link="arm_link_0"/>
    <origin xyz="0.143 0 0.046" rpy="0 0 0"/>
  </joint>
  <link name="arm_link_0">
    <inertial>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <mass value="0.961"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.003"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.05" rpy="0 0 0"/>
      <geometry><cylinder radius="0.08" length="0.10"/></geometry>
    </collision>
  </link>

  <joint name="arm_joint_1" type="revolute">
    <parent link="arm_link_0"/>
    <child link="arm_link_1"/>
    <origin xyz="0.024 0 0.096" rpy="0 0 2.9670597"/>
    <axis xyz="0 0 -1"/>
    <limit lower="0.0100692" upper="5.84014" effort="9.5" velocity="1.5707963"/>
  </joint>
  <link name="arm_link_1">
    <inertial>
      <origin xyz="0.01 0 -0.01" rpy="0 0 0"/>
      <mass value="0.845"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.002"/>
    </inertial>
    <collision>
      <origin xyz="0.01 0 -0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.06" length="0.08"/></geometry>
    </collision>
  </link>

  <joint name="arm_joint_2" type="revolute">
    <parent link="arm_link_1"/>
    <child link="arm_link_2"/>
    <origin xyz="0.033 0 0.019" rpy="0 -1.1344640 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0100692" upper="2.61799" effort="9.5" velocity="1.5707963"/>
  </joint>
  <link name="arm_link_2">
    <inertial>
      <origin xyz="0 0 0.0775" rpy="0 0 0"/>
      <mass value="2.412"/>
      <inertia ixx="0.006" ixy="0" ixz="0" iyy="0.006" iyz="0" izz="0.002"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0775" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.155"/></geometry>
    </collision>
  </link>

  <joint name="arm_joint_3" type="revolute">
    <parent link="arm_link_2"/>
    <child link="arm_link_3"/>
    <origin xyz="0 0 0.155" rpy="0 2.5481807 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-5.02655" upper="-0.015708" effort="6" velocity="1.5707963"/>
  </joint>
  <link name="arm_link_3">
    <inertial>
      <origin xyz="0 0 0.0675" rpy="0 0 0"/>
      <mass value="1.155"/>
      <inertia ixx="0.003" ixy="0" ixz="0" iyy="0.003" iyz="0" izz="0.001"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.0675" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.135"/></geometry>
    </collision>
  </link>

  <joint name="arm_joint_4" type="revolute">
    <parent link="arm_link_3"/>
    <child link="arm_link_4"/>
    <origin xyz="0 0 0.135" rpy="0 -1.7889625 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0.0221239" upper="3.4292" effort="2" velocity="1.5707963"/>
  </joint>
  <link name="arm_link_4">
    <inertial>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <mass value="0.934"/>
      <inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.065" rpy="0 0 0"/>
      <geometry><cylinder radius="0.035" length="0.13"/></geometry>
    </collision>
  </link>

  <joint name="arm_joint_5" type="revolute">
    <parent link="arm_link_4"/>
    <child link="arm_link_5"/>
    <origin xyz="-0.002 0 0.130" rpy="0 0 2.9234264"/>
    <axis xyz="0 0 -1"/>
    <limit lower="0.110619" upper="5.64159" effort="1" velocity="1.5707963"/>
  </joint>
  <link name="arm_link_5">
    <inertial>
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <mass value="0.877"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.01" rpy="0 0 0"/>
      <geometry><cylinder radius="0.04" length="0.02"/></geometry>
    </collision>
  </link>

  <!-- gripper -->
  <joint name="gripper_palm_joint" type="fixed">
    <parent link="arm_link_5"/>
    <child link="gripper_palm_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="gripper_palm_link">
    <inertial>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <mass value="0.251"/>
      <inertia ixx="0.0002" ixy="0" ixz="0" iyy="0.0002" iyz="0" izz="0.0002"/>
    </inertial>
    <collision>
      <origin xyz="0 0 0.025" rpy="0 0 0"/>
      <geometry><box size="0.04 0.1 0.05"/></geometry>
    </collision>
  </link>

  <joint name="gripper_finger_joint_l" type="prismatic">
    <parent link="gripper_palm_link"/>
    <child link="gripper_finger_link_l"/>
    <origin xyz="0 0.0082 0.046" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="0" upper="0.0115" effort="1" velocity="0.1"/>
  </joint>
  <link name="gripper_finger_link_l">
    <inertial>
      <origin xyz="0 0.005 0.02" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.00001" iyz="0" izz="0.00001"/>
    </inertial>
    <collision>
      <origin xyz="0 0.005 0.02" rpy="0 0 0"/>
      <geometry><box size="0.02 0.01 0.04"/></geometry>
    </collision>
  </link>

  <joint name="gripper_finger_joint_r" type="prismatic">
    <parent link="gripper_palm_link"/>
    <child link="gripper_finger_link_r"/>
    <origin xyz="0 -0.0082 0.046" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <limit lower="0" upper="0.0115" effort="1" velocity="0.1"/>
  </joint>
  <link name="gripper_finger_link_r">
    <inertial>
      <origin xyz="0 -0.005 0.02" rpy="0 0 0"/>
      <mass value="0.01"/>
      <inertia ixx="0.00001" ixy="0" ixz="0" iyy="0.00001" iyz="0" izz="0.00001"/>
    </inertial>
    <collision>
      <origin xyz="0 -0.005 0.02" rpy="0 0 0"/>
      <geometry><box size="0.02 0.01 0.04"/></geometry>
    </collision>
  </link>

  <joint name="tool_joint" type="fixed">
    <parent link="gripper_palm_link"/>
    <child link="tool_link"/>
    <origin xyz="0 0 0.066" rpy="0 0 0"/>
  </joint>
  <link name="tool_link"/>
</robot>

<?xml version="1.0"?>
<!--
  Kobuki / TurtleBot 2 base, written for sarl (not copied from kobuki_description).
  Frame: base_link sits on the ground under the wheel axle (what ROS calls base_footprint).
  Dimensions from the Kobuki specification: wheel radius 0.035 m, wheel separation 0.230 m,
  base cylinder radius 0.177 m, height 0.109 m, mass 2.4 kg. Wheels are spheres of radius 0.035 m
  (symmetric single-point contact: drives straight, repeatable); casters are spheres of radius
  0.017 m with zero friction, the rear one 2 mm above the ground, as on the real base.
-->
<robot name="sarl_kobuki">
  <material name="charcoal"><color rgba="0.15 0.15 0.15 1"/></material>
  <material name="steel"><color rgba="0.6 0.6 0.65 1"/></material>
  <material name="rubber"><color rgba="0.05 0.05 0.05 1"/></material>

  <link name="base_link">
    <inertial>
      <origin xyz="0.01 0 0.0697" rpy="0 0 0"/>
      <mass value="2.4"/>
      <inertia ixx="0.019995" ixy="0" ixz="0" iyy="0.019995" iyz="0" izz="0.03675"/>
    </inertial>
    <visual>
      <origin xyz="0 0 0.0697" rpy="0 0 0"/>
      <geometry><cylinder radius="0.177" length="0.109"/></geometry>
      <material name="charcoal"/>
    </visual>
    <visual>
      <!-- TurtleBot 2 top plate, visual only (the modelled stack weighs a few grams) -->
      <origin xyz="0 0 0.377" rpy="0 0 0"/>
      <geometry><cylinder radius="0.16" length="0.006"/></geometry>
      <material name="steel"/>
    </visual>
    <collision>
      <origin xyz="0 0 0.0697" rpy="0 0 0"/>
      <geometry><cylinder radius="0.177" length="0.109"/></geometry>
    </collision>
  </link>

  <link name="wheel_left_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="0.00002" ixy="0" ixz="0" iyy="0.00002" iyz="0" izz="0.00003"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.035" length="0.021"/></geometry>
      <material name="rubber"/>
    </visual>
    <collision>
      <geometry><sphere radius="0.035"/></geometry>
    </collision>
  </link>
  <joint name="wheel_left_joint" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_left_link"/>
    <origin xyz="0 0.115 0.0352" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>

  <link name="wheel_right_link">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="0.05"/>
      <inertia ixx="0.00002" ixy="0" ixz="0" iyy="0.00002" iyz="0" izz="0.00003"/>
    </inertial>
    <visual>
      <geometry><cylinder radius="0.035" length="0.021"/></geometry>
      <material name="rubber"/>
    </visual>
    <collision>
      <geometry><sphere radius="0.035"/></geometry>
    </collision>
  </link>
  <joint name="wheel_right_joint" type="continuous">
    <parent link="base_link"/>
    <child link="wheel_right_link"/>
    <origin xyz="0 -0.115 0.0352" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
  </joint>

  <link name="caster_front_link">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="0.000001" ixy="0" ixz="0" iyy="0.000001" iyz="0" izz="0.000001"/>
    </inertial>
    <collision><geometry><sphere radius="0.017"/></geometry></collision>
    <contact><lateral_friction value="0"/><rolling_friction value="0"/><spinning_friction value="0"/></contact>
  </link>
  <joint name="caster_front_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster_front_link"/>
    <origin xyz="0.115 0 0.0172" rpy="0 0 0"/>
  </joint>

  <link name="caster_back_link">
    <inertial>
      <mass value="0.01"/>
      <inertia ixx="0.000001" ixy="0" ixz="0" iyy="0.000001" iyz="0" izz="0.000001"/>
    </inertial>
    <collision><geometry><sphere radius="0.017"/></geometry></collision>
    <contact><lateral_friction value="0"/><rolling_friction value="0"/><spinning_friction value="0"/></contact>
  </link>
  <joint name="caster_back_joint" type="fixed">
    <parent link="base_link"/>
    <child link="caster_back_link"/>
    <origin xyz="-0.135 0 0.0192" rpy="0 0 0"/>
  </joint>
</robot>

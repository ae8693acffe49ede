<?xml version="1.0"?>
<!-- Franka Emika Panda (kinematics, inertias and collision meshes from pybullet_data/franka_panda, Apache-2.0, see LICENSE.txt)
     with the hand replaced by a hand-pruner end effector (prune_eval). TCP: the middle of the open jaw,
     z out of the jaw, y across the jaw (from the anvil to the blade), x along the branch that the jaw holds,
     which is the normal of the blade plane. -->
<robot name="panda_pruner">
  <link name="panda_link0">
    <inertial><origin rpy="0 0 0" xyz="0 0 0.05"/><mass value="2.9"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <visual><geometry><mesh filename="meshes/link0.obj"/></geometry><material name="white"><color rgba="0.95 0.95 0.95 1"/></material></visual>
    <collision><geometry><mesh filename="meshes/link0.obj"/></geometry></collision>
  </link>
  <joint name="panda_joint1" type="revolute">
    <origin rpy="0 0 0" xyz="0 0 0.333"/>
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <axis xyz="0 0 1"/>
    <limit effort="87" lower="-2.9671" upper="2.9671" velocity="2.1750"/>
  </joint>
  <link name="panda_link1">
    <inertial><origin rpy="0 0 0" xyz="0 -0.04 -0.05"/><mass value="2.7"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <visual><geometry><mesh filename="meshes/link1.obj"/></geometry><material name="white"><color rgba="0.95 0.95 0.95 1"/></material></visual>
    <collision><geometry><mesh filename="meshes/link1.obj"/></geometry></collision>
  </link>
  <joint name="panda_joint2" type="revolute">
    <origin rpy="-1.57079632679 0 0" xyz="0 0 0"/>
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <axis xyz="0 0 1"/>
    <limit effort="87" lower="-1.8326" upper="1.8326" velocity="2.1750"/>
  </joint>
  <link name="panda_link2">
    <inertial><origin rpy="0 0 0" xyz="0 -0.04 0.06"/><mass value="2.73"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <visual><geometry><mesh filename="meshes/link2.obj"/></geometry><material name="white"><color rgba="0.95 0.95 0.95 1"/></material></visual>
    <collision><geometry><mesh filename="meshes/link2.obj"/></geometry></collision>
  </link>
  <joint name="panda_joint3" type="revolute">
    <origin rpy="1.57079632679 0 0" xyz="0 -0.316 0"/>
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <axis xyz="0 0 1"/>
    <limit effort="87" lower="-2.9671" upper="2.9671" velocity="2.1750"/>
  </joint>
  <link name="panda_link3">
    <inertial><origin rpy="0 0 0" xyz="0.01 0.01 -0.05"/><mass value="2.04"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <visual><geometry><mesh filename="meshes/link3.obj"/></geometry><material name="white"><color rgba="0.95 0.95 0.95 1"/></material></visual>
    <collision><geometry><mesh filename="meshes/link3.obj"/></geometry></collision>
  </link>
  <joint name="panda_joint4" type="revolute">
    <origin rpy="1.57079632679 0 0" xyz="0.0825 0 0"/>
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <axis xyz="0 0 1"/>
    <limit effort="87" lower="-3.1416" upper="0.0" velocity="2.1750"/>
  </joint>
  <link name="panda_link4">
    <inertial><origin rpy="0 0 0" xyz="-0.03 0.03 0.02"/><mass value="2.08"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <visual><geometry><mesh filename="meshes/link4.obj"/></geometry><material name="white"><color rgba="0.95 0.95 0.95 1"/></material></visual>
    <collision><geometry><mesh filename="meshes/link4.obj"/></geometry></collision>
  </link>
  <joint name="panda_joint5" type="revolute">
    <origin rpy="-1.57079632679 0 0" xyz="-0.0825 0.384 0"/>
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <axis xyz="0 0 1"/>
    <limit effort="12" lower="-2.9671" upper="2.9671" velocity="2.6100"/>
  </joint>
  <link name="panda_link5">
    <inertial><origin rpy="0 0 0" xyz="0 0.04 -0.12"/><mass value="3"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <visual><geometry><mesh filename="meshes/link5.obj"/></geometry><material name="white"><color rgba="0.95 0.95 0.95 1"/></material></visual>
    <collision><geometry><mesh filename="meshes/link5.obj"/></geometry></collision>
  </link>
  <joint name="panda_joint6" type="revolute">
    <origin rpy="1.57079632679 0 0" xyz="0 0 0"/>
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <axis xyz="0 0 1"/>
    <limit effort="12" lower="-0.0873" upper="3.8223" velocity="2.6100"/>
  </joint>
  <link name="panda_link6">
    <inertial><origin rpy="0 0 0" xyz="0.04 0 0"/><mass value="1.3"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <visual><geometry><mesh filename="meshes/link6.obj"/></geometry><material name="white"><color rgba="0.95 0.95 0.95 1"/></material></visual>
    <collision><geometry><mesh filename="meshes/link6.obj"/></geometry></collision>
  </link>
  <joint name="panda_joint7" type="revolute">
    <origin rpy="1.57079632679 0 0" xyz="0.088 0 0"/>
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <axis xyz="0 0 1"/>
    <limit effort="12" lower="-2.9671" upper="2.9671" velocity="2.6100"/>
  </joint>
  <link name="panda_link7">
    <inertial><origin rpy="0 0 0" xyz="0 0 0.08"/><mass value=".2"/><inertia ixx="0.1" ixy="0" ixz="0" iyy="0.1" iyz="0" izz="0.1"/></inertial>
    <visual><geometry><mesh filename="meshes/link7.obj"/></geometry><material name="white"><color rgba="0.95 0.95 0.95 1"/></material></visual>
    <collision><geometry><mesh filename="meshes/link7.obj"/></geometry></collision>
  </link>
  <link name="panda_link8"><inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial></link>
  <joint name="panda_joint8" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 0.107"/>
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
  </joint>
  <link name="pruner">
    <inertial><origin rpy="0 0 0" xyz="0.025 0 0.06"/><mass value="0.8"/><inertia ixx="0.002" ixy="0" ixz="0" iyy="0.002" iyz="0" izz="0.001"/></inertial>
    <visual><origin rpy="0 0 0" xyz="0.028 0 0.0525"/><geometry><box size="0.06 0.08 0.105"/></geometry><material name="orange"><color rgba="0.95 0.45 0.1 1"/></material></visual>
    <collision><origin rpy="0 0 0" xyz="0.028 0 0.0525"/><geometry><box size="0.06 0.08 0.105"/></geometry></collision>
    <visual><origin rpy="0 0 0" xyz="0.018 0 0.115"/><geometry><box size="0.04 0.07 0.02"/></geometry><material name="grey"><color rgba="0.3 0.3 0.3 1"/></material></visual>
    <collision><origin rpy="0 0 0" xyz="0.018 0 0.115"/><geometry><box size="0.04 0.07 0.02"/></geometry></collision>
    <visual><origin rpy="0 0 0" xyz="0 0.021 0.1525"/><geometry><box size="0.004 0.012 0.055"/></geometry><material name="steel"><color rgba="0.75 0.75 0.8 1"/></material></visual>
    <collision><origin rpy="0 0 0" xyz="0 0.021 0.1525"/><geometry><box size="0.004 0.012 0.055"/></geometry></collision>
    <visual><origin rpy="0 0 0" xyz="0.003 -0.021 0.1525"/><geometry><box size="0.010 0.012 0.055"/></geometry><material name="grey"><color rgba="0.3 0.3 0.3 1"/></material></visual>
    <collision><origin rpy="0 0 0" xyz="0.003 -0.021 0.1525"/><geometry><box size="0.010 0.012 0.055"/></geometry></collision>
  </link>
  <joint name="pruner_mount" type="fixed">
    <origin rpy="0 0 -0.785398163397" xyz="0 0 0"/>
    <parent link="panda_link8"/>
    <child link="pruner"/>
  </joint>
  <link name="pruner_tcp"><inertial><origin rpy="0 0 0" xyz="0 0 0"/><mass value="0.001"/><inertia ixx="1e-6" ixy="0" ixz="0" iyy="1e-6" iyz="0" izz="1e-6"/></inertial></link>
  <joint name="pruner_tcp_joint" type="fixed">
    <origin rpy="0 0 0" xyz="0 0 0.1525"/>
    <parent link="pruner"/>
    <child link="pruner_tcp"/>
  </joint>
</robot>

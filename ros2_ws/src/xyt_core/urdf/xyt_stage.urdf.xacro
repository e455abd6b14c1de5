<?xml version="1.0"?>
<!--
  URDF of the XYTheta micropositioner (xyt): two prismatic stages X, Y and a rotary
  stage Theta carrying a tool tip, seen by a microscope camera. SI units (m, rad).

  This file mirrors xyt_core.model.urdf.stage_urdf (the tests check that expanding
  it gives the same URDF); urdf/xyt_stage.urdf is its expansion with the defaults,
  the nominal values of the paper. Calibrated values: pass them as arguments, e.g.
    xacro xyt_stage.urdf.xacro gamma:=-0.0096 length:=8.69e-05 tau:=4.31
  or export a stored calibration with `self_calib export-urdf` (no ROS graph needed).

  Frames (docs/urdf.md), following the DH chain of xyt_calibration.kinematics
  (paper II-A, Table I, eq. 1):
    base_link             the robot frame R (x_R, y_R in the stage plane, z_R up)
    stage_x_joint         origin R_T_0 Rot_z(pi/2); slides along its z = x_R
    x_carriage            DH frame 1
    stage_y_joint         origin Rot_x(pi/2 - gamma) Rot_z(pi/2); slides along its
                          z = (sin gamma, cos gamma, 0) in R
    y_carriage            DH frame 2
    stage_theta_joint     origin Rot_x(pi/2); turns about its z = z_R
    rotary_table          DH frame 3 = Rot_z(Theta - gamma) in R
    tool_tip_joint        3_T_t = Rot_z(tau) Trans_x(L)
    tool_tip              x_R = X + Y sin(gamma) + L cos(Theta - gamma + tau),
                          y_R = Y cos(gamma) + L sin(Theta - gamma + tau), z_R = 0
    camera_optical_frame  eq. 8: a point's pixel (u, v) = its (x, y) in this frame
                          divided by lambda. Origin: the robot-frame point seen at
                          pixel (0, 0); x, y along the image's u, v; z into the scene
                          (ROS optical convention). Rotation Rot_z(zeta) Rot_y(pi).
                          Its visual image_field_of_view is the image: width x lambda
                          by height x lambda.
  Joint efforts are not modelled (0); velocities are the driver's configured ones.
-->
<robot name="xyt_stage" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <!-- geometry (eq. 1): the paper's self-calibration, Table II -->
  <xacro:arg name="gamma" default="-0.0096"/>      <!-- [rad] deviation of X-Y from perpendicular -->
  <xacro:arg name="length" default="8.69e-05"/>    <!-- [m] L, tool tip to the Theta axis -->
  <xacro:arg name="tau" default="4.31"/>           <!-- [rad] direction of the tool tip on the table -->
  <!-- image frame (eq. 8): the paper's Table III and lambda of III-A -->
  <xacro:arg name="scale" default="9.379e-07"/>    <!-- [m/px] lambda -->
  <xacro:arg name="zeta" default="-0.025"/>        <!-- [rad] -->
  <xacro:arg name="u0" default="841.093"/>         <!-- [px] image of the robot frame origin -->
  <xacro:arg name="v0" default="157.548"/>         <!-- [px] -->
  <xacro:arg name="image_width" default="1024.0"/> <!-- [px] -->
  <xacro:arg name="image_height" default="768.0"/> <!-- [px] -->
  <!-- soft limits and velocities: xyt_driver/config/driver.yaml -->
  <xacro:arg name="x_min" default="-0.0075"/>
  <xacro:arg name="x_max" default="0.0075"/>
  <xacro:arg name="y_min" default="-0.0075"/>
  <xacro:arg name="y_max" default="0.0075"/>
  <xacro:arg name="theta_min" default="-6.283185307179586"/>
  <xacro:arg name="theta_max" default="6.283185307179586"/>
  <xacro:arg name="x_velocity" default="0.001"/>
  <xacro:arg name="y_velocity" default="0.001"/>
  <xacro:arg name="theta_velocity" default="0.7854"/>

  <!-- k_: geometry, c_: camera (gamma and tau would shadow math.gamma, math.tau) -->
  <xacro:property name="k_gamma" value="$(arg gamma)"/>
  <xacro:property name="k_length" value="$(arg length)"/>
  <xacro:property name="k_tau" value="$(arg tau)"/>
  <xacro:property name="c_scale" value="$(arg scale)"/>
  <xacro:property name="c_zeta" value="$(arg zeta)"/>
  <xacro:property name="c_u0" value="$(arg u0)"/>
  <xacro:property name="c_v0" value="$(arg v0)"/>
  <xacro:property name="c_width" value="$(arg image_width)"/>
  <xacro:property name="c_height" value="$(arg image_height)"/>

  <material name="xyt_base"><color rgba="0.3 0.3 0.3 1"/></material>
  <material name="xyt_x"><color rgba="0.55 0.6 0.7 1"/></material>
  <material name="xyt_y"><color rgba="0.7 0.7 0.75 1"/></material>
  <material name="xyt_table"><color rgba="0.8 0.6 0.3 1"/></material>
  <material name="xyt_tool"><color rgba="0.9 0.1 0.1 1"/></material>
  <material name="xyt_image"><color rgba="0.2 0.6 1.0 0.3"/></material>

  <!-- Visuals sit below the tool plane z_R = 0; sizes are in each link's own axes
       (x_carriage: x = z_R, z = x_R; y_carriage: y = -z_R, z = the Y axis). -->
  <xacro:macro name="stage_link" params="name material *geometry xyz">
    <link name="${name}">
      <visual name="${name}_visual">
        <origin xyz="${xyz}" rpy="0 0 0"/>
        <geometry><xacro:insert_block name="geometry"/></geometry>
        <material name="${material}"/>
      </visual>
    </link>
  </xacro:macro>
  <xacro:stage_link name="base_link" material="xyt_base" xyz="0 0 -0.035">
    <box size="0.08 0.08 0.01"/>
  </xacro:stage_link>
  <xacro:stage_link name="x_carriage" material="xyt_x" xyz="-0.025 0 0">
    <box size="0.01 0.06 0.06"/>
  </xacro:stage_link>
  <xacro:stage_link name="y_carriage" material="xyt_y" xyz="0 0.015 0">
    <box size="0.06 0.01 0.06"/>
  </xacro:stage_link>
  <xacro:stage_link name="rotary_table" material="xyt_table" xyz="0 0 -0.0051">
    <cylinder radius="0.018" length="0.01"/>
  </xacro:stage_link>
  <xacro:stage_link name="tool_tip" material="xyt_tool" xyz="0 0 0">
    <sphere radius="5e-06"/>
  </xacro:stage_link>
  <link name="camera_optical_frame">
    <visual name="image_field_of_view">
      <origin xyz="${c_width*c_scale/2} ${c_height*c_scale/2} 0" rpy="0 0 0"/>
      <geometry><box size="${c_width*c_scale} ${c_height*c_scale} 1e-07"/></geometry>
      <material name="xyt_image"/>
    </visual>
  </link>

  <!-- R_T_0 Rot_z(pi/2) = Rot_y(pi/2) Rot_z(pi) = rpy (pi, -pi/2, 0) -->
  <joint name="stage_x_joint" type="prismatic">
    <origin xyz="0 0 0" rpy="${pi} ${-pi/2} 0"/>
    <parent link="base_link"/>
    <child link="x_carriage"/>
    <axis xyz="0 0 1"/>
    <limit lower="$(arg x_min)" upper="$(arg x_max)" effort="0" velocity="$(arg x_velocity)"/>
  </joint>
  <!-- Rot_x(pi/2 - gamma) Rot_z(pi/2) = rpy (0, gamma - pi/2, pi/2) -->
  <joint name="stage_y_joint" type="prismatic">
    <origin xyz="0 0 0" rpy="0 ${k_gamma - pi/2} ${pi/2}"/>
    <parent link="x_carriage"/>
    <child link="y_carriage"/>
    <axis xyz="0 0 1"/>
    <limit lower="$(arg y_min)" upper="$(arg y_max)" effort="0" velocity="$(arg y_velocity)"/>
  </joint>
  <!-- Rot_x(pi/2) -->
  <joint name="stage_theta_joint" type="revolute">
    <origin xyz="0 0 0" rpy="${pi/2} 0 0"/>
    <parent link="y_carriage"/>
    <child link="rotary_table"/>
    <axis xyz="0 0 1"/>
    <limit lower="$(arg theta_min)" upper="$(arg theta_max)" effort="0"
           velocity="$(arg theta_velocity)"/>
  </joint>
  <!-- 3_T_t = Rot_z(tau) Trans_x(L) -->
  <joint name="tool_tip_joint" type="fixed">
    <origin xyz="${k_length*cos(k_tau)} ${k_length*sin(k_tau)} 0" rpy="0 0 ${k_tau}"/>
    <parent link="rotary_table"/>
    <child link="tool_tip"/>
  </joint>
  <!-- Rot_z(zeta) Rot_y(pi) = rpy (0, pi, zeta); origin: the point seen at pixel (0, 0),
       -lambda Rot_z(zeta) Rot_y(pi) (u0, v0, 0) -->
  <joint name="camera_optical_joint" type="fixed">
    <origin xyz="${c_scale*(cos(c_zeta)*c_u0 + sin(c_zeta)*c_v0)} ${c_scale*(sin(c_zeta)*c_u0 - cos(c_zeta)*c_v0)} 0"
            rpy="0 ${pi} ${c_zeta}"/>
    <parent link="base_link"/>
    <child link="camera_optical_frame"/>
  </joint>
</robot>

<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xyt_calibration</name>
  <version>0.1.0</version>
  <description>Kinematic calibration (self and classical, differential evolution), ISO 9283 validation, inverse kinematics, session recording and replay.</description>
  <maintainer email="xyt-maintainers@femto-st.example.org">xyt maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>xyt_bags</exec_depend>
  <exec_depend>xyt_common</exec_depend>
  <exec_depend>xyt_core</exec_depend>
  <exec_depend>xyt_sim</exec_depend>
  <exec_depend>xyt_driver</exec_depend>
  <exec_depend>xyt_interfaces</exec_depend>
  <exec_depend>xyt_testing</exec_depend>
  <exec_depend>xyt_vision</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>builtin_interfaces</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yourdfpy-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

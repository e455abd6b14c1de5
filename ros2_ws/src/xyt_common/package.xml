<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xyt_common</name>
  <version>0.1.0</version>
  <description>The small common ROS layer of xyt: node runner, rclpy workarounds, ROS domain claim, parameter schema, graph names, Calibration message conversion, requests with timeouts.</description>
  <maintainer email="xyt-maintainers@femto-st.example.org">xyt maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>xyt_core</exec_depend>
  <exec_depend>xyt_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>

  <test_depend>action_msgs</test_depend>
  <test_depend>builtin_interfaces</test_depend>
  <test_depend>lifecycle_msgs</test_depend>
  <test_depend>std_msgs</test_depend>
  <test_depend>std_srvs</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

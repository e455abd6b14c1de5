<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xyt_testing</name>
  <version>0.1.0</version>
  <description>Test helpers of xyt (test-only): an in-process ROS harness, node processes, waits, the ROS-free simulated bench.</description>
  <maintainer email="xyt-maintainers@femto-st.example.org">xyt maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>xyt_common</exec_depend>
  <exec_depend>xyt_core</exec_depend>
  <exec_depend>xyt_interfaces</exec_depend>
  <exec_depend>xyt_sim</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-pytest</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yaml</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

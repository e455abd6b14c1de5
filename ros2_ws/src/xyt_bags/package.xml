<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xyt_bags</name>
  <version>0.1.0</version>
  <description>rosbag2 session bags of xyt: reading and writing with rosbags, datasets from bags, record_session and replay_session.</description>
  <maintainer email="xyt-maintainers@femto-st.example.org">xyt maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>xyt_common</exec_depend>
  <exec_depend>xyt_core</exec_depend>
  <exec_depend>xyt_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>xyt_testing</test_depend>
  <test_depend>diagnostic_msgs</test_depend>
  <test_depend>sensor_msgs</test_depend>
  <test_depend>std_msgs</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-mcap-pip</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-yaml</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

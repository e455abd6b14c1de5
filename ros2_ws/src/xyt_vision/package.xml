<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>xyt_vision</name>
  <version>0.1.0</version>
  <description>Microsphere centroid finder, the vision node, the simulated microscope camera and image sources.</description>
  <maintainer email="xyt-maintainers@femto-st.example.org">xyt maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>xyt_common</exec_depend>
  <exec_depend>xyt_core</exec_depend>
  <exec_depend>xyt_interfaces</exec_depend>
  <exec_depend>xyt_sim</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-harvesters-pip</exec_depend>
  <exec_depend>python3-genicam-pip</exec_depend>

  <test_depend>xyt_testing</test_depend>
  <test_depend>rosgraph_msgs</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>

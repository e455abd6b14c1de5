cmake_minimum_required(VERSION 3.8)
project(xyt_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Centroid.msg"
  "msg/Measurement.msg"
  "msg/Calibration.msg"
  "msg/Iso9283Point.msg"
  "msg/DriftEstimate.msg"
  "srv/Identify.srv"
  "srv/GetCalibration.srv"
  "srv/LoadCalibration.srv"
  "srv/SaveCalibration.srv"
  "srv/ForwardKinematics.srv"
  "srv/InverseKinematics.srv"
  "srv/GetControllerInfo.srv"
  "action/MoveJoints.action"
  "action/Reference.action"
  "action/CalibrateScale.action"
  "action/SelfCalibrate.action"
  "action/ClassicalCalibrate.action"
  "action/Validate.action"
  "action/MoveToolTip.action"
  "action/IdentifyDataset.action"
  "action/Reanchor.action"
  "action/Commission.action"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()

"""A real bench: driver_node, camera_node, vision_node, calibration_node.

    ros2 launch xyt_bringup bench.launch.py driver_params:=my_bench.yaml \
        camera_params:=my_camera.yaml

camera_node serves the camera its parameter file selects (xyt_vision/config/camera.yaml:
a GenICam camera through its vendor's GenTL producer, a V4L2 camera, recorded images) on
/camera/image_raw and /camera/camera_info. With ``camera:=false`` no camera node is
started (another camera driver publishes those topics; with a best-effort one, also
``reliable:=false``, since a reliable vision_node cannot read a best-effort publisher).
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare


def generate_launch_description() -> LaunchDescription:
    """The xyt nodes of a bench."""
    default = PathJoinSubstitution([FindPackageShare("xyt_driver"), "config", "driver.yaml"])
    camera = PathJoinSubstitution([FindPackageShare("xyt_vision"), "config", "camera.yaml"])
    return LaunchDescription(
        [
            DeclareLaunchArgument("driver_params", default_value=default),
            DeclareLaunchArgument("camera_params", default_value=camera),
            DeclareLaunchArgument("camera", default_value="true", description="start camera_node"),
            Node(
                package="xyt_driver",
                executable="driver_node",
                parameters=[LaunchConfiguration("driver_params")],
            ),
            Node(
                package="xyt_vision",
                executable="camera_node",
                parameters=[LaunchConfiguration("camera_params")],
                condition=IfCondition(LaunchConfiguration("camera")),
            ),
            Node(
                package="xyt_vision",
                executable="vision_node",
                parameters=[{"reliable": LaunchConfiguration("reliable")}],
            ),
            Node(package="xyt_calibration", executable="calibration_node"),
        ]
    )

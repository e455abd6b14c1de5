#!/bin/bash
# Source ROS and the workspace, then run the command.
set -e
source /opt/ros/jazzy/setup.bash
source /xyt/ros2_ws/install/setup.bash
exec "$@"

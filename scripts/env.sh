# Source this file (bash) to use the workspace built by scripts/setup.sh:
#   source scripts/env.sh
# It activates the virtual environment and the colcon install space, and keeps
# DDS discovery on this machine.
_xyt_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_xyt_venv="${XYT_VENV:-$_xyt_root/.venv}"
if [ ! -f "$_xyt_venv/bin/activate" ] || [ ! -f "$_xyt_root/ros2_ws/install/setup.bash" ]; then
  echo "xyt: not set up yet: run scripts/setup.sh" >&2
  return 1 2>/dev/null || exit 1
fi
# shellcheck disable=SC1091
source "$_xyt_venv/bin/activate"
export AMENT_PREFIX_PATH="$_xyt_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
# colcon's setup scripts reference unset variables
set +u
# shellcheck disable=SC1091
source "$_xyt_root/ros2_ws/install/setup.bash"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
unset _xyt_root _xyt_venv

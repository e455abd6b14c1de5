# xyt on ROS 2 Jazzy: the workspace built with rosdep + colcon, as on any ROS install.
#   docker build -f docker/Dockerfile -t xyt .
#   docker compose -f docker/compose.yaml up        # the simulated graph
FROM ros:jazzy-ros-base

SHELL ["/bin/bash", "-c"]
WORKDIR /xyt
COPY ros2_ws/src ros2_ws/src
COPY ros2_ws/rosdep.yaml ros2_ws/rosdep.yaml

# rosdep keys rosdistro lacks (rosbags from pip), then the packages' dependencies.
# Ubuntu 24.04's Python is "externally managed" (PEP 668): rosdep's pip keys fail
# unless pip may install beside the system packages (rosdep#978, ros2/ci#763). No
# `-r`: a key that does not resolve or install fails the build instead of leaving
# the image without it; rosbags (recording, --bag) and the GenICam camera bindings
# (harvesters, genicam) are checked to import.
RUN echo "yaml file:///xyt/ros2_ws/rosdep.yaml" > /etc/ros/rosdep/sources.list.d/50-xyt.list \
 && apt-get update \
 && rosdep update --rosdistro jazzy \
 && PIP_BREAK_SYSTEM_PACKAGES=1 rosdep install --from-paths ros2_ws/src --ignore-src -y \
    --rosdistro jazzy --as-root pip:true \
 && python3 -c "import rosbags.rosbag2, harvesters.core, genicam" \
 && rm -rf /var/lib/apt/lists/*

RUN source /opt/ros/jazzy/setup.bash \
 && cd ros2_ws && colcon build --event-handlers console_cohesion+

RUN echo "source /xyt/ros2_ws/install/setup.bash" >> /etc/bash.bashrc
COPY docker/entrypoint.sh /entrypoint.sh
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "launch", "xyt_bringup", "sim.launch.py"]

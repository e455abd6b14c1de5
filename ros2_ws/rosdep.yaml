# rosdep keys this workspace needs that rosdistro does not define.
# Add with:  echo "yaml file://$PWD/ros2_ws/rosdep.yaml" | sudo tee /etc/ros/rosdep/sources.list.d/50-xyt.list && rosdep update
python3-rosbags-pip:
  debian:
    pip:
      packages: [rosbags]
  ubuntu:
    pip:
      packages: [rosbags]
python3-yourdfpy-pip:
  debian:
    pip:
      packages: [yourdfpy]
  ubuntu:
    pip:
      packages: [yourdfpy]
python3-mcap-pip:
  debian:
    pip:
      packages: [mcap]
  ubuntu:
    pip:
      packages: [mcap]
python3-harvesters-pip:
  debian:
    pip:
      packages: [harvesters]
  ubuntu:
    pip:
      packages: [harvesters]
python3-genicam-pip:
  debian:
    pip:
      packages: [genicam]
  ubuntu:
    pip:
      packages: [genicam]

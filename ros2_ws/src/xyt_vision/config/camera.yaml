# camera_node (xyt_vision/camera_node.py): a real camera for the bench.
#   ros2 run xyt_vision camera_node --ros-args --params-file camera.yaml
#   ./run camera_node --ros-args --params-file camera.yaml        (PyPI install, no ROS)
# Copy this file and edit it; every value below is a ROS parameter of the node.
camera_node:
  ros__parameters:
    backend: genicam           # genicam | v4l2 | recorded | sim
    frame_id: camera
    latency_s: 0.0             # [s] end of exposure -> arrival (readout + transfer); used
                               # for the stamps when the camera gives no device time stamp
    reliable: true             # reliable image QoS (large frames: see README)
    # -- genicam: a GigE Vision / USB3 Vision camera through its vendor's GenTL producer
    cti_file: ""               # e.g. /opt/VimbaX/cti/VimbaUSBTL.cti; "" = the genicam
                               # wheel's simulated producer viky.cti (try without hardware)
    serial_number: ""          # select by serial number, or
    user_id: ""                # by the user-defined name, or
    device_index: 0            # by index among the cameras the producer found
    pixel_format: Mono8        # Mono8 -> mono8; Mono10/12/16 -> mono16 (significant bits
                               # in /diagnostics); colour formats -> bgr8 with colour: true
    colour: false
    exposure_s: 0.0            # [s] ExposureTime; 0 = leave the camera's
    gain_db: -1.0              # [dB] Gain; -1 = leave the camera's
    frame_rate: 0.0            # [Hz] AcquisitionFrameRate; 0 = leave the camera's
    aoi_x: 0                   # [px] area of interest: offset and size on the sensor
    aoi_y: 0
    aoi_width: 0               # 0 = full width
    aoi_height: 0              # 0 = full height
    trigger: free_run          # free_run | software | line0, line1, ... (hardware)
    features: [""]             # any other GenApi feature, "Name=value" each, e.g.
                               # ["BlackLevel=4", "ReverseX=true"]

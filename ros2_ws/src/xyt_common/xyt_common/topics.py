"""The graph's shared topics whose publishers live in more than one node.

``/xyt/joint_states`` is published by driver_node and by sim_stage alike, reliable, at
50 Hz (sim_stage: 50 per simulated second, 200 a wall second at 4x real time). A
reliable KEEP_LAST writer overwrites a sample its slowest reader has not acknowledged
once `depth` newer ones are queued: at depth 10 a session recorder that stalled 200 ms
on a loaded machine (a 1024×768 frame to write beside) lost joint states "in
transport". JOINT_STATES_DEPTH keeps 5 s at 50 Hz (a JointState is a few hundred bytes).

``/camera/image_raw`` (camera_node, sim_camera, image_publisher), reliable: at depth 2 an idle clean-clone
run's recorder lost 1 of 30 frames at 10 fps. CAMERA_IMAGE_DEPTH keeps about a second at
7.5-10 fps (8 MB at 1024×768 mono8). A writer's depth holds what its readers have not
acknowledged; it queues no stale frame to a reader (the vision node's own depth does).
"""

from __future__ import annotations

#: the joints' readings (sensor_msgs/JointState: m, m, rad)
JOINT_STATES_TOPIC = "/xyt/joint_states"
#: the publishers' history depth: what a reliable reader may fall behind without a loss
JOINT_STATES_DEPTH = 250
#: the camera's reliable image publishers' history depth
CAMERA_IMAGE_DEPTH = 10

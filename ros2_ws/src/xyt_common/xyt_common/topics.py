"""The graph's shared topics whose publishers live in more than one node.

``/xyt/joint_states`` is published by driver_node and by sim_stage alike, reliable, at
50 Hz (sim_stage: 50 per simulated second, 200 a wall second at 4x real time). A
reliable KEEP_LAST writer overwrites a sample its slowest reader has not acknowledged
once `depth` newer ones are queued: at depth 10 a session recorder that stalled 200 ms
on a loaded machine (a 1024×768 frame to write beside) lost joint states "in
transport". JOINT_STATES_DEPTH keeps 5 s at 50 Hz (a JointState is a few hundred bytes).
"""

from __future__ import annotations

#: the joints' readings (sensor_msgs/JointState: m, m, rad)
JOINT_STATES_TOPIC = "/xyt/joint_states"
#: the publishers' history depth: what a reliable reader may fall behind without a loss
JOINT_STATES_DEPTH = 250

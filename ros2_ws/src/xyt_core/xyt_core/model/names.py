"""Names of the stage's joints: the contract of /xyt/joint_states, the URDF and MoveJoints.

Joints in the order X, Y, Θ (the DH chain's order, eq. 1); `AXES` are their
short names in parameters and messages (``x_min``, ``theta_velocity``, …).
"""

from __future__ import annotations

JOINT_NAMES: tuple[str, str, str] = ("stage_x_joint", "stage_y_joint", "stage_theta_joint")
AXES: tuple[str, str, str] = ("x", "y", "theta")

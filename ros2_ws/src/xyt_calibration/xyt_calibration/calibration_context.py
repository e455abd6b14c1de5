"""What calibration_node's services and actions share: `CalibrationContext`.

The node builds one context and composes `calibration_services.CalibrationServices` and
`calibration_actions.CalibrationActions` around it; neither knows the other, nor the node
class.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rclpy.node import Node
from xyt_common.serving import Admission
from xyt_core.protocol.session import IdentificationRunner
from xyt_core.protocol.state import CalibrationState
from xyt_core.records.data_roots import DataRoots

from xyt_calibration.calibration_io import Driver, Inputs
from xyt_calibration.calibration_outputs import Outputs


class Stopping:
    """Why the node is stopping ('' while it is not): a running sequence's rig sees it
    (`calibration_io.RosRig.cancelled`) and ends the goal aborted with this reason."""

    def __init__(self) -> None:
        self.reason = ""

    def __call__(self) -> str:
        return self.reason


@dataclass(frozen=True)
class CalibrationContext:
    """The node's shared state: one instance per node, built before any server."""

    node: Node  #: the calibration node (logger, clock, servers)
    p: dict[str, Any]  #: the parameters; the node updates this dict in place on a set
    group: Any  #: the reentrant callback group of the servers and timers
    side: Any  #: the `rclpy_fixes.SideNode` (high-rate subscriptions, session recording)
    inputs: Inputs  #: centroids, frames and joint readings
    driver: Driver  #: the driver's clients
    roots: DataRoots  #: the data folders every requested path must lie in
    state: CalibrationState  #: the active calibration and the sequence running
    outputs: Outputs  #: the publishers
    runner: IdentificationRunner  #: identification in a worker thread
    #: Identify and IdentifyDataset in progress, bounded (`dataset_identify.AT_ONCE`)
    identifications: Admission
    #: set on SIGINT / SIGTERM (`CalibrationNode.stop_sequences`)
    stopping: Stopping

    def log(self) -> Any:
        """The node's logger."""
        return self.node.get_logger()

    def now_s(self) -> float:
        """The node clock's time [s]."""
        return self.node.get_clock().now().nanoseconds * 1e-9

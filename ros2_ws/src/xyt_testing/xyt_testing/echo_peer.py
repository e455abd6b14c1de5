"""A peer process for the DDS round-trip test: echoes a Centroid, serves a
service and an action of xyt_interfaces. Exits on SIGINT."""

from __future__ import annotations

import math

import rclpy
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.node import Node
from xyt_common.rclpy_fixes import SafeActionServer
from xyt_common.serving import create_service
from xyt_interfaces.action import MoveToolTip
from xyt_interfaces.msg import Centroid
from xyt_interfaces.srv import InverseKinematics


class EchoPeer(Node):
    def __init__(self) -> None:
        super().__init__("xyt_echo_peer")
        self.pub = self.create_publisher(Centroid, "/test/centroid_echo", 10)
        self.create_subscription(Centroid, "/test/centroid", self.on_centroid, 10)
        create_service(self, InverseKinematics, "/test/ik", self.on_ik)
        SafeActionServer(self, MoveToolTip, "/test/move_tool_tip", self.on_goal)

    def on_centroid(self, msg: Centroid) -> None:
        msg.u, msg.v = msg.u * 2.0, msg.v * 2.0
        msg.reason = "echo:" + msg.reason
        self.pub.publish(msg)

    def on_ik(self, req, resp):
        resp.success = True
        resp.x, resp.y, resp.theta = req.a + 1.0, req.b + 1.0, req.theta
        resp.message = f"frame={req.frame}"
        return resp

    def on_goal(self, handle):
        fb = MoveToolTip.Feedback()
        fb.stage = "moving"
        handle.publish_feedback(fb)
        handle.succeed()
        res = MoveToolTip.Result()
        res.x, res.y, res.theta = handle.request.a, handle.request.b, handle.request.theta
        res.error_m = math.hypot(handle.request.a, handle.request.b)
        res.message = "done"
        return res


def main() -> None:
    rclpy.init()
    node = EchoPeer()
    executor = MultiThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    main()

"""A message, a service and an action of xyt_interfaces cross between two processes over DDS."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

import xyt_testing.echo_peer  # noqa: E402
from action_msgs.msg import GoalStatus  # noqa: E402
from xyt_interfaces.action import MoveToolTip  # noqa: E402
from xyt_interfaces.msg import Centroid  # noqa: E402
from xyt_interfaces.srv import InverseKinematics  # noqa: E402
from xyt_testing.ros import NodeProcess, wait_for  # noqa: E402

pytestmark = pytest.mark.ros

PEER = Path(xyt_testing.echo_peer.__file__)


@pytest.fixture
def peer():
    proc = NodeProcess("", "echo_peer", script=PEER)
    yield proc
    assert proc.stop() in (0, -2, 130), proc.output()


def test_message_service_and_action_round_trip(ros, peer):
    echoes = ros.collect(Centroid, "/test/centroid_echo")
    pub = ros.node.create_publisher(Centroid, "/test/centroid", 10)
    sent = Centroid(found=True, u=100.25, v=-3.5, radius=107.0, reason="x")
    sent.header.frame_id = "camera"

    def echoed():
        pub.publish(sent)  # repeated until discovery has matched both ends
        return echoes

    wait_for(echoed, what="the echoed centroid")
    got = echoes[0]
    assert (got.u, got.v, got.radius, got.found) == (200.5, -7.0, 107.0, True)
    assert got.reason == "echo:x" and got.header.frame_id == "camera"

    req = InverseKinematics.Request(frame="robot", a=1e-4, b=2e-4, theta=0.5)
    resp = ros.call(InverseKinematics, "/test/ik", req)
    assert resp.success and resp.message == "frame=robot"
    assert (resp.x, resp.y, resp.theta) == pytest.approx((1.0001, 1.0002, 0.5))

    client = ros.action_client(MoveToolTip, "/test/move_tool_tip")
    feedback = []
    handle = ros.send_goal(
        client, MoveToolTip.Goal(frame="image", a=3.0, b=4.0, theta=0.1), feedback=feedback.append
    )
    assert handle.accepted
    result = ros.result(handle)
    assert result.status == GoalStatus.STATUS_SUCCEEDED
    assert result.result.error_m == pytest.approx(5.0) and result.result.message == "done"
    assert result.result.theta == pytest.approx(0.1)

"""The request policy (`xyt_common.serving`): the queue's QoS, bounded admission with a
busy refusal, and the request checks every goal and request of calibration_node passes."""

from __future__ import annotations

import math
import threading

import pytest

pytestmark = pytest.mark.ros  # imports rclpy and the message packages

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from rclpy.qos import HistoryPolicy, ReliabilityPolicy  # noqa: E402
from xyt_common.serving import (  # noqa: E402
    MAX_COUNT,
    REQUEST_QOS,
    Admission,
    Busy,
    action_qos,
    request_problem,
)
from xyt_interfaces.action import ClassicalCalibrate, SelfCalibrate, Validate  # noqa: E402
from xyt_interfaces.srv import ForwardKinematics, Identify  # noqa: E402


def test_the_queue_is_deep_and_reliable_for_services_and_actions():
    assert REQUEST_QOS.depth >= 300 and REQUEST_QOS.history == HistoryPolicy.KEEP_LAST
    assert REQUEST_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert set(action_qos()) == {
        "goal_service_qos_profile", "result_service_qos_profile", "cancel_service_qos_profile",
    }  # fmt: skip
    assert all(q is REQUEST_QOS for q in action_qos().values())


def test_admission_refuses_beyond_its_bound_and_frees_places():
    gate = Admission("identifications", 2)
    release, inside = threading.Event(), threading.Barrier(3)

    def hold() -> None:
        with gate.admit():
            inside.wait(10)
            release.wait(10)

    threads = [threading.Thread(target=hold) for _ in range(2)]
    for t in threads:
        t.start()
    inside.wait(10)
    with pytest.raises(Busy, match=r"^busy: 2 identifications running \(at most 2\)"):
        with gate.admit():
            pass
    release.set()
    for t in threads:
        t.join(10)
    with gate.admit():  # both places free again
        assert gate.running == 1
    assert gate.refused == 1 and gate.running == 0


@pytest.mark.parametrize(  # fmt: skip
    ("msg", "problem"),
    [
        (Validate.Goal(points_a=[math.nan], points_b=[0.0]), "points_a[0] must be finite, got nan"),
        (Validate.Goal(points_a=[0.0, 1.0], points_b=[0.0, -math.inf]), "points_b[1] must be"),
        (Validate.Goal(theta=math.inf), "theta must be finite, got inf"),
        (SelfCalibrate.Goal(poses=2**32 - 1), "poses = 4294967295 is outside 0..100000"),
        (ClassicalCalibrate.Goal(squares=2**32 - 1, measurements=2**32 - 1), "squares = 42949"),
        (ClassicalCalibrate.Goal(measurements=MAX_COUNT + 1), f"measurements = {MAX_COUNT + 1}"),
        (Validate.Goal(cycles=2**32 - 1), "cycles = 4294967295"),
        (Validate.Goal(points_a=[0.0] * 100_001), "points_a has 100001 items"),
        (ForwardKinematics.Request(x=math.nan), "x must be finite, got nan"),
        (Identify.Request(scale=-math.inf), "scale must be finite"),
    ],
)
def test_a_non_finite_value_or_unbounded_count_is_named(msg, problem):
    assert problem in request_problem(msg)


def test_seeds_and_sensible_requests_pass():
    assert request_problem(SelfCalibrate.Goal(poses=72, seed=2**32 - 1)) == ""
    assert request_problem(ClassicalCalibrate.Goal(measurements=1081, seed=7)) == ""
    assert request_problem(Validate.Goal(points_a=[0.001], points_b=[-0.002], cycles=30)) == ""
    assert request_problem(Identify.Request(method="self", dataset_path="a.csv")) == ""

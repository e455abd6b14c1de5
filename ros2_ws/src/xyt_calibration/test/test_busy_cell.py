"""calibration_node in a busy cell: bursts of requests from several client nodes are
answered every one (or refused "busy: ..." at once), goals with unbounded counts or
non-finite points are refused by field name, an undetermined calibration is made active
by no path, and one node per store (a second is refused naming the holder; a killed
holder's store is taken over)."""

from __future__ import annotations

import math
import signal

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from xyt_calibration.busy_drills import DATASET, busy_files, busy_node, second_instance  # noqa: E402
from xyt_core.records.calibration import Calibration, calibration_yaml  # noqa: E402
from xyt_interfaces.action import (  # noqa: E402
    ClassicalCalibrate,
    IdentifyDataset,
    SelfCalibrate,
    Validate,
)
from xyt_interfaces.srv import (  # noqa: E402
    ForwardKinematics,
    GetCalibration,
    Identify,
    LoadCalibration,
)
from xyt_testing.bursts import ClientPool, goal_burst, service_burst  # noqa: E402
from xyt_testing.ros import RosHarness, wait_for  # noqa: E402
from xyt_testing.wait import WaitTimeout  # noqa: E402

pytestmark = pytest.mark.ros

NS = "/xyt_calibration"
REQUESTS = 200  # per server, at once
CLIENT_NODES = 4
FK = ForwardKinematics.Request(x=1e-3, y=-2e-3, theta=0.3)
IDENTIFY = Identify.Request(method="self", dataset_path=DATASET, seed=1)


@pytest.fixture(scope="module")
def cell(tmp_path_factory):
    files = busy_files(tmp_path_factory.mktemp("busy"))
    node = busy_node(files)
    ros = RosHarness("busy_cell_test")
    try:
        r = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request(), 120.0)
        assert r.success, r.message
        yield files, node, ros
    finally:
        ros.close()
        code = node.stop()
        assert code == 0, node.output()[-3000:]


def _refused(ros, action_type, name, goal, tries: int = 4):
    """A goal the node refuses, and its result (sent again if lost: nothing runs)."""
    client = ros.action_client(action_type, name)
    for _ in range(tries):
        try:
            handle = ros.send_goal(client, goal, timeout=10.0)
            return ros.result(handle, timeout=20.0)
        except WaitTimeout:
            continue
    raise AssertionError(f"no answer to {tries} goals of {name}")


def test_bursts_to_fk_identify_and_identify_dataset_are_each_answered(cell):
    """200 requests at once from 4 client nodes to each server: rclpy's default depth-10
    queues answered 14 of 300 FK calls and 10 of 40 goals; now every one is answered, and
    identifications beyond the node's bound are refused "busy: ..." at once."""
    files, node, ros = cell
    pool = ClientPool(ros.context, CLIENT_NODES, "busy_burst")
    try:
        fk = service_burst(pool, ForwardKinematics, f"{NS}/forward_kinematics", FK, REQUESTS)
        ident = service_burst(pool, Identify, f"{NS}/identify", IDENTIFY, REQUESTS, 180.0)
        goal = IdentifyDataset.Goal(method="self", dataset_path=DATASET, seed=1)
        dataset = goal_burst(
            pool, IdentifyDataset, f"{NS}/identify_dataset", goal, REQUESTS, 240.0,
            warm_up=IdentifyDataset.Goal(method="warm-up"),
        )  # fmt: skip
    finally:
        pool.close()
    assert (fk.answered, fk.refused_busy, fk.other) == (REQUESTS, 0, []), fk
    for burst in (ident, dataset):
        assert burst.answered == REQUESTS, burst.as_dict()
        assert burst.other == [], burst.other  # identified, or refused busy: nothing else
        assert burst.refused_busy < REQUESTS, burst.as_dict()  # some were identified
    assert node.returncode is None


@pytest.mark.parametrize(
    ("action_type", "name", "goal", "reason"),
    [
        (SelfCalibrate, "self_calibrate", SelfCalibrate.Goal(poses=2**32 - 1),
         "refused: poses = 4294967295 is outside 0..100000: refused"),
        (ClassicalCalibrate, "classical_calibrate",
         ClassicalCalibrate.Goal(squares=2**32 - 1, measurements=2**32 - 1),
         "refused: squares = 4294967295 is outside 0..100000: refused"),
        (Validate, "validate", Validate.Goal(points_a=[math.nan], points_b=[0.0]),
         "refused: points_a[0] must be finite, got nan"),
    ],
)  # fmt: skip
def test_unbounded_counts_and_non_finite_points_are_refused_by_name(
    cell, action_type, name, goal, reason
):
    _, node, ros = cell
    res = _refused(ros, action_type, f"{NS}/{name}", goal)
    assert res.status == GoalStatus.STATUS_ABORTED
    assert res.result.message == reason
    assert "internal error" not in res.result.message and node.returncode is None


def test_identify_and_load_refuse_an_undetermined_calibration_alike(cell):
    files, _, ros = cell
    rows = ["theta_rad,x_m,y_m"] + ["0.5,1.0e-4,-2.0e-4"] * 20  # one pose 20 times
    (files.sessions / "identical.csv").write_text("\n".join(rows) + "\n")
    before = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    identify = ros.call(
        Identify, f"{NS}/identify",
        Identify.Request(method="self", dataset_path="identical.csv", seed=2, apply=True),
        timeout=120.0,
    )  # fmt: skip
    assert not identify.success
    assert identify.message.startswith("refused to apply: not identifiable"), identify.message
    verdict = identify.message.removeprefix("refused to apply: ")
    undetermined = Calibration(
        method="self", gamma=0.01, length=427e-6, tau=1.0, scale=1.2e-6,
        identifiability=verdict, extra={"identifiable": False},
    )  # fmt: skip
    (files.store / "undetermined.yaml").write_text(calibration_yaml(undetermined))
    load = ros.call(
        LoadCalibration, f"{NS}/load_calibration", LoadCalibration.Request(path="undetermined.yaml")
    )
    assert (load.success, load.message) == (False, identify.message)
    after = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    assert (after.path, after.calibration.length) == (before.path, before.calibration.length)


def test_a_second_node_on_the_store_is_refused_naming_the_holder(cell):
    files, node, ros = cell
    verdict, output = second_instance(
        files, lambda: ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    )
    assert verdict == "refused", output
    assert f"is in use by pid {node.proc.pid} (/calibration_node)" in output, output
    assert node.returncode is None


def test_a_killed_nodes_store_is_taken_over(tmp_path):
    files = busy_files(tmp_path)
    first = busy_node(files)
    second = None
    try:
        wait_for(lambda: "calibration node up" in first.output(), 120.0, "the first node")
        first.proc.send_signal(signal.SIGKILL)
        first.proc.wait(timeout=30)
        second = busy_node(files)
        wait_for(
            lambda: "calibration node up" in second.output() or second.returncode is not None,
            120.0, "the second node",
        )  # fmt: skip
        assert second.returncode is None, second.output()
        assert "in use by" not in second.output()
    finally:
        first.stop()
        if second is not None:
            assert second.stop() == 0, second.output()[-3000:]

"""The IdentifyDataset action over DDS: progress, cancel, and the Identify service's result.

calibration_node runs alone (no driver, no camera) on synthetic classical datasets
with known truth: one of the paper's 1081 measurements (the service and the action
must agree), one of MAX_SERVICE_ROWS + 1 (the service refuses it), one of 400 000
(reading it takes seconds, long enough for a cancel sent at acceptance to be pending
when the differential evolution starts).
"""

import math
import time

import pytest

pytest.importorskip("rclpy")

from action_msgs.msg import GoalStatus  # noqa: E402
from xyt_calibration.dataset_identify import MAX_SERVICE_ROWS  # noqa: E402
from xyt_core.protocol.synthetic import classical_dataset  # noqa: E402
from xyt_interfaces.action import IdentifyDataset  # noqa: E402
from xyt_interfaces.srv import GetCalibration, Identify  # noqa: E402
from xyt_testing.ros import NodeProcess, RosHarness, wait_for, wait_future  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

NS = "/xyt_calibration"
BIG_ROWS = 400_000
#: one row over the service's limit: what the service refuses, read in a second, not the
#: big one's 4-7 s (the service reads before it counts; each re-send of ros.call reads again)
OVER_ROWS = MAX_SERVICE_ROWS + 1


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    work = tmp_path_factory.mktemp("identify_dataset")
    sessions = work / "sessions"
    sessions.mkdir()
    small = classical_dataset(n_measurements=1081, seed=11)
    small.write_csv(sessions / "classical-1081.csv")
    classical_dataset(n_measurements=BIG_ROWS, seed=12).write_csv(sessions / "classical-big.csv")
    over = classical_dataset(n_measurements=OVER_ROWS, seed=13)
    over.write_csv(sessions / "classical-over.csv")
    node = NodeProcess(
        "xyt_calibration",
        "calibration_node",
        params={
            "store_dir": str(work / "store"),
            "data_dir": str(sessions),
            "report_dir": str(work / "reports"),
            "record_sessions": False,
            "service_timeout": 0.5,
        },
        env={"MPLCONFIGDIR": str(work / "mpl")},
    )
    ros = RosHarness("identify_dataset_test")
    try:
        ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request(), timeout=60.0)
        yield ros, node, small
    finally:
        ros.close()
        code = node.stop()
        assert code in (None, 0), node.output()[-3000:]


def _goal(path: str, seed: int = 5) -> IdentifyDataset.Goal:
    return IdentifyDataset.Goal(method="classical", dataset_path=path, seed=seed)


def _end(ros, handle, timeout):
    assert handle.accepted
    response = ros.result(handle, timeout=timeout)
    return response.status, response.result


def test_the_action_gives_the_service_result_with_progress(bench):
    ros, _node, small = bench
    service = ros.call(
        Identify,
        f"{NS}/identify",
        Identify.Request(method="classical", dataset_path="classical-1081.csv", seed=5),
        timeout=120.0,
    )
    assert service.success, service.message
    feedback = []
    client = ros.action_client(IdentifyDataset, f"{NS}/identify_dataset")
    handle = ros.send_goal(client, _goal("classical-1081.csv"), feedback=feedback.append)
    status, result = _end(ros, handle, 120.0)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.success and result.message == service.message
    for name in service.calibration.parameter_names:
        assert getattr(result.calibration, name) == getattr(service.calibration, name), name
    # and it is the truth the data were made with (classical: lambda given)
    truth = {"u0": small.camera.u0, "v0": small.camera.v0, "length": small.params.length}
    for name, true in truth.items():
        i = list(result.calibration.parameter_names).index(name)
        assert abs(getattr(result.calibration, name) - true) < 4 * result.calibration.std_dev[i]
    wait_for(lambda: len(feedback) > 0, 30, "IdentifyDataset feedback")
    generations = [f.feedback.generation for f in feedback]
    assert generations == sorted(generations) and generations[-1] > 10
    assert all(math.isfinite(f.feedback.cost) and f.feedback.cost >= 0 for f in feedback)


def test_the_service_refuses_a_large_dataset_naming_the_action(bench):
    ros, _node, _ = bench
    response = ros.call(
        Identify,
        f"{NS}/identify",
        Identify.Request(method="classical", dataset_path="classical-over.csv", seed=5),
        timeout=120.0,
    )
    assert not response.success
    assert f"{OVER_ROWS} rows" in response.message and str(MAX_SERVICE_ROWS) in response.message
    assert "identify_dataset" in response.message


def test_cancel_stops_the_identification(bench):
    """The cancel goes out as soon as the goal is accepted. The DE's cost is profiled
    through a Gram matrix, so its generations take ~1 ms whatever the rows and the whole
    DE ~0.2 s: a cancel sent on the first feedback missed it on a loaded machine. What
    takes seconds is reading the 400 000 rows before the DE (4-7 s, longer under load,
    as the cancel's round trip is), so the cancel is pending when the DE starts (or lands
    in it), and the DE's generation callback stops the run: CANCELED, not the SUCCEEDED
    a run that ignored the cancel would end with after its polish."""
    ros, node, _ = bench
    first_feedback: list[float] = []

    def on_feedback(_msg):
        if not first_feedback:
            first_feedback.append(time.monotonic())

    client = ros.action_client(IdentifyDataset, f"{NS}/identify_dataset")
    handle = ros.send_goal(client, _goal("classical-big.csv"), feedback=on_feedback)
    assert handle.accepted
    cancel = wait_future(handle.cancel_goal_async(), 30.0, "cancel response")
    # the goal was still running when the cancel arrived (an ended one is not listed)
    canceling = [bytes(g.goal_id.uuid) for g in cancel.goals_canceling]
    assert canceling == [bytes(handle.goal_id.uuid)], cancel
    status, result = _end(ros, handle, 300.0)
    ended = time.monotonic()
    assert status == GoalStatus.STATUS_CANCELED, result.message + node.output()[-2000:]
    assert "cancelled during identification" in result.message and not result.success
    # Stopped at the DE generation that saw the cancel (its feedback is published just
    # before), not after the polish (least squares on 800 000 residuals, 3.4 s idle) and
    # the model selection; the feedback may come after the result.
    wait_for(lambda: first_feedback, 30, "IdentifyDataset feedback")
    took = ended - first_feedback[0]
    assert took < 5.0, f"the identification ended {took:.1f} s after its first DE generation"
    # the node still answers
    again = ros.call(GetCalibration, f"{NS}/get_calibration", GetCalibration.Request())
    assert again.message == "no active calibration"


def test_a_bad_goal_is_refused_with_a_reason(bench):
    ros, _node, _ = bench
    client = ros.action_client(IdentifyDataset, f"{NS}/identify_dataset")
    for goal, reason in (
        (_goal("nonexistent.csv"), "not found"),
        (_goal("/etc/passwd"), "outside the data roots"),
        (IdentifyDataset.Goal(method="both", dataset_path="classical-1081.csv"), "method"),
    ):
        status, result = _end(ros, ros.send_goal(client, goal), 60.0)
        assert status == GoalStatus.STATUS_ABORTED, result.message
        assert result.message.startswith("refused: ") and reason in result.message

"""SIGTERM / SIGINT to calibration_node during a ClassicalCalibrate: the goal ends aborted
with a result that says why and where the samples are, the session bag is flushed and
closed (it holds every measurement the CSV holds), and the node exits cleanly (no
"feedback publisher is invalid" traceback)."""

from __future__ import annotations

import signal

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from calibration_graph import calibration_graph, data_params  # noqa: E402
from xyt_bags.bag_reader import BagReader  # noqa: E402
from xyt_common.requests import send_goal, wait_result  # noqa: E402
from xyt_core.records.dataset import read_dataset  # noqa: E402
from xyt_interfaces.msg import Measurement  # noqa: E402
from xyt_testing.wait import wait_for  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

STOP_AT = 4  # classical measurements published before the signal


@pytest.mark.parametrize("sig", [signal.SIGTERM])
def test_a_signal_during_classical_calibrate_aborts_the_goal_saying_why_and_where(tmp_path, sig):
    params = {"calibration_node": data_params(tmp_path, record_sessions=True, vision_timeout=4.0)}
    with calibration_graph(tmp_path, "shutdown", params) as running:
        client, ros = running.client, running.ros
        status, result = client.run("scale", client.goal("scale", repetitions=1, apply=True),
                                    None, 300.0)  # fmt: skip
        assert status == GoalStatus.STATUS_SUCCEEDED, result.message
        published = ros.collect(Measurement, "/xyt_calibration/measurements", 100)
        handle = send_goal(
            client.clients["classical"], client.goal("classical", measurements=60, seed=3),
            timeout=60.0, what="classical_calibrate",
        )  # fmt: skip
        wait_for(lambda: sum(m.sequence == "classical" for m in list(published)) >= STOP_AT,
                 300.0, f"{STOP_AT} classical measurements")  # fmt: skip
        proc = running.graph.processes["calibration_node"]
        proc.send_signal(sig)
        response = wait_result(handle, 60.0, "the result after the signal")
        assert proc.wait(timeout=60.0) == 0
        log = (tmp_path / "logs").glob("calibration_node*")
        output = "".join(p.read_text(errors="replace") for p in log)
    assert response.status == GoalStatus.STATUS_ABORTED, response.result.message
    message, result = response.result.message, response.result
    name = signal.Signals(sig).name
    assert f"calibration_node shutting down ({name})" in message, message
    assert f"samples kept in {result.dataset_path})" in message, message
    data = read_dataset(result.dataset_path)
    assert len(data) == result.measurements_collected >= STOP_AT
    bag = message.split("(session bag: ")[1].rstrip(")")
    with BagReader(bag) as reader:  # closed: readable without recovery
        in_bag = sum(m.topic == "/xyt_calibration/measurements"
                     for m in reader.messages(decode=False))  # fmt: skip
    assert in_bag == len(data), (in_bag, len(data))
    assert "feedback publisher is invalid" not in output and "Traceback" not in output, output

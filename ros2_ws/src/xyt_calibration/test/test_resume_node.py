"""Resuming an interrupted self-calibration through calibration_node: no sample collected
twice or lost.

One simulated graph: a 12-pose self-calibration is cancelled after 6 poses (on
feedback), then resumed from its dataset with `resume_dataset`: the kept poses
are copied, not collected again, every planned Θ is in the new dataset once,
and γ, L, τ match the simulator's truth (4.15 σ each: a 1e-4 family false-alarm
rate, calibration_graph.assert_matches_truth). Then what cannot be resumed is
refused before anything moves.
"""

from __future__ import annotations

import math
import os
import signal

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from calibration_graph import assert_matches_truth, calibration_graph, data_params  # noqa: E402
from xyt_calibration.demo import read_truth  # noqa: E402
from xyt_core.protocol.sequences import self_calibration_poses  # noqa: E402
from xyt_core.records.dataset import DatasetWriter, read_dataset  # noqa: E402
from xyt_testing.ros import wait_for, wait_future, wait_result  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

POSES, STEP = 12, math.radians(30.0)
GOAL = dict(poses=POSES, theta_step=STEP, seed=2, apply=False)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    work = tmp_path_factory.mktemp("resume_node")
    params = {
        "calibration_node": data_params(
            work, record_sessions=False, vision_timeout=4.0, move_timeout=30.0
        )
    }
    with calibration_graph(work, "resume_node", params) as g:
        yield {"client": g.client, "truth": read_truth(g.ros.node), "work": work,
               "graph": g.graph}  # fmt: skip


def _run(sim, kind, **fields):
    feedback: list = []
    client = sim["client"]
    status, result = client.run(kind, client.goal(kind, **fields), feedback.append, 600.0)
    return status, result, feedback


def _interrupted(sim, after: int):
    """A self-calibration cancelled once `after` poses are done: its result."""
    client = sim["client"]
    seen: list = []
    handle = wait_future(
        client.clients["self"].send_goal_async(
            client.goal("self", **GOAL), feedback_callback=lambda m: seen.append(m.feedback)
        ),
        60,
        "goal response",
    )
    assert handle.accepted
    wait_for(
        lambda: any(f.stage == "servo" and f.pose >= after for f in list(seen)),
        300,
        f"{after} self-calibration poses",
    )
    wait_future(handle.cancel_goal_async(), 30, "cancel response")
    response = wait_result(handle, 60, "result after cancel")
    assert response.status == GoalStatus.STATUS_CANCELED, response.result.message
    return response.result


@pytest.fixture(scope="module")
def partial(sim):
    """The result of a self-calibration cancelled after 6 poses (its dataset is resumed)."""
    return _interrupted(sim, after=6)


def test_a_cancelled_self_calibration_resumes_from_its_dataset(sim, partial):
    kept = read_dataset(partial.dataset_path)
    assert partial.poses_collected == len(kept) and 6 <= len(kept) < POSES
    status, result, feedback = _run(sim, "self", **GOAL, resume_dataset=partial.dataset_path)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.poses_resumed == len(kept) and result.poses_collected == POSES
    data = read_dataset(result.dataset_path)
    # the kept poses copied first, as they were; then each remaining planned Θ once
    assert len(data) == POSES
    assert np.array_equal(data.x[: len(kept)], kept.x)
    assert np.array_equal(data.theta[: len(kept)], kept.theta)
    planned = self_calibration_poses(POSES, STEP)
    assert np.allclose(np.sort(data.theta), planned, atol=1e-6)
    assert sorted(data.pose) == list(range(POSES))
    # nothing collected again: the servo's feedback starts after the kept poses. The
    # dataset above proves every remaining pose was collected; feedback does not: the
    # result can arrive before the last pose's feedback (a clean-clone run saw 11 of 12).
    servo = [f.pose for f in feedback if f.stage == "servo"]
    assert servo and min(servo) >= len(kept) and max(servo) <= POSES
    assert_matches_truth(result.calibration, sim["truth"])


@pytest.mark.parametrize("case", ["outside", "other_target", "classical"])
def test_what_cannot_be_resumed_is_refused_before_any_motion(sim, partial, tmp_path, case):
    sessions = sim["work"] / "sessions"
    fields = dict(GOAL)
    if case == "outside":
        path = tmp_path / "elsewhere.csv"
        path.write_text("x_m,y_m,theta_rad\n0.0003,0.0002,0.0\n")
        reason = "outside the data roots"
    elif case == "other_target":
        path = partial.dataset_path
        fields.update(use_target=True, target_u=400.0, target_v=300.0)
        reason = "not on this circle"
    else:
        path = sessions / "classical-only.csv"
        with DatasetWriter(path, sequence="classical", overwrite=True) as w:
            w.append(pose=0, x=300e-6, y=210e-6, theta=0.0, u=512.0, v=384.0)
        reason = "holds no self samples"
    before = set(sessions.iterdir())
    status, result, feedback = _run(sim, "self", **fields, resume_dataset=str(path))
    assert status == GoalStatus.STATUS_ABORTED
    assert result.message.startswith("refused: cannot resume") and reason in result.message, (
        result.message
    )
    assert not [f for f in feedback if f.stage == "servo"]
    assert set(sessions.iterdir()) == before  # no dataset opened: nothing was collected


def test_a_camera_silent_past_vision_timeout_ends_the_run_naming_the_gap(sim):
    """The camera stalls mid-run (its process stopped, as a hung or unplugged camera whose
    node is still backing off): the node's frame wait sees the gap, ends the goal with a
    message that says how long the camera has been silent, and keeps the poses collected
    (a resume takes them; the test above shows that)."""
    client, camera = sim["client"], sim["graph"].processes["sim_camera"]
    seen: list = []
    handle = wait_future(
        client.clients["self"].send_goal_async(
            client.goal("self", **GOAL), feedback_callback=lambda m: seen.append(m.feedback)
        ),
        60,
        "goal response",
    )
    assert handle.accepted
    wait_for(lambda: any(f.stage == "servo" and f.pose >= 2 for f in list(seen)), 300, "2 poses")
    os.kill(camera.pid, signal.SIGSTOP)
    try:
        response = wait_result(handle, 120, "result after the camera stalled")
    finally:
        os.kill(camera.pid, signal.SIGCONT)
    message = response.result.message
    assert response.status == GoalStatus.STATUS_ABORTED, message
    # pipelined, the frame wait names the silence; sequential, the centroid wait does
    assert "camera stopped publishing" in message or "last centroid received" in message, message
    kept = read_dataset(response.result.dataset_path)
    assert 2 <= len(kept) == response.result.poses_collected < POSES

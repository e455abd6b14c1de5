"""Commissioning through calibration_node's Commission action, interrupted inside the
classical step and resumed with its record: every step's result within the simulator's
truth, no sample collected twice.

One simulated graph (ideal budget, small sizes: a 2-round scale path, 12 self poses 30°
apart, a classical design of 25 bench s, 3 cycles). The goal is cancelled once the
classical collection is under way, then sent again with `resume`: the steps done are not
run again (no second scale or self dataset), the classical step resumes from its partial
dataset (its measurements copied first, none measured twice), and each parameter is
within `calibration_graph.assert_matches_truth`'s Bonferroni bound (4.15 σ for k = 3:
a 1e-4 family false-alarm rate; a bias of 5 σ still fails four runs in five).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from calibration_graph import (  # noqa: E402
    assert_matches_truth,
    calibration_graph,
    data_params,
    sigma_bound,
)
from xyt_calibration.demo import read_truth  # noqa: E402
from xyt_common.calibration_msg import calibration_to_msg  # noqa: E402
from xyt_core.protocol.commissioning import STEPS  # noqa: E402
from xyt_core.records.calibration import read_calibration  # noqa: E402
from xyt_core.records.dataset import read_dataset  # noqa: E402
from xyt_sim.truth import encoder_frame_truth  # noqa: E402
from xyt_testing.ros import wait_for, wait_future, wait_result  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow]

GOAL = dict(
    scale_repetitions=2, self_poses=12, self_theta_step=math.radians(30.0), seed=2,
    classical_max_bench_s=25.0, cycles=3,
)  # fmt: skip


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    work = tmp_path_factory.mktemp("commission_node")
    params = {
        "calibration_node": data_params(
            work, record_sessions=False, vision_timeout=4.0, move_timeout=30.0
        )
    }
    with calibration_graph(work, "commission_node", params) as g:
        yield {"client": g.client, "truth": read_truth(g.ros.node), "work": work}


def _interrupted_in_classical(sim):
    """The Commission goal, cancelled once the classical step's collection is under way."""
    client = sim["client"]
    seen: list = []
    handle = wait_future(
        client.clients["commission"].send_goal_async(
            client.goal("commission", **GOAL), feedback_callback=lambda m: seen.append(m.feedback)
        ),
        60,
        "goal response",
    )
    assert handle.accepted
    wait_for(
        lambda: any(
            f.step == "classical" and f.detail == "collect" and f.step_progress > 0.2
            for f in list(seen)
        ),  # fmt: skip
        900,
        "the classical step's collection under way",
    )
    wait_future(handle.cancel_goal_async(), 30, "cancel response")
    response = wait_result(handle, 120, "result after cancel")
    assert response.status == GoalStatus.STATUS_CANCELED, response.result.message
    return response.result, seen


def _datasets(sim, sequence):
    return sorted((sim["work"] / "sessions").glob(f"*-{sequence}.csv"))


def test_an_interrupted_commissioning_resumes_and_matches_the_truth(sim):
    cancelled, seen = _interrupted_in_classical(sim)
    # one bar per step in order, each step's ETA from the bench-time model
    order = list(dict.fromkeys(f.step for f in seen))
    assert order == list(STEPS[: STEPS.index("classical") + 1])
    assert all(math.isfinite(f.step_eta_s) for f in seen if f.step != "reference")
    record_path = cancelled.record_path
    assert record_path and record_path in cancelled.message
    record = json.loads(Path(record_path).read_text())["steps"]
    assert record["classical"]["status"] == "failed" and record["classical"]["partial_dataset"]
    partial = read_dataset(record["classical"]["partial_dataset"])
    kept = partial.select(partial.sequence == "classical")
    assert len(kept) > 0

    client = sim["client"]
    feedback: list = []
    status, result = client.run("commission", client.goal("commission", **GOAL,
                                resume=record_path), feedback.append, 900.0)  # fmt: skip
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert list(result.step_status) == ["done"] * len(STEPS)
    skipped = {f.step for f in feedback if f.status == "skipped"}
    assert skipped == {"reference", "scale", "self", "validate-self"}
    # no sample collected twice: one scale and one self dataset; the resumed classical
    # dataset starts with the interrupted one's rows and holds each planned place once
    assert len(_datasets(sim, "scale")) == len(_datasets(sim, "self")) == 1
    assert len(_datasets(sim, "classical")) == 2
    steps = json.loads(Path(result.record_path).read_text())["steps"]
    assert steps["classical"]["resumed"] == len(kept)
    data = read_dataset(steps["classical"]["dataset_path"])
    rows = data.select(data.sequence == "classical")
    places = list(zip(rows.pose.tolist(), rows.cycle.tolist(), strict=True))
    assert len(places) == len(set(places)) > len(kept)
    assert np.array_equal(rows.u[: len(kept)], kept.u)
    # every step's result within the simulator's truth
    truth = sim["truth"]
    scale = read_calibration(steps["scale"]["calibration_path"])
    bound = sigma_bound(1) * float(scale.extra["scale_sigma"])
    assert abs(scale.scale - truth["scale"]) < bound
    assert_matches_truth(calibration_to_msg(read_calibration(steps["self"]["calibration_path"])),
                         truth)  # fmt: skip
    classical = read_calibration(steps["classical"]["calibration_path"])
    assert_matches_truth(calibration_to_msg(classical), encoder_frame_truth(truth))
    # the better validated model active, the verdict's figures its validation's
    ap = {m: steps[f"validate-{m}"]["ap_m"] for m in ("self", "classical")}
    assert result.active_model == min(ap, key=ap.get)
    assert result.ap_m == pytest.approx(min(ap.values())) and result.ap_m < 1e-6
    assert len(result.predicted_sigma_m) == len(result.measured_sigma_m) == 5
    assert result.calibration.method == result.active_model
    assert Path(result.urdf_path).is_file()
    summary = (Path(result.report_path) / "summary.md").read_text()
    assert "## Verdict" in summary and f"Active: the {result.active_model} model" in summary
    assert result.bench_s == pytest.approx(sum(b for b in result.step_bench_s if math.isfinite(b)))

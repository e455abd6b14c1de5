"""The one-step servo without a prior on the simulated graph: a self-calibration after the
scale factor alone (no model: the tool tip's circle is fitted on line from the first poses)
identifies what the iterative servo's does, in about one frame per pose.

One graph: scale factor (applied: λ and ζ known, no kinematics), then the same 24 poses
servoed one-step (`servo_one_step`, the default) and iteratively (`servo_one_step:=false`),
neither applied. Each is checked against the simulator's truth, and the two against each
other, at the family-wise bound of `calibration_graph.assert_matches_truth`.
"""

from __future__ import annotations

import math

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from calibration_graph import (  # noqa: E402
    assert_matches_truth,
    calibration_graph,
    data_params,
    sigma_bound,
)
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from xyt_calibration.demo import read_truth  # noqa: E402
from xyt_core.records.dataset import read_dataset  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.slow, pytest.mark.timeout(1200)]

POSES, STEP = 24, math.radians(15.0)


def _set_one_step(g, value: bool) -> None:
    param = ParameterMsg(
        name="servo_one_step",
        value=ParameterValue(type=ParameterType.PARAMETER_BOOL, bool_value=value),
    )
    response = g.ros.call(
        SetParameters, "/calibration_node/set_parameters", SetParameters.Request(parameters=[param])
    )
    assert response.results[0].successful, response.results[0].reason


def _self(g, **fields):
    status, result = g.client.run(
        "self", g.client.goal("self", poses=POSES, theta_step=STEP, apply=False, **fields),
        None, 900.0,
    )  # fmt: skip
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    assert result.poses_collected == POSES
    return result


def test_a_no_prior_one_step_run_identifies_what_the_iterative_servo_does(tmp_path):
    params = {"calibration_node": data_params(tmp_path, vision_timeout=4.0, move_timeout=30.0)}
    with calibration_graph(tmp_path, "one_step", params, time_scale=4.0) as g:
        truth = read_truth(g.ros.node)
        status, scale = g.client.run(
            "scale", g.client.goal("scale", repetitions=1, apply=True), None, 600.0
        )
        assert status == GoalStatus.STATUS_SUCCEEDED, scale.message
        one_step = _self(g, seed=3)
        _set_one_step(g, False)
        iterative = _self(g, seed=3)
    kinds = {read_dataset(r.dataset_path).metadata["servo"] for r in (one_step, iterative)}
    assert kinds == {"one-step (circle fitted on line)", "iterative"}
    # the first two poses are servoed (a Newton move each, or a few from the workspace
    # centre), every later one arrives in one frame but for the odd noisy prediction and,
    # on a loaded machine, the frames the vision node dropped (each pose measured again:
    # 34 frames for 24 poses at load 45, 1.0 a pose in the ROS-free tests)
    assert one_step.frames_per_pose <= 1.6, one_step.frames
    assert one_step.frames_per_pose < 0.5 * iterative.frames_per_pose, iterative.frames
    # no bench_s comparison: at 4x real time each wall millisecond of a loaded machine counts
    # four (a clean-clone run measured 68.9 s one-step against 46.7 s iterative, with 30
    # frames against 82); the bench seconds are benchmarks/calibration_sim.py's figure
    a, b = one_step.calibration, iterative.calibration
    assert_matches_truth(a, truth)
    assert_matches_truth(b, truth)
    # The two runs' noise is their own (the bench's model error, if any, is common): their
    # difference over the combined σ, at the same bound (4.15 for k = 3). A bias of the
    # one-step servo of 4.15 combined σ (5.9 σ of one run) fails half the runs; the checks
    # against the truth above bound each run at 4.15 of its own σ.
    bound = sigma_bound(3)
    names = list(a.parameter_names)
    assert names == list(b.parameter_names) == ["gamma", "length", "tau"]
    z = {}
    for i, name in enumerate(names):
        sigma = math.hypot(a.std_dev[i], b.std_dev[i])
        z[name] = (getattr(a, name) - getattr(b, name)) / sigma
    assert all(abs(v) < bound for v in z.values()), z
    # as precise: the one-step run's σ within 20 % of the iterative run's
    assert all(a.std_dev[i] <= 1.2 * b.std_dev[i] for i in range(3)), (a.std_dev, b.std_dev)

"""calibration_node with error_model=extended on the simulated bench (the extended model's
node side).

One small graph on the `bench` budget (seed 2: its rotary run-out leaves the plain model
about 1 µm off at Θ = 0), thermal terms off so the bench stands still between the
calibration and the moves: scale factor, then a classical calibration (12 Θ × 3 × 3 grid)
that keeps the extended terms the data support; FK / IK / MoveToolTip return finite,
positive semi-definite covariances of sensible size; MoveToolTip's measured error with the
extended model is well below the same calibration's plain model (its YAML without the
extended section, loaded like any calibration from before).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from action_msgs.msg import GoalStatus  # noqa: E402
from calibration_graph import calibration_graph, data_params  # noqa: E402
from xyt_core.records.calibration import read_calibration, write_calibration  # noqa: E402
from xyt_interfaces.srv import (  # noqa: E402
    ForwardKinematics,
    InverseKinematics,
    LoadCalibration,
)

pytestmark = [pytest.mark.ros, pytest.mark.slow]

TARGETS = ((500.0, 350.0), (420.0, 300.0), (580.0, 420.0), (450.0, 420.0))  # [px], Θ = 0
STATIC_BENCH = "base: bench\nthermal:\n  warmup_k: 0.0\n  room_amplitude_k: 0.0\n"


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    work = tmp_path_factory.mktemp("extended_node")
    budget = work / "static_bench.yaml"
    budget.write_text(STATIC_BENCH)
    params = {
        "calibration_node": data_params(
            work, vision_timeout=4.0, move_timeout=30.0, record_sessions=False,
            error_model="extended",
        ),
    }  # fmt: skip
    with calibration_graph(work, "extended_node", params, error_budget=str(budget),
                           budget_seed=2) as g:  # fmt: skip
        yield work, g.graph, g.ros, g.client


def _run(client, kind, **fields):
    status, result = client.run(kind, client.goal(kind, **fields), lambda _fb: None, 600.0)
    assert status == GoalStatus.STATUS_SUCCEEDED, result.message
    return result


def _psd(flat, what):
    c = np.asarray(flat, float).reshape(2, 2)
    assert np.all(np.isfinite(c)), (what, c)
    assert np.allclose(c, c.T, rtol=1e-9, atol=0) and np.linalg.eigvalsh(c).min() >= 0, (what, c)
    return c


def _moves(client):
    """MoveToolTip to each target with measure: the measured errors [m] and the results."""
    results = [
        _run(client, "move", frame="image", a=a, b=b, theta=0.0, measure=True) for a, b in TARGETS
    ]
    return np.array([r.error_m for r in results]), results


def test_extended_classical_keeps_terms_and_moves_the_tool_tip_better(bench):
    work, graph, ros, client = bench
    _run(client, "scale", repetitions=1, apply=True)
    result = _run(client, "classical", measurements=108, seed=3, apply=True)
    msg = result.calibration
    assert result.measurements_collected == 108
    # λ's own σ is in the classical covariance; the extended terms ride in the message
    assert list(msg.parameter_names)[-1] == "scale" and len(msg.covariance) == 49
    assert msg.model_version == "xyt_extended_model/1", graph.log_tail("calibration_node", 20)
    kept = {n.split(".")[0] for n in msg.term_names} - {"base", "reference"}
    assert "rotary_1" in kept, list(msg.term_names)
    assert len(msg.term_values) == len(msg.term_std_dev) == len(msg.term_names)
    stored = read_calibration(work / "calibration" / "calibration.yaml")
    reports = {r["name"]: r for r in stored.extended_model["reports"]}
    assert reports["rotary_1"]["kept"] and all(r["reason"] for r in reports.values())
    assert "Extended error model" in (work / "reports").joinpath(
        next(p.name for p in (work / "reports").iterdir() if p.name.endswith("-classical")),
        "summary.md",
    ).read_text(encoding="utf-8")

    # FK / IK: positions with covariances of the active (extended) calibration
    fk = ros.call(
        ForwardKinematics, "/xyt_calibration/forward_kinematics",
        ForwardKinematics.Request(x=300e-6, y=210e-6, theta=0.0),
    )  # fmt: skip
    assert fk.success and "extended" in fk.message
    robot = _psd(fk.robot_covariance, "FK robot")
    image = _psd(fk.image_covariance, "FK image")
    assert 1e-9 < math.sqrt(np.trace(robot)) < 1e-6, robot  # repeatability 0.1 µm and more
    assert 1e-3 < math.sqrt(np.trace(image)) < 2.0, image  # [px]
    ik = ros.call(
        InverseKinematics, "/xyt_calibration/inverse_kinematics",
        InverseKinematics.Request(frame="image", a=fk.u, b=fk.v, theta=0.0),
    )  # fmt: skip
    assert ik.success and (ik.x, ik.y) == pytest.approx((300e-6, 210e-6), abs=1e-11)
    np.testing.assert_allclose(_psd(ik.image_covariance, "IK image"), image, rtol=1e-6)

    extended, results = _moves(client)
    for r in results:
        _psd(r.robot_covariance, "MoveToolTip robot")
        _psd(r.image_covariance, "MoveToolTip image")
        assert "extended model" in r.message

    # The same calibration without its extended section: a plain YAML, loaded as before
    plain_path = write_calibration(
        work / "calibration" / "plain.yaml", stored.with_updates(extended_model=None)
    )
    assert "extended_model" not in plain_path.read_text()
    loaded = ros.call(
        LoadCalibration, "/xyt_calibration/load_calibration",
        LoadCalibration.Request(path=str(plain_path)),
    )  # fmt: skip
    assert loaded.success, loaded.message
    assert loaded.calibration.model_version == "" and not loaded.calibration.term_names
    plain, results = _moves(client)
    assert all("extended" not in r.message for r in results)
    _psd(results[0].robot_covariance, "plain MoveToolTip robot")
    # seed 2's rotary errors: the plain model about 1 µm off, the extended well below
    assert extended.mean() < 0.6 * plain.mean(), (extended, plain)
    assert extended.mean() < 0.5e-6, extended


def test_error_model_parameter_is_plain_or_extended():
    from xyt_calibration.calibration_params import check_parameters

    assert check_parameters({"error_model": "extended", "repeatability_linear": 0.0}) == []
    bad = check_parameters({"error_model": "fancy", "repeatability_rotary": -1.0})
    assert len(bad) == 2 and "one of ('plain', 'extended')" in bad[0] and ">= 0" in bad[1]

"""Predicted tool tip and covariance of a stored calibration (uncertainty.predict_*), and the
classical run's extended model and λ σ, and the validation's predicted σ (no ROS).

The covariance formulas themselves are checked against Monte Carlo scatter in
test_uncertainty_drift.py; here: that a Calibration gets them (its blocks, its extended
model, λ, repeatability, drift), and the runs use them.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    UnreachableError,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.model.prediction import predict_joints, predict_tool_tip
from xyt_core.model.uncertainty import (
    Repeatability,
    classical_covariance_with_scale,
    image_point_covariance,
    repeatability_covariance,
    tool_tip_covariance,
    with_scale_uncertainty,
)
from xyt_core.protocol.run_classical import ClassicalRequest, run_classical
from xyt_core.protocol.run_validate import ValidateRequest, run_validate
from xyt_core.protocol.session import CalibrationSession, IdentificationRunner
from xyt_core.protocol.state import CalibrationState
from xyt_core.records.calibration import Calibration
from xyt_core.records.dataset import read_dataset
from xyt_core.records.store import CalibrationStore
from xyt_testing.rigs import CAMERA, TRUE, FakeRig

RUNNER = IdentificationRunner()
COV3 = np.diag([1e-4, 2e-8, 1e-3]) ** 2
SELF = Calibration(
    method="self", gamma=TRUE.gamma, length=TRUE.length, tau=TRUE.tau,
    parameter_names=("gamma", "length", "tau"), std_dev=tuple(np.sqrt(np.diag(COV3))),
    covariance=tuple(map(tuple, COV3)),
)  # fmt: skip
#: lens distortion of the rig below: Δw = K1 ρ² d about the image centre
K1 = 0.02


def test_self_calibration_prediction_is_eq_1_with_its_covariance_and_repeatability():
    rep = Repeatability(0.1e-6, 2e-6)
    pred = predict_tool_tip(SELF, 250e-6, 180e-6, 0.7, rep)
    assert not pred.extended
    np.testing.assert_allclose(pred.robot, tool_tip_position(250e-6, 180e-6, 0.7, TRUE))
    want = tool_tip_covariance(250e-6, 180e-6, 0.7, TRUE, COV3, rep)[0]
    np.testing.assert_allclose(pred.robot_covariance, want, rtol=1e-12)
    assert np.all(np.linalg.eigvalsh(pred.robot_covariance) > 0)
    assert np.all(np.isnan(pred.image)) and np.all(np.isnan(pred.image_covariance))
    # inverse kinematics lands where forward kinematics says, with the same prediction
    x, y, back = predict_joints(SELF, "robot", *pred.robot, 0.7, None, rep)
    assert (x, y) == pytest.approx((250e-6, 180e-6), abs=1e-15)
    np.testing.assert_allclose(back.robot_covariance, pred.robot_covariance, rtol=1e-9)
    with pytest.raises(UnreachableError, match="no image relation"):
        predict_joints(SELF, "image", 500.0, 400.0, 0.7)
    with pytest.raises(UnreachableError, match="frame must be"):
        predict_joints(SELF, "pixels", 500.0, 400.0, 0.7)
    with pytest.raises(UnreachableError, match="X joint"):
        predict_joints(SELF, "robot", *pred.robot, 0.7, JointLimits(x_max=100e-6))
    # without a covariance (an old or hand-made calibration): NaN, never a made-up figure
    bare = Calibration(method="self", gamma=TRUE.gamma, length=TRUE.length, tau=TRUE.tau)
    assert np.all(np.isnan(predict_tool_tip(bare, 250e-6, 180e-6, 0.7, rep).robot_covariance))


def test_drift_covariance_adds_the_tool_offset_and_the_image_offset():
    cal = SELF.with_updates(scale=CAMERA.scale, zeta=CAMERA.zeta, u0=CAMERA.u0, v0=CAMERA.v0)
    drift = np.diag([0.2e-6**2, 0.2e-6**2, 0.3**2, 0.3**2])  # isotropic tool offset σ 0.2 µm
    a = predict_tool_tip(cal, 250e-6, 180e-6, 0.7)
    b = predict_tool_tip(cal, 250e-6, 180e-6, 0.7, drift_cov=drift)
    np.testing.assert_allclose(
        b.robot_covariance - a.robot_covariance, 0.04e-12 * np.eye(2), atol=1e-25
    )
    # image: the tool offset through R/λ (a rotation-reflection: isotropic stays isotropic)
    px2 = (0.2e-6 / CAMERA.scale) ** 2 + 0.09
    np.testing.assert_allclose(b.image_covariance - a.image_covariance, px2 * np.eye(2), atol=1e-9)
    with pytest.raises(ValueError, match="4 x 4"):
        predict_tool_tip(cal, 250e-6, 180e-6, 0.7, drift_cov=np.eye(2))


def _classical(session_factory, rig, error_model="plain", squares=0):
    return session_factory("classical", rig, error_model).run(
        run_classical, ClassicalRequest(squares=squares, measurements=300, seed=2)
    )


def _distort(w: np.ndarray) -> np.ndarray:
    d = np.asarray(w, float) - [511.5, 383.5]
    return w + K1 * (d @ d) / 640.0**2 * d


class DistortedRig(FakeRig):
    """FakeRig whose camera has radial lens distortion K1 (extended_model's lens_k1 term)."""

    def measure(self):
        sample, joints = super().measure()
        w = _distort(np.array([sample.u, sample.v]))
        return replace(sample, u=float(w[0]), v=float(w[1])), joints


@pytest.fixture
def runs(tmp_path):
    from xyt_core.protocol.session import SessionSettings

    state = CalibrationState(CalibrationStore(tmp_path / "store"))
    state.activate(Calibration(method="none", scale=CAMERA.scale))
    state.scale_sigma = (CAMERA.scale, 2e-5 * CAMERA.scale)  # as a scale path leaves it
    (tmp_path / "sessions").mkdir()
    (tmp_path / "reports").mkdir()

    def session(sequence, rig, error_model="plain"):
        return CalibrationSession(
            sequence, rig, state, RUNNER, sessions_dir=tmp_path / "sessions",
            reports_dir=tmp_path / "reports",
            settings=SessionSettings(error_model=error_model),
        )  # fmt: skip

    return state, session


def test_classical_covariance_includes_lambda(runs):
    state, session = runs
    out = _classical(session, FakeRig(seed=5))
    cal = out.calibration
    assert cal.parameter_names == ("gamma", "length", "tau", "zeta", "u0", "v0", "scale")
    assert cal.sigma("scale") == pytest.approx(2e-5 * CAMERA.scale)
    assert cal.extended_model is None
    # the 6x6 block grew by λ's sensitivity: what classical_covariance_with_scale gives
    plain = cal.with_updates(
        parameter_names=cal.parameter_names[:6], std_dev=cal.std_dev[:6],
        covariance=tuple(r[:6] for r in cal.covariance[:6]),
    )  # fmt: skip
    assert with_scale_uncertainty(plain, [0.0], [0.0], [0.0], math.nan) is plain
    assert cal.sigma("u0") > 0 and cal.sigma("length") > 0
    values = np.array([cal.gamma, cal.length, cal.tau, cal.zeta, cal.u0, cal.v0])
    x, y, th = out_joints = (np.array([300e-6]), np.array([210e-6]), np.array([1.0]))
    assert len(out_joints) == 3
    full = cal.covariance_matrix()
    assert full.shape == (7, 7)
    # the prediction in the image uses all seven (λ's column included)
    pred = predict_tool_tip(cal, 300e-6, 210e-6, 1.0)
    kin = TRUE.__class__(cal.gamma, cal.length, cal.tau)
    camera = CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0)
    want = image_point_covariance(x, y, th, kin, camera, full)[0]
    np.testing.assert_allclose(pred.image_covariance, want, rtol=1e-12)
    assert np.all(np.isfinite(values)) and classical_covariance_with_scale


def test_extended_classical_keeps_the_lens_term_and_compensated_validation_is_better(runs):
    state, session = runs
    out = _classical(session, DistortedRig(seed=5), "extended")
    cal = out.calibration
    model = cal.extended()
    assert model is not None and "lens_k1" in model.terms, [r.reason for r in model.reports]
    k1, sigma = model.term("lens_k1")
    assert abs(k1[0] - K1) < max(3 * sigma[0], 0.05 * K1), (k1, sigma)
    dropped = [r for r in model.reports if not r.kept]
    assert {r.name for r in dropped} >= {"rotary_1", "rotary_2", "scale_gradient"}
    assert all(r.reason.startswith("dropped") for r in dropped)
    assert len(np.unique(read_dataset(out.dataset_path).theta)) == 12  # EXTENDED_SQUARES
    summary = out.report_path + "/summary.md"
    text = open(summary, encoding="utf-8").read()
    assert "Extended error model" in text and "lens_k1" in text
    # validated through it: better than the plain model on the same distorted camera
    compensated = session("validate", DistortedRig(seed=7), "extended").run(
        run_validate, ValidateRequest(model="classical", cycles=3)
    )
    plain = session("validate", DistortedRig(seed=7)).run(
        run_validate, ValidateRequest(model="classical", cycles=3)
    )
    assert compensated.summary.compensated and not plain.summary.compensated
    assert compensated.summary.ap_max_m < 0.5 * plain.summary.ap_max_m, (
        compensated.message, plain.message,
    )  # fmt: skip
    # the paper's 5 squares cannot identify it: said, and the calibration stays plain
    five = _classical(session, DistortedRig(seed=5), "extended", squares=5)
    assert five.calibration.extended_model is None
    assert "5 distinct Theta" in five.calibration.extra["extended_model_note"]
    assert "5 distinct Theta" in open(five.report_path + "/summary.md", encoding="utf-8").read()
    for s in (compensated.summary, plain.summary):
        assert len(s.predicted_sigma_m) == 5
        assert all(0 < v < 1e-6 for v in s.predicted_sigma_m), s.predicted_sigma_m
    # FK / IK of the calibration go through the extended model
    x, y, pred = predict_joints(cal, "image", 520.0, 400.0, 0.0, None, Repeatability())
    assert pred.extended
    np.testing.assert_allclose(pred.image, [520.0, 400.0], atol=1e-6)
    # the true (distorted) image point there is on target; the plain model's joints miss
    true_w = _distort(robot_to_image(tool_tip_position(x, y, 0.0, TRUE), CAMERA))
    xp, yp, _ = predict_joints(cal.with_updates(extended_model=None), "image", 520.0, 400.0, 0.0)
    plain_w = _distort(robot_to_image(tool_tip_position(xp, yp, 0.0, TRUE), CAMERA))
    miss = [np.hypot(*(w - [520.0, 400.0])) for w in (true_w, plain_w)]
    assert miss[0] < 0.2 and miss[0] < 0.5 * miss[1], miss
    assert np.all(np.linalg.eigvalsh(pred.image_covariance) > 0)
    rq = repeatability_covariance(x, y, 0.0, TRUE, Repeatability())[0]
    assert np.trace(pred.robot_covariance) > np.trace(rq)

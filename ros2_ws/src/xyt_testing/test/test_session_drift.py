"""Re-anchoring a calibration on the synthetic rig (`xyt_testing.rigs`) after a known drift,
the drift model stored with the calibration and applied (no ROS)."""

import math
from pathlib import Path

import numpy as np
import pytest
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    joints_for_image_point,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.protocol.drift import DriftModel, DriftObservation
from xyt_core.protocol.rig import CentroidSample, Joints
from xyt_core.protocol.run_classical import ClassicalRequest, run_classical
from xyt_core.protocol.run_reanchor import ReanchorRequest, run_reanchor
from xyt_core.protocol.run_validate import ValidateRequest, run_validate
from xyt_core.protocol.session import CalibrationSession, IdentificationRunner
from xyt_core.protocol.state import CalibrationState, Refused
from xyt_core.records.calibration import Calibration, read_calibration
from xyt_core.records.dataset import read_dataset
from xyt_core.records.store import CalibrationStore
from xyt_testing.rigs import CAMERA, TRUE, FakeRig

RUNNER = IdentificationRunner()
T_REF = 293.15
#: the injected drift: tool offset in the table frame [m], image offset [px]
TOOL_D = np.array([0.40e-6, -0.25e-6])
IMAGE_D = np.array([1.0, -0.6])


def drifted_truth() -> tuple[KinematicParameters, CameraParameters]:
    """The rig's truth after the drift (the tool vector L(cos τ, sin τ) + d, origin + δw0)."""
    tool = TRUE.length * np.array([math.cos(TRUE.tau), math.sin(TRUE.tau)]) + TOOL_D
    kin = KinematicParameters(TRUE.gamma, float(np.hypot(*tool)), math.atan2(tool[1], tool[0]))
    cam = CameraParameters(CAMERA.scale, CAMERA.zeta, CAMERA.u0 + IMAGE_D[0],
                           CAMERA.v0 + IMAGE_D[1])  # fmt: skip
    return kin, cam


class DriftedRig(FakeRig):
    """FakeRig whose tool and camera have drifted (truth: `drifted_truth`)."""

    def measure(self):
        kin, cam = drifted_truth()
        self.frames += 1
        w = robot_to_image(tool_tip_position(*self.q, kin), cam)
        w = w + self.rng.normal(0, self.centroid_sigma, 2)
        return CentroidSample(True, float(w[0]), float(w[1]), float(self.frames), ""), Joints(
            *self.reading()
        )


class Conditions:
    def __init__(self):
        self.t, self.temperature = 1000.0, T_REF

    def __call__(self):
        return self.t, self.temperature


@pytest.fixture
def bench(tmp_path):
    conditions = Conditions()
    state = CalibrationState(CalibrationStore(tmp_path / "store"), conditions=conditions)
    (tmp_path / "sessions").mkdir()
    (tmp_path / "reports").mkdir()

    def session(sequence, rig):
        return CalibrationSession(
            sequence, rig, state, RUNNER,
            sessions_dir=tmp_path / "sessions", reports_dir=tmp_path / "reports",
        )  # fmt: skip

    return state, session, conditions


def image_error(cal: Calibration, truth, targets, theta=0.4) -> np.ndarray:
    """Where the tool tip lands [px] minus the targets, moved by `cal`'s inverse kinematics."""
    kin, cam = truth
    x, y = joints_for_image_point(targets, theta, KinematicParameters(cal.gamma, cal.length,
                                  cal.tau), CameraParameters(cal.scale, cal.zeta, cal.u0,
                                  cal.v0))  # fmt: skip
    return robot_to_image(tool_tip_position(x, y, theta, kin), cam) - targets


TARGETS = np.array([[420.0, 330.0], [600.0, 420.0], [512.0, 384.0]])


def test_reanchor_measures_the_injected_drift_and_its_model_restores_the_accuracy(bench):
    state, session, conditions = bench
    state.activate(Calibration(method="none", scale=CAMERA.scale))
    cal = (
        session("classical", FakeRig(seed=5))
        .run(run_classical, ClassicalRequest(measurements=200, seed=2, apply=True))
        .calibration
    )
    assert state.active is cal and state.compensated() == (cal, False)
    e0 = image_error(cal, (TRUE, CAMERA), TARGETS)  # the calibration's own error
    e1 = image_error(cal, drifted_truth(), TARGETS)
    assert np.hypot(*(e1 - e0).T).min() > 0.5  # the drift moves the tip by > 0.5 px

    conditions.t, conditions.temperature = 1600.0, T_REF + 1.0
    out = session("reanchor", DriftedRig(seed=3)).run(run_reanchor, ReanchorRequest(apply=True))
    r = out.result
    assert 3 <= r.n_poses <= 6 and out.design.sigma_m <= 0.1e-6
    assert r.tool_drift_m == pytest.approx(np.hypot(*TOOL_D), abs=4 * r.tool_drift_sigma_m)
    cal_w0 = np.hypot(cal.sigma("u0"), cal.sigma("v0"))  # the calibration's own origin error
    np.testing.assert_allclose(r.offset[2:], IMAGE_D, atol=4 * r.image_drift_sigma_px + 3 * cal_w0)
    assert len(read_dataset(out.dataset_path).x) == r.n_poses
    assert out.report_path and (Path(out.report_path) / "drift-history.png").is_file()

    # stored: the YAML holds the history; the calibration's parameters are unchanged
    stored = read_calibration(state.active_path)
    model = DriftModel.from_dict(stored.drift_model)
    assert len(model.observations) == 1 and model.temperature_ref_k == T_REF
    assert model.t_ref_s == 1000.0 and stored.length == cal.length
    assert model.to_dict()["regressors"] == ["temperature"]
    # applied at the same temperature: the error is back to the calibration's own, within
    # 3 sigma of the re-anchor's predicted image-point covariance
    compensated, applied = state.compensated()
    assert applied
    e2 = image_error(compensated, drifted_truth(), TARGETS)
    cov = r.tip_covariance_px2(0.4, cal.parameters)
    for k in range(len(TARGETS)):
        d = e2[k] - e0[k]
        assert float(d @ np.linalg.solve(cov, d)) < 3.0**2 * 2, (d, np.sqrt(np.diag(cov)))
    # half the temperature change: half the drift (the adaptive model, linear in T)
    half = state.drift_estimate(temperature_k=T_REF + 0.5)
    np.testing.assert_allclose(half[0], r.offset / 2, rtol=1e-6, atol=1e-15)
    # a validation applies the drift model too
    v = session("validate", DriftedRig(seed=4)).run(run_validate, ValidateRequest(cycles=2))
    assert v.summary.ap_max_m < 0.3e-6

    # a restarted node (a new state over the same store) applies the stored history
    again = CalibrationState(CalibrationStore(state.store.directory), conditions=conditions)
    assert again.load() is not None
    np.testing.assert_allclose(again.drift_estimate()[0], r.offset, rtol=1e-9)
    # a second re-anchor, not applied, leaves the model as it was
    before = state.active.drift_model
    session("reanchor", DriftedRig(seed=6)).run(run_reanchor, ReanchorRequest(poses=4))
    assert state.active.drift_model == before


def test_reanchor_refuses_without_a_full_calibration(bench):
    state, session, _ = bench
    with pytest.raises(Refused, match="re-anchor needs an active calibration"):
        session("reanchor", FakeRig()).run(run_reanchor, ReanchorRequest())
    state.activate(Calibration(method="none", scale=CAMERA.scale))
    with pytest.raises(Refused, match="re-anchor needs"):
        session("reanchor", FakeRig()).run(run_reanchor, ReanchorRequest())
    state.activate(_truth_calibration())
    with pytest.raises(Refused, match="at least 3 poses"):
        session("reanchor", FakeRig()).run(run_reanchor, ReanchorRequest(poses=2))
    with pytest.raises(Refused, match="finite"):
        session("reanchor", FakeRig()).run(run_reanchor, ReanchorRequest(theta_start=math.nan))


def _truth_calibration() -> Calibration:
    return Calibration(method="classical", gamma=TRUE.gamma, length=TRUE.length, tau=TRUE.tau,
                       scale=CAMERA.scale, zeta=CAMERA.zeta, u0=CAMERA.u0,
                       v0=CAMERA.v0)  # fmt: skip


def test_a_stored_drift_history_is_applied_after_loading(tmp_path):
    """A calibration YAML with a drift history: forward kinematics applies its estimate."""
    from xyt_core.records.calibration import write_calibration

    cov = tuple(tuple(r) for r in np.diag([1e-16, 1e-16, 1e-4, 1e-4]))
    model = DriftModel(t_ref_s=0.0, temperature_ref_k=T_REF)
    model.add(DriftObservation(3600.0, (0.2e-6, 0.1e-6, 0.8, -0.4), cov, T_REF + 2.0))
    cal = _truth_calibration().with_updates(drift_model=model.to_dict())
    store = CalibrationStore(tmp_path)
    write_calibration(store.active_path, cal)
    state = CalibrationState(store, conditions=lambda: (7200.0, T_REF + 1.0))
    state.load()
    compensated, applied = state.compensated()
    assert applied
    assert compensated.u0 == pytest.approx(CAMERA.u0 + 0.4) and compensated.v0 == pytest.approx(
        CAMERA.v0 - 0.2
    )
    tool = TRUE.length * np.array([math.cos(TRUE.tau), math.sin(TRUE.tau)])
    moved = tool + np.array([0.1e-6, 0.05e-6])
    assert compensated.length == pytest.approx(np.hypot(*moved), rel=1e-12)
    # forward kinematics with it: the tool tip moves by the table-frame offset
    q = (250e-6, 200e-6, TRUE.gamma)  # table frame along the robot frame
    kin = KinematicParameters(compensated.gamma, compensated.length, compensated.tau)
    shift = tool_tip_position(*q, kin) - tool_tip_position(*q, TRUE)
    np.testing.assert_allclose(shift, [0.1e-6, 0.05e-6], atol=1e-12)
    # no temperature known while the model needs one: not applied
    state.conditions = lambda: (7200.0, math.nan)
    assert state.compensated() == (state.active, False)


def test_the_applied_drift_estimate_moves_an_extended_model_and_widens_the_prediction(tmp_path):
    """compensated_with_covariance: the drift estimate's covariance goes into the predicted
    covariances (FK/IK/MoveToolTip), and an extended model's base moves with the offset."""
    from xyt_core.identification.extended_basis import ModelReference
    from xyt_core.identification.extended_model import ExtendedModel
    from xyt_core.model.prediction import predict_tool_tip
    from xyt_core.records.calibration import write_calibration

    cov = tuple(tuple(r) for r in np.diag([4e-16, 4e-16, 1e-2, 1e-2]))
    model = DriftModel(t_ref_s=0.0, temperature_ref_k=T_REF)
    model.add(DriftObservation(3600.0, (0.2e-6, 0.1e-6, 0.8, -0.4), cov, T_REF + 2.0))
    base = (TRUE.gamma, TRUE.length, TRUE.tau, CAMERA.zeta, CAMERA.u0, CAMERA.v0)
    sigma = (1e-5, 1e-8, 1e-5, 1e-5, 0.01, 0.01)
    extended = ExtendedModel(
        base=base, scale=CAMERA.scale, reference=ModelReference(250e-6, 200e-6, 100e-6),
        terms=(), coefficients=(), covariance=tuple(tuple(r) for r in np.diag(np.square(sigma))),
        std_dev=sigma,
    )  # fmt: skip
    cal = _truth_calibration().with_updates(
        drift_model=model.to_dict(), extended_model=extended.to_dict(),
        parameter_names=("gamma", "length", "tau", "zeta", "u0", "v0"),
        std_dev=sigma, covariance=tuple(tuple(r) for r in np.diag(np.square(sigma))),
    )  # fmt: skip
    store = CalibrationStore(tmp_path)
    write_calibration(store.active_path, cal)
    state = CalibrationState(store, conditions=lambda: (7200.0, T_REF + 1.0))
    state.load()
    moved, drift_cov = state.compensated_with_covariance()
    assert drift_cov is not None and drift_cov.shape == (4, 4)
    # half the temperature change: half the offset, in the plain and the extended parameters
    assert moved.u0 == pytest.approx(CAMERA.u0 + 0.4)
    moved_base = moved.extended().base
    assert moved_base[4] == pytest.approx(CAMERA.u0 + 0.4)
    assert moved_base[5] == pytest.approx(CAMERA.v0 - 0.2)
    assert moved_base[1] == pytest.approx(moved.length, rel=1e-12)
    q = (250e-6, 200e-6, 0.3)
    plain = predict_tool_tip(moved, *q)
    with_drift = predict_tool_tip(moved, *q, drift_cov=drift_cov)
    assert plain.extended and with_drift.extended
    extra = np.trace(with_drift.image_covariance) - np.trace(plain.image_covariance)
    # at least the image offset's own variance, both axes (drift_cov's du0, dv0 diagonal)
    assert extra >= drift_cov[2, 2] + drift_cov[3, 3] - 1e-12
    assert np.all(np.linalg.eigvalsh(with_drift.robot_covariance) >= -1e-30)
    # not compensated: no covariance
    state.conditions = lambda: (7200.0, math.nan)
    assert state.compensated_with_covariance() == (state.active, None)


def test_the_drift_estimate_is_cached_per_calibration_and_refitted_for_a_new_one(
    tmp_path, monkeypatch
):
    """drift_estimate parses and fits the active calibration's drift model once (not per
    FK/IK/MoveToolTip call): the same numbers as a fresh DriftModel.predict, refitted after
    a re-anchor (a new calibration) or another calibration, never by a copy's change."""
    fits = []
    real_fit = DriftModel.fit

    def counting(self):
        fits.append(1)
        return real_fit(self)

    cov = tuple(tuple(r) for r in np.diag([1e-16, 1e-16, 1e-4, 1e-4]))
    model = DriftModel(t_ref_s=0.0, temperature_ref_k=T_REF)
    model.add(DriftObservation(3600.0, (0.2e-6, 0.1e-6, 0.8, -0.4), cov, T_REF + 2.0))
    conditions = Conditions()
    state = CalibrationState(CalibrationStore(tmp_path), conditions=conditions)
    state.activate(_truth_calibration().with_updates(drift_model=model.to_dict()))
    monkeypatch.setattr(DriftModel, "fit", counting)

    def expected(m: DriftModel, t: float, temp: float):
        """A fresh parse and fit of the history, uncounted."""
        return real_fit(DriftModel.from_dict(m.to_dict())).predict(t, temp)

    for t, temp in ((1000.0, T_REF + 0.5), (5000.0, T_REF + 1.5), (9000.0, T_REF - 1.0)):
        conditions.t, conditions.temperature = t, temp
        got = state.drift_estimate()
        want = expected(model, t, temp)
        np.testing.assert_array_equal(got[0], want[0])  # identical, not merely close
        np.testing.assert_array_equal(got[1], want[1])
        assert state.compensated()[1]
    assert len(fits) == 1, "parsed and fitted once for the same calibration"

    # a re-anchor adds an observation: a new calibration object, refitted
    model.add(DriftObservation(7200.0, (0.5e-6, 0.2e-6, 1.5, -0.9), cov, T_REF + 3.0))
    model.add(DriftObservation(8000.0, (0.6e-6, 0.3e-6, 1.8, -1.0), cov, T_REF + 3.5))
    state.activate(state.active.with_updates(drift_model=model.to_dict()))
    got = state.drift_estimate()
    np.testing.assert_array_equal(got[0], expected(model, conditions.t, conditions.temperature)[0])
    assert len(fits) == 2

    # the record's typed drift model is a copy: adding to it changes neither the record,
    # nor its estimate, nor the file it writes (a change is a new record: with_updates)
    before = state.drift_estimate()
    copy = state.active.drift()
    copy.add(DriftObservation(8500.0, (0.9e-6, 0.4e-6, 2.5, -1.4), cov, T_REF + 4.0))
    assert len(state.active.drift().observations) == 3 == len(copy.observations) - 1
    assert len(state.active.to_dict()["drift_model"]["observations"]) == 3
    np.testing.assert_array_equal(state.drift_estimate()[0], before[0])
    assert len(fits) == 2
    state.activate(state.active.with_updates(drift_model=copy.to_dict()))
    got = state.drift_estimate()
    np.testing.assert_array_equal(got[0], expected(copy, conditions.t, conditions.temperature)[0])
    assert len(fits) == 3
    model = copy

    # another calibration without a drift history: no estimate; back to one with: refitted
    state.activate(_truth_calibration())
    assert state.drift_estimate() is None
    state.activate(_truth_calibration().with_updates(drift_model=model.to_dict()))
    assert state.drift_estimate() is not None
    assert len(fits) == 4


class ToolDriftedRig(FakeRig):
    """FakeRig whose tool alone has drifted by TOOL_D (table frame): the camera stands still."""

    def measure(self):
        kin, _ = drifted_truth()
        self.frames += 1
        w = robot_to_image(tool_tip_position(*self.q, kin), CAMERA)
        w = w + self.rng.normal(0, self.centroid_sigma, 2)
        return CentroidSample(True, float(w[0]), float(w[1]), float(self.frames), ""), Joints(
            *self.reading()
        )


def test_a_classical_validation_after_a_drift_feeds_the_drift_model_toward_the_truth(tmp_path):
    """settings.validation_drift: the validation's mean image error becomes a drift
    observation (the tool tip's offset at its Θ) that moves the estimate toward TOOL_D; off
    by default."""
    from xyt_core.protocol.session import SessionSettings

    conditions = Conditions()
    state = CalibrationState(CalibrationStore(tmp_path / "store"), conditions=conditions)
    for d in ("sessions", "reports"):
        (tmp_path / d).mkdir()

    def session(sequence, rig, **settings):
        return CalibrationSession(
            sequence, rig, state, RUNNER, sessions_dir=tmp_path / "sessions",
            reports_dir=tmp_path / "reports", settings=SessionSettings(**settings),
        )  # fmt: skip

    state.activate(Calibration(method="none", scale=CAMERA.scale))
    cal = (
        session("classical", FakeRig(seed=5))
        .run(run_classical, ClassicalRequest(measurements=200, seed=2, apply=True))
        .calibration
    )
    conditions.t, conditions.temperature = 1600.0, T_REF + 1.0
    theta = 1.2  # [rad] not 0: the offset is turned from the image into the table frame
    request = ValidateRequest(cycles=5, theta=theta)
    off = session("validate", ToolDriftedRig(seed=4)).run(run_validate, request)
    assert off.drift is None and state.active is cal  # off by default

    out = session("validate", ToolDriftedRig(seed=4), validation_drift=True).run(
        run_validate, request
    )
    assert out.drift is not None and out.drift.source == "sequence"
    assert "drift observation" in out.message
    estimate, cov = state.drift_estimate()
    sigma = np.sqrt(np.diag(cov)[:2])
    # the calibration's own tool-tip error at these points bounds what the estimate can see
    own = image_error(cal, (TRUE, CAMERA), TARGETS, theta).mean(axis=0) * CAMERA.scale
    assert np.hypot(*(estimate[:2] - TOOL_D)) < 0.25 * np.hypot(*TOOL_D), (estimate, TOOL_D)
    np.testing.assert_allclose(estimate[:2], TOOL_D, atol=float(4 * sigma.max() + np.hypot(*own)))
    stored = DriftModel.from_dict(read_calibration(state.active_path).drift_model)
    assert [o.source for o in stored.observations] == ["sequence"]
    # compensated, the tool tip at the validation's Θ is back near the drifted truth
    compensated, applied = state.compensated()
    assert applied
    kin, _ = drifted_truth()
    before = np.abs(image_error(cal, (kin, CAMERA), TARGETS, theta)).max()
    after = np.abs(image_error(compensated, (kin, CAMERA), TARGETS, theta)).max()
    assert after < before / 3, (before, after)

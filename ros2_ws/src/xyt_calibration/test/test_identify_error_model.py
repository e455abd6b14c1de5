"""Identify / IdentifyDataset honour error_model and λ's σ like ClassicalCalibrate.

No ROS: `dataset_identify.identify_dataset` (what the Identify service and the
IdentifyDataset action call) on a classical dataset measured on the simulated bench's
physics (xyt_sim: the `bench` budget, seed 2, whose rotary run-out leaves the plain model
about 1 µm off; thermal terms off), 12 Θ × 5 × 5 joints as ClassicalCalibrate's extended
grid. Truth: the simulator's noise-free image point at held-out joints.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from xyt_calibration.dataset_identify import IdentifyRequest, identify_dataset
from xyt_core.identification.extended_model import classical_extended_trajectory
from xyt_core.identification.solver import identify_classical
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    robot_to_image,
    tool_tip_position,
)
from xyt_core.model.prediction import predict_tool_tip
from xyt_core.model.uncertainty import (
    MODEL_ERROR_KEY,
    Repeatability,
    model_error_of,
    model_error_px,
)
from xyt_core.protocol.run_classical import classical_model_for
from xyt_core.protocol.run_common import CENTROID_SIGMA_KEY
from xyt_core.protocol.session import IdentificationRunner
from xyt_core.protocol.state import CalibrationState
from xyt_core.records.calibration import Calibration
from xyt_core.records.data_roots import DataRoots
from xyt_core.records.dataset import DatasetWriter
from xyt_core.records.store import CalibrationStore
from xyt_sim.budget import load_budget
from xyt_sim.chain import Geometry, tool_tip
from xyt_sim.errors import realise
from xyt_sim.optics import Camera, image_point

GEOMETRY = Geometry(gamma=-0.0096, length=86.9e-6, tau=4.310)
CAMERA = Camera(scale_m_per_px=0.9379e-6, zeta=-0.025, u0=841.093, v0=157.548)
ERRORS = realise(
    load_budget("bench", overrides={"thermal.warmup_k": 0.0, "thermal.room_amplitude_k": 0.0}), 2
)
CENTROID_SIGMA_PX = 0.1
SCALE_SIGMA = 2e-10  # [m/px] σ of λ known to the node (a scale path's)
SEED = 4


def _true_image(x, y, theta) -> np.ndarray:
    """The simulator's image point (px) of the tool tip at platform joints, noise-free."""
    tip = tool_tip(GEOMETRY, ERRORS, x, y, theta, 0.0)
    return np.atleast_2d(image_point(tip, CAMERA, ERRORS, 0.0))


def _measure(rng, x, y, theta):
    lin, rot = ERRORS.budget.linear, ERRORS.budget.rotary
    xp = x + rng.normal(0.0, lin.repeatability_m, x.size)
    yp = y + rng.normal(0.0, lin.repeatability_m, x.size)
    tp = theta + rng.normal(0.0, rot.repeatability_rad, x.size)
    w = _true_image(xp, yp, tp) + rng.normal(0.0, CENTROID_SIGMA_PX, (x.size, 2))
    return w[:, 0], w[:, 1]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    sessions = tmp_path_factory.mktemp("identify_error_model") / "sessions"
    sessions.mkdir()
    x, y, theta = classical_extended_trajectory(points_per_side=5)
    u, v = _measure(np.random.default_rng(7), x, y, theta)
    noise = {CENTROID_SIGMA_KEY: repr(CENTROID_SIGMA_PX)}  # what ClassicalCalibrate records
    for name, scale, meta in (
        ("no-scale.csv", None, {}),
        ("with-scale.csv", CAMERA.scale_m_per_px, {}),
        ("with-noise.csv", CAMERA.scale_m_per_px, noise),
    ):
        w = DatasetWriter(sessions / name, sequence="classical", scale_m_per_px=scale,
                          sync_each=False, metadata=meta)  # fmt: skip
        for i in range(x.size):
            w.append(pose=i, x=x[i], y=y[i], theta=theta[i], u=u[i], v=v[i])
        w.close()
    return sessions, [x, y, theta, u, v]


def _state(tmp_path, scale_sigma: float | None) -> CalibrationState:
    """A node's state; with `scale_sigma` an active calibration of the true λ with its σ."""
    state = CalibrationState(CalibrationStore(tmp_path / "store"))
    if scale_sigma is not None:
        state.activate(Calibration(method="none", scale=CAMERA.scale_m_per_px,
                                   extra={"scale_sigma": scale_sigma}))  # fmt: skip
    return state


def _identify(tmp_path, sessions, state, path, error_model):
    roots = DataRoots(
        {"store": tmp_path / "store", "sessions": sessions}, default="store", create=True
    )
    runner = IdentificationRunner()
    try:
        out = identify_dataset(
            IdentifyRequest("classical", path, seed=SEED), roots, state, runner,
            timeout=300.0, error_model=error_model,
        )  # fmt: skip
    finally:
        runner.shutdown()
    assert out.success, out.message
    return out


def _held_out_error_px(cal: Calibration) -> float:
    """Largest |predicted − true| image point [px] at Θ no calibration used (15° + k·60°)."""
    g = np.linspace(240e-6, 360e-6, 3)
    gx, gy, gt = np.meshgrid(g, g - 90e-6, np.radians([15.0, 75.0, 135.0, 195.0, 255.0, 315.0]))
    x, y, theta = gx.ravel(), gy.ravel(), gt.ravel()
    ext = cal.extended()
    if ext is not None:
        w = ext.image_point(x, y, theta)
    else:
        kin = KinematicParameters(cal.gamma, cal.length, cal.tau)
        cam = CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0)
        w = robot_to_image(tool_tip_position(x, y, theta, kin), cam)
    return float(np.max(np.linalg.norm(w - _true_image(x, y, theta), axis=-1)))


def test_plain_identify_has_lambdas_sigma_exactly_as_classical_calibrate(dataset, tmp_path):
    sessions, arrays = dataset
    state = _state(tmp_path, SCALE_SIGMA)
    cal = _identify(tmp_path, sessions, state, "no-scale.csv", "plain").calibration
    assert cal.parameter_names == ("gamma", "length", "tau", "zeta", "u0", "v0", "scale")
    assert cal.sigma("scale") == pytest.approx(SCALE_SIGMA, rel=1e-9)
    assert cal.extended_model is None
    # ClassicalCalibrate's own step on the same identification gives the same covariance
    ident = identify_classical(*arrays, CAMERA.scale_m_per_px, seed=SEED)
    six = Calibration.from_identification(ident)
    same, model = classical_model_for(state, "plain", six, arrays)
    assert model is None
    np.testing.assert_allclose(cal.covariance_matrix(), same.covariance_matrix(), rtol=1e-9)
    # λ's own σ widens L's, u0's and v0's: λ is no longer taken as exact
    for name in ("length", "u0", "v0"):
        assert cal.sigma(name) > six.sigma(name), name


def test_lambdas_sigma_unknown_keeps_the_six_names_and_says_so(dataset, tmp_path):
    sessions, _ = dataset
    out = _identify(tmp_path, sessions, _state(tmp_path, None), "with-scale.csv", "plain")
    assert out.calibration.parameter_names == ("gamma", "length", "tau", "zeta", "u0", "v0")
    assert "lambda's sigma unknown" in out.message


def test_extended_identify_selects_the_extended_model_and_beats_plain_on_truth(dataset, tmp_path):
    sessions, _ = dataset
    state = _state(tmp_path, SCALE_SIGMA)
    plain = _identify(tmp_path, sessions, state, "no-scale.csv", "plain").calibration
    out = _identify(tmp_path, sessions, state, "no-scale.csv", "extended")
    cal = out.calibration
    assert "scale" in cal.parameter_names
    ext = cal.extended()
    assert ext is not None, cal.extra.get("extended_model_note")
    assert "rotary_1" in ext.terms, [r.reason for r in ext.reports]
    assert f"terms {list(ext.terms)}" in out.message
    plain_px, extended_px = _held_out_error_px(plain), _held_out_error_px(cal)
    assert extended_px < 0.5 * plain_px, (plain_px, extended_px)
    assert extended_px * CAMERA.scale_m_per_px < 0.5e-6, extended_px
    assert math.isfinite(plain_px)


def _cli(capsys, *argv: str) -> tuple[int, str, str]:
    from xyt_calibration.identify_cli import main

    code = main(list(argv))
    got = capsys.readouterr()
    return code, got.out, got.err


def test_identify_cli_selects_the_extended_model_and_beats_plain_on_truth(dataset, capsys):
    import json

    from xyt_core.identification.extended_model import ExtendedModel

    sessions, _ = dataset
    path = str(sessions / "with-scale.csv")
    code, out, err = _cli(capsys, "--method", "classical", "--dataset", path, "--json",
                          "--seed", str(SEED), "--error-model", "extended")  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    ext = ExtendedModel.from_dict(doc["extended_model"])
    assert "rotary_1" in ext.terms
    plain = Calibration(method="classical", scale=CAMERA.scale_m_per_px, **doc["values"])
    with_ext = plain.with_updates(extended_model=ext.to_dict())
    plain_px, extended_px = _held_out_error_px(plain), _held_out_error_px(with_ext)
    assert extended_px < 0.5 * plain_px, (plain_px, extended_px)
    # the table says which terms were kept and why
    code, out, _ = _cli(capsys, "--method", "classical", "--dataset", path,
                        "--error-model", "extended")  # fmt: skip
    assert code == 0
    assert "extended error model" in out and "kept     rotary_1" in out
    assert "dropped" in out or len(ext.terms) == len(ext.reports)


def test_identify_cli_refuses_the_extended_model_where_the_data_cannot_carry_it(
    dataset, capsys, tmp_path
):
    import json

    sessions, arrays = dataset
    code, _, err = _cli(capsys, "--method", "self", "--dataset", str(sessions / "with-scale.csv"),
                        "--error-model", "extended")  # fmt: skip
    assert code == 2 and "needs --method classical" in err and len(err.splitlines()) == 1
    # the paper's 5 squares: too few Θ, the plain calibration stays and the note says why
    x, y, theta, u, v = arrays
    keep = np.isin(np.round(np.degrees(theta)), np.unique(np.round(np.degrees(theta)))[:5])
    w = DatasetWriter(tmp_path / "five.csv", sequence="classical",
                      scale_m_per_px=CAMERA.scale_m_per_px, sync_each=False)  # fmt: skip
    for i in np.flatnonzero(keep):
        w.append(pose=int(i), x=x[i], y=y[i], theta=theta[i], u=u[i], v=v[i])
    w.close()
    code, out, err = _cli(capsys, "--method", "classical", "--dataset", str(tmp_path / "five.csv"),
                          "--json", "--error-model", "extended")  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    assert "extended_model" not in doc
    assert "5 distinct Theta values" in doc["extended_model_note"]


# -- model error (lack of fit) -----------------------------------------------------------------


def _model_image(cal: Calibration, x, y, theta) -> np.ndarray:
    ext = cal.extended()
    if ext is not None:
        return ext.image_point(x, y, theta)
    kin = KinematicParameters(cal.gamma, cal.length, cal.tau)
    cam = CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0)
    return robot_to_image(tool_tip_position(x, y, theta, kin), cam)


def test_model_error_px_is_what_the_noise_does_not_explain():
    # 0.3 px radial RMS of 100 measurements, 6 parameters: per axis 0.3² / 2 · 200 / 194
    var = 0.3**2 / 2 * 200 / 194
    assert model_error_px(0.3, 100, 6, 0.1, 0.05) == pytest.approx(
        math.sqrt(var - 0.1**2 - 0.05**2), rel=1e-12
    )
    assert model_error_px(0.1, 100, 6, 0.1, 0.05) == 0.0  # the noise explains it all
    assert math.isnan(model_error_px(0.3, 100, 6, math.nan))  # centroid σ unknown
    assert math.isnan(model_error_px(0.3, 3, 6, 0.1))  # no degrees of freedom
    assert model_error_of(Calibration(method="none")) == 0.0


@pytest.mark.parametrize("error_model", ["plain", "extended"])
def test_model_error_matches_the_models_true_error_and_widens_the_prediction(
    dataset, tmp_path, error_model
):
    sessions, arrays = dataset
    x, y, theta = arrays[:3]
    state = _state(tmp_path, SCALE_SIGMA)
    ident = identify_classical(*arrays, CAMERA.scale_m_per_px, seed=SEED)
    six = Calibration.from_identification(ident)
    lin, rot = ERRORS.budget.linear, ERRORS.budget.rotary
    rep = Repeatability(lin.repeatability_m, rot.repeatability_rad)
    cal, _ = classical_model_for(state, error_model, six, arrays, CENTROID_SIGMA_PX, rep)
    lack = cal.extra[MODEL_ERROR_KEY]
    # truth: the model's error against the simulator's noise-free image at the same joints
    true = math.sqrt(
        float(np.mean((_model_image(cal, x, y, theta) - _true_image(x, y, theta)) ** 2))
    )
    if error_model == "plain":  # the run-out the plain model lacks: about 0.5 px per axis
        assert true > 0.3 and lack == pytest.approx(true, rel=0.15), (lack, true)
    else:  # the extended model leaves about the noise: its model error is a small part
        assert true < 0.05 and lack < 0.06, (lack, true)
    pred = predict_tool_tip(cal, 300e-6, 210e-6, 0.3, rep)
    assert pred.image_covariance[0, 0] >= lack**2 and pred.image_covariance[1, 1] >= lack**2
    assert pred.robot_covariance[0, 0] >= (lack * cal.scale) ** 2


def test_identify_takes_the_model_error_from_the_datasets_centroid_sigma(dataset, tmp_path):
    sessions, _ = dataset
    state = _state(tmp_path, SCALE_SIGMA)
    known = _identify(tmp_path, sessions, state, "with-noise.csv", "plain").calibration
    assert known.extra["centroid_sigma_px"] == pytest.approx(CENTROID_SIGMA_PX)
    assert known.extra[MODEL_ERROR_KEY] > 0.3  # the plain model's run-out (test above)
    unknown = _identify(tmp_path, sessions, state, "with-scale.csv", "plain").calibration
    assert MODEL_ERROR_KEY not in unknown.extra  # an older dataset: no centroid σ, no term

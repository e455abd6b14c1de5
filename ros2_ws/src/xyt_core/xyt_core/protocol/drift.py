"""Drift of the calibration: a re-anchor estimator, its design, and a drift model (no ROS).

What drift moves (xyt_sim's thermal terms): the tool relative to the rotary axis (holder
expansion and bending: a 2-D offset d of the tool vector in the table frame, i.e. L and
τ) and the camera relative to the stage (the image of the robot origin, w0 = (u0, v0)).
The state is δ = (d_x, d_y [m], δu0, δv0 [px]) against the active calibration
(``DRIFT_COMPONENTS``). At joints q the image point moves by

    δw = R Rot(Θ − γ) d / λ + δw0     (eqs. 1 and 8: the table frame is at Θ − γ),

linear in δ, so a few measured centroids at known joints (classical-like measurements, or
self-calibration-like poses servoed to a fixed image point: their recorded joints and
centroids are the same equations) give δ by weighted least squares, with covariance from
the measurement noise (centroid σ, positioning repeatability through J_q). Poses at Θ
equally spaced over the circle decouple d from δw0 (Σ Rot(Θ_k) = 0), each with covariance
σ²/K; ``design_reanchor`` finds the fewest poses whose predicted tool tip σ is at most the
target (0.1 µm), with their bench seconds (``bench_time.BenchTiming``).

``DriftModel`` keeps every re-anchor's δ with its time and temperature and predicts δ at a
time (and temperature: the adaptive model of Tan, Clévy, Chaillet 2015) by weighted least
squares per component: a constant with one observation; with more, a slope in
temperature when every observation has one (else in time); with four or more and
temperatures, both.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xyt_core.design.bench_time import BenchTiming
from xyt_core.model.kinematics import (
    ArrayLike,
    CameraParameters,
    KinematicParameters,
    image_rotation,
    joints_for_image_point,
    robot_to_image,
    tool_tip_joint_jacobian,
    tool_tip_position,
)
from xyt_core.model.paper import IMAGE_CENTRE_PX
from xyt_core.protocol.synthetic import NoiseModel

__all__ = [
    "DRIFT_COMPONENTS",
    "DRIFT_MODEL_VERSION",
    "DriftError",
    "DriftFit",
    "DriftModel",
    "DriftObservation",
    "ReanchorDesign",
    "ReanchorResult",
    "REANCHOR_NOISE",
    "TEMPERATURE_MIN_CHANGE_K",
    "apply_offset",
    "design_reanchor",
    "estimate_reanchor",
    "length_and_sigma",
    "measurement_covariance_px2",
    "sequence_observation",
    "shift_covariance_px2",
]

DRIFT_COMPONENTS = ("tool_x_m", "tool_y_m", "u0_px", "v0_px")
DRIFT_MODEL_VERSION = "xyt_drift_model/1"
#: Noise of a re-anchor measurement on the bench: the stage's repeatability (0.1 µm, 2 µrad)
#: and a 0.1 px centroid (a bench camera).
REANCHOR_NOISE = NoiseModel(
    joint_sigma_m=0.1e-6, theta_sigma_rad=2e-6, centroid_sigma_px=0.1, servo_tolerance_px=0.0
)


#: smallest temperature change [K] since the calibration that the model regresses on
TEMPERATURE_MIN_CHANGE_K = 0.05
#: variance [px²] of δu0, δv0 in an observation that cannot see them (measurements at one
#: Θ: the tool and the image offsets are inseparable there): uninformative in the fit
UNOBSERVED_PX2 = 1.0e4


class DriftError(ValueError):
    """Unusable re-anchor data or drift history; the message says what."""


def _base(base: Mapping[str, float]) -> tuple[KinematicParameters, CameraParameters]:
    try:
        kin = KinematicParameters(float(base["gamma"]), float(base["length"]), float(base["tau"]))
        cam = CameraParameters(
            float(base["scale"]), float(base["zeta"]), float(base["u0"]), float(base["v0"])
        )
    except KeyError as exc:
        raise DriftError(f"the calibration lacks {exc.args[0]} (needs gamma..v0)") from None
    values = [kin.gamma, kin.length, kin.tau, cam.scale, cam.zeta, cam.u0, cam.v0]
    if not all(math.isfinite(v) for v in values):
        raise DriftError("the active calibration must have all seven parameters (a classical one)")
    return kin, cam


def _design_matrix(
    theta: np.ndarray, kin: KinematicParameters, cam: CameraParameters
) -> np.ndarray:
    """∂w/∂δ, (N, 2, 4)."""
    rot = image_rotation(float(cam.zeta)) / float(cam.scale)
    a = np.asarray(theta, float) - float(kin.gamma)
    c, s = np.cos(a), np.sin(a)
    table = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (N, 2, 2)
    jac = np.zeros((a.size, 2, 4))
    jac[:, :, :2] = np.einsum("ij,njk->nik", rot, table)
    jac[:, 0, 2] = 1.0
    jac[:, 1, 3] = 1.0
    return jac


def _measurement_cov(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    kin: KinematicParameters,
    cam: CameraParameters,
    noise: NoiseModel,
    frames: int,
) -> np.ndarray:
    jq = tool_tip_joint_jacobian(x, y, theta, kin)
    sq = np.diag([noise.joint_sigma_m**2, noise.joint_sigma_m**2, noise.theta_sigma_rad**2])
    rot = image_rotation(float(cam.zeta))
    cov = rot @ (jq @ sq @ np.swapaxes(jq, -1, -2)) @ rot.T / float(cam.scale) ** 2
    return cov + (noise.centroid_sigma_px**2 / frames) * np.eye(2)


def _information(jac: np.ndarray, cov: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    inv = np.linalg.inv(cov)
    return np.einsum("nki,nkl,nlj->ij", jac, inv, jac), inv


@dataclass(frozen=True)
class ReanchorResult:
    """A re-anchor against the active calibration.

    offset: δ = (d_x, d_y [m] tool offset in the table frame, δu0, δv0 [px]);
    covariance: 4×4 of δ; tool_drift_m / tool_drift_sigma_m: |d| and its σ;
    image_drift_px / sigma: |δw0|; tip_shift_m: the image-frame shift of the tool tip at
    the reference Θ in metres (|R Rot d/λ + δw0| λ) with its σ; parameters: the active
    calibration with L, τ, u0, v0 re-anchored; residual_rms_px after the re-anchor.
    """

    offset: np.ndarray
    covariance: np.ndarray
    tool_drift_m: float
    tool_drift_sigma_m: float
    image_drift_px: float
    image_drift_sigma_px: float
    tip_shift_m: float
    tip_shift_sigma_m: float
    delta_length_m: float
    delta_tau_rad: float
    parameters: dict[str, float]
    residual_rms_px: float
    n_poses: int

    def tip_covariance_px2(self, theta: float, base: Mapping[str, float]) -> np.ndarray:
        """Covariance (2×2, px²) of the image point shift at Θ from the re-anchor's δ."""
        return shift_covariance_px2(self.covariance, theta, base)


def shift_covariance_px2(
    covariance: ArrayLike, theta: float, base: Mapping[str, float]
) -> np.ndarray:
    """Covariance (2×2, px²) of the image point shift δw = R Rot(Θ − γ) d / λ + δw0 at Θ
    from a 4×4 covariance of δ (DRIFT_COMPONENTS); `base`: the calibration's parameters."""
    kin, cam = _base(base)
    j = _design_matrix(np.array([theta]), kin, cam)[0]
    return j @ np.asarray(covariance, float) @ j.T


def measurement_covariance_px2(
    x: float,
    y: float,
    theta: float,
    base: Mapping[str, float],
    noise: NoiseModel = REANCHOR_NOISE,
    frames: int = 1,
) -> np.ndarray:
    """Covariance (2×2, px²) of one measured centroid of the tool tip at joints (x, y, Θ)
    under `noise` (the model a re-anchor weighs its poses with): the positioning
    repeatability through J_q (eq. 1) into the image (eq. 8) plus the centroid's σ² / frames."""
    kin, cam = _base(base)
    cov = _measurement_cov(
        np.atleast_1d(float(x)), np.atleast_1d(float(y)), np.atleast_1d(float(theta)),
        kin, cam, noise, frames,
    )  # fmt: skip
    return np.asarray(cov).reshape(-1, 2, 2)[0]


def length_and_sigma(vector: ArrayLike, covariance: ArrayLike) -> tuple[float, float]:
    """|v| of a 2-vector and its σ along v (along x when v = 0), from v's 2×2 covariance."""
    v = np.asarray(vector, dtype=float)
    length = float(np.hypot(*v))
    unit = v / length if length > 0 else np.array([1.0, 0.0])
    return length, float(math.sqrt(unit @ np.asarray(covariance, dtype=float) @ unit))


def apply_offset(base: Mapping[str, float], offset: Sequence[float]) -> dict[str, float]:
    """The calibration's seven parameters with a drift δ applied (L, τ from the tool vector
    L (cos τ, sin τ) + d; u0, v0 + δw0)."""
    out = {k: float(v) for k, v in base.items()}
    d = np.asarray(offset, float)
    tool = out["length"] * np.array([math.cos(out["tau"]), math.sin(out["tau"])]) + d[:2]
    out["length"] = float(math.hypot(tool[0], tool[1]))
    out["tau"] = float(math.atan2(tool[1], tool[0]) % (2 * math.pi))
    out["u0"] += float(d[2])
    out["v0"] += float(d[3])
    return out


def estimate_reanchor(
    x: ArrayLike,
    y: ArrayLike,
    theta: ArrayLike,
    u: ArrayLike,
    v: ArrayLike,
    base: Mapping[str, float],
    *,
    predicted_px: np.ndarray | None = None,
    noise: NoiseModel = REANCHOR_NOISE,
    frames: int = 1,
    reference_theta: float = 0.0,
) -> ReanchorResult:
    """Re-estimate the drift δ from measured centroids u, v [px] at joints x, y [m], Θ [rad].

    base: the active calibration's seven parameters (gamma, length, tau, scale, zeta, u0,
    v0); predicted_px: the active model's image points at these joints (default: the plain
    model of `base`; pass an extended model's ``image_point`` for an extended calibration).
    Needs Θ at ≥ 2 values at least 30° apart (else d and δw0 are inseparable).
    """
    kin, cam = _base(base)
    x, y, theta, u, v = (np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta, u, v))
    n = x.size
    if any(a.size != n for a in (y, theta, u, v)) or n < 2:
        raise DriftError(f"re-anchor needs >= 2 poses with x, y, theta, u, v each, got {n}")
    if not all(np.all(np.isfinite(a)) for a in (x, y, theta, u, v)):
        raise DriftError("re-anchor data hold non-finite values")
    spread = np.abs(np.angle(np.exp(1j * (theta[:, None] - theta[None, :])))).max()
    if spread < math.radians(30.0):
        raise DriftError(
            f"re-anchor poses span only {math.degrees(spread):.3g} deg of Theta: the tool "
            "offset and the image offset cannot be separated; spread the poses over the circle"
        )
    if predicted_px is None:
        predicted_px = robot_to_image(tool_tip_position(x, y, theta, kin), cam)
    r = np.stack([u, v], -1) - np.asarray(predicted_px, float)
    jac = _design_matrix(theta, kin, cam)
    cov_m = _measurement_cov(x, y, theta, kin, cam, noise, frames)
    info, inv = _information(jac, cov_m)
    cov = np.linalg.inv(info)
    delta = cov @ np.einsum("nki,nkl,nl->i", jac, inv, r)
    after = r - jac @ delta
    lam = float(cam.scale)
    tool, tool_sigma = length_and_sigma(delta[:2], cov[:2, :2])
    w0, w0_sigma = length_and_sigma(delta[2:], cov[2:, 2:])
    j_ref = _design_matrix(np.array([reference_theta]), kin, cam)[0]
    shift = j_ref @ delta
    s_unit = shift / max(float(np.hypot(*shift)), 1e-300)
    shift_var = float(s_unit @ j_ref @ cov @ j_ref.T @ s_unit)
    params = apply_offset({**base}, delta)
    return ReanchorResult(
        offset=delta,
        covariance=cov,
        tool_drift_m=tool,
        tool_drift_sigma_m=tool_sigma,
        image_drift_px=w0,
        image_drift_sigma_px=w0_sigma,
        tip_shift_m=float(np.hypot(*shift)) * lam,
        tip_shift_sigma_m=math.sqrt(shift_var) * lam,
        delta_length_m=params["length"] - float(base["length"]),
        delta_tau_rad=float(np.angle(np.exp(1j * (params["tau"] - float(base["tau"]))))),
        parameters=params,
        residual_rms_px=float(np.sqrt((after**2).sum() / n)),
        n_poses=n,
    )


def sequence_observation(
    errors_px: ArrayLike,
    theta: float,
    base: Mapping[str, float],
    applied: ArrayLike | None,
    t_s: float,
    temperature_k: float = math.nan,
) -> DriftObservation:
    """A drift observation from a sequence's measured image errors (attained − commanded
    [px], (N, 2)) at one Θ, measured through the calibration `base` with the drift estimate
    `applied` (4,; None: none) already applied (drift observations from sequences).

    At one Θ a tool offset and an image offset move the image point alike; the mean error
    ē is read as the tool tip's offset: d = (R Rot(Θ − γ) / λ)⁻¹ ē (eqs. 1, 8: the robot
    frame offset λ Rᵀ ē in the table frame), covariance from the errors' scatter over √N;
    δu0, δv0 keep the applied values with variance UNOBSERVED_PX2 (they are not observed).
    """
    kin, cam = _base(base)
    e = np.asarray(errors_px, float).reshape(-1, 2)
    if e.shape[0] < 2 or not np.all(np.isfinite(e)):
        raise DriftError(f"a sequence's drift observation needs >= 2 finite errors, got {len(e)}")
    if not math.isfinite(theta):
        raise DriftError("a sequence's drift observation needs a finite Theta")
    a_inv = np.linalg.inv(_design_matrix(np.array([theta]), kin, cam)[0][:, :2])
    d = a_inv @ e.mean(axis=0)
    cov_d = a_inv @ (np.cov(e.T) / e.shape[0]) @ a_inv.T
    prior = np.zeros(4) if applied is None else np.asarray(applied, float).reshape(4)
    cov = np.zeros((4, 4))
    cov[:2, :2] = 0.5 * (cov_d + cov_d.T)
    cov[2, 2] = cov[3, 3] = UNOBSERVED_PX2
    offset = (prior[0] + d[0], prior[1] + d[1], prior[2], prior[3])
    return DriftObservation(
        float(t_s), tuple(float(v) for v in offset),
        tuple(tuple(float(v) for v in row) for row in cov), float(temperature_k), "sequence",
    )  # fmt: skip


@dataclass(frozen=True)
class ReanchorDesign:
    """Poses of a re-anchor (joints x, y [m], Θ [rad]) servoed to target_px, with the
    predicted σ [m] (largest per-axis σ of the tool tip over Θ in the robot frame) and bench s."""

    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    sigma_m: float
    bench_s: float
    target_px: tuple[float, float]
    frames: int


def _tip_sigma(cov: np.ndarray, kin: KinematicParameters, cam: CameraParameters) -> float:
    th = np.linspace(0.0, 2 * math.pi, 72, endpoint=False)
    jac = _design_matrix(th, kin, cam) * float(cam.scale)  # image shift in m
    c = jac @ cov @ np.swapaxes(jac, -1, -2)
    return float(np.sqrt(np.maximum(c[:, 0, 0], c[:, 1, 1]).max()))


def design_reanchor(
    base: Mapping[str, float],
    *,
    target_sigma_m: float = 0.1e-6,
    noise: NoiseModel = REANCHOR_NOISE,
    timing: BenchTiming | None = None,
    target_px: tuple[float, float] = IMAGE_CENTRE_PX,
    theta0: float = 0.0,
    frames: int = 1,
    max_poses: int = 36,
) -> ReanchorDesign:
    """Fewest poses K ≥ 3 (Θ = θ0 + 2πk/K, tool tip at target_px) with predicted σ ≤ target."""
    kin, cam = _base(base)
    timing = timing or BenchTiming()
    for k in range(3, max_poses + 1):
        theta = theta0 + 2 * math.pi * np.arange(k) / k
        x, y = joints_for_image_point(np.asarray(target_px, float), theta, kin, cam)
        x, y = np.atleast_1d(x), np.atleast_1d(y)
        jac = _design_matrix(theta, kin, cam)
        cov = np.linalg.inv(
            _information(jac, _measurement_cov(x, y, theta, kin, cam, noise, frames))[0]
        )
        sigma = _tip_sigma(cov, kin, cam)
        if sigma <= target_sigma_m:
            return ReanchorDesign(
                x, y, theta, sigma, timing.sequence_s(x, y, theta, frames), tuple(target_px), frames
            )
    raise DriftError(
        f"no re-anchor of <= {max_poses} poses reaches sigma {target_sigma_m * 1e6:.3g} um "
        "with this noise; average more frames or accept a larger sigma"
    )


@dataclass(frozen=True)
class DriftObservation:
    """One estimate of δ (DRIFT_COMPONENTS) at time t [s] and temperature [K] (NaN: none)."""

    t_s: float
    offset: tuple[float, float, float, float]
    covariance: tuple[tuple[float, ...], ...]
    temperature_k: float = math.nan
    source: str = "reanchor"

    def to_dict(self) -> dict[str, Any]:
        return {
            "t_s": self.t_s,
            "temperature_k": None if math.isnan(self.temperature_k) else self.temperature_k,
            "offset": dict(zip(DRIFT_COMPONENTS, self.offset, strict=True)),
            "covariance": [list(r) for r in self.covariance],
            "source": self.source,
        }


@dataclass
class DriftModel:
    """Drift history and its model: δ against time and (adaptive) temperature.

    t_ref_s, temperature_ref_k: the calibration's time and temperature (δ = 0 there by
    definition: the calibration itself counts as an observation of 0 with the
    calibration's σ, ``calibration_sigma``, in DRIFT_COMPONENTS units).
    """

    t_ref_s: float = 0.0
    temperature_ref_k: float = math.nan
    calibration_sigma: tuple[float, float, float, float] = (1e-8, 1e-8, 0.01, 0.01)
    observations: list[DriftObservation] = field(default_factory=list)
    version: str = DRIFT_MODEL_VERSION

    def add(self, obs: DriftObservation) -> None:
        if len(obs.offset) != 4 or not all(math.isfinite(v) for v in obs.offset):
            raise DriftError("a drift observation needs 4 finite offsets")
        self.observations.append(obs)

    def add_reanchor(
        self, result: ReanchorResult, t_s: float, temperature_k: float = math.nan
    ) -> None:
        """Record a re-anchor made against the *calibration* (not a re-anchored one)."""
        self.add(
            DriftObservation(
                float(t_s),
                tuple(float(v) for v in result.offset),
                tuple(tuple(float(v) for v in r) for r in result.covariance),
                float(temperature_k),
            )
        )

    def _regressors(self) -> list[str]:
        n = len(self.observations)
        temps = n > 0 and all(math.isfinite(o.temperature_k) for o in self.observations)
        temps = temps and math.isfinite(self.temperature_ref_k)
        # a temperature that has not changed since the calibration cannot carry a slope
        temps = (
            temps
            and max(abs(o.temperature_k - self.temperature_ref_k) for o in self.observations)
            >= TEMPERATURE_MIN_CHANGE_K
        )
        if n == 0:
            return []
        if n < 3:
            return ["temperature"] if temps else ["time"]
        return ["temperature", "time"] if temps else ["time"]

    def _row(self, t_s: float, temperature_k: float, regs: list[str]) -> np.ndarray:
        return _regressor_row(self.t_ref_s, self.temperature_ref_k, t_s, temperature_k, regs)

    def fit(self) -> DriftFit:
        """The weighted least-squares fit of δ per component on the regressors (time, and
        temperature when it changed): what `predict` evaluates, independent of t and T."""
        regs = self._regressors()
        p = len(regs)
        beta, cov = np.zeros((4, p)), np.zeros((4, p, p))
        if regs:
            rows = np.stack([self._row(o.t_s, o.temperature_k, regs) for o in self.observations])
            for c in range(4):
                y = np.array([o.offset[c] for o in self.observations])
                w = 1.0 / np.array([o.covariance[c][c] for o in self.observations])
                info = (rows * w[:, None]).T @ rows
                try:
                    cov[c] = np.linalg.inv(info)
                except np.linalg.LinAlgError:
                    cov[c] = np.linalg.pinv(info)
                beta[c] = cov[c] @ (rows * w[:, None]).T @ y
        return DriftFit(
            self.t_ref_s, self.temperature_ref_k, tuple(self.calibration_sigma), tuple(regs),
            beta, cov, len(self.observations),
        )  # fmt: skip

    def predict(self, t_s: float, temperature_k: float = math.nan) -> tuple[np.ndarray, np.ndarray]:
        """Predicted δ (4,) and its covariance (4, 4, diagonal per component) at t and T.

        The model passes through δ = 0 at the calibration (no intercept), so one
        re-anchor already gives a slope; the calibration's own σ weighs that point."""
        return self.fit().predict(t_s, temperature_k)

    def to_dict(self) -> dict[str, Any]:
        return {
            "version": self.version,
            "components": list(DRIFT_COMPONENTS),
            "t_ref_s": self.t_ref_s,
            "temperature_ref_k": None
            if math.isnan(self.temperature_ref_k)
            else self.temperature_ref_k,
            "calibration_sigma": list(self.calibration_sigma),
            "regressors": self._regressors(),
            "observations": [o.to_dict() for o in self.observations],
        }

    @staticmethod
    def from_dict(doc: Any) -> DriftModel:
        if not isinstance(doc, Mapping) or doc.get("version") != DRIFT_MODEL_VERSION:
            raise DriftError(f"drift_model must be a mapping with version {DRIFT_MODEL_VERSION!r}")
        try:
            t_ref = float(doc.get("t_ref_s", 0.0))
            temp = doc.get("temperature_ref_k")
            model = DriftModel(
                t_ref,
                math.nan if temp is None else float(temp),
                tuple(float(v) for v in doc.get("calibration_sigma", (1e-8, 1e-8, 0.01, 0.01))),
            )
            for o in doc.get("observations") or []:
                t = o.get("temperature_k")
                model.add(
                    DriftObservation(
                        float(o["t_s"]),
                        tuple(float(o["offset"][k]) for k in DRIFT_COMPONENTS),
                        tuple(tuple(float(v) for v in r) for r in o["covariance"]),
                        math.nan if t is None else float(t),
                        str(o.get("source", "reanchor")),
                    )
                )
        except DriftError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            raise DriftError(f"drift_model is malformed ({type(exc).__name__})") from None
        return model


def _regressor_row(
    t_ref_s: float, temperature_ref_k: float, t_s: float, temperature_k: float, regs: Any
) -> np.ndarray:
    row = []
    for r in regs:
        if r == "time":
            row.append((t_s - t_ref_s) / 3600.0)
        else:
            if not math.isfinite(temperature_k):
                raise DriftError("the drift model uses temperature: give the temperature")
            row.append(temperature_k - temperature_ref_k)
    return np.array(row)


@dataclass(frozen=True)
class DriftFit:
    """A fitted `DriftModel` (``DriftModel.fit``): per component c, δ_c = g(t, T)·β_c with
    covariance g Σ_c gᵀ + σ_cal,c² (g: the regressor row); evaluating it is cheap."""

    t_ref_s: float
    temperature_ref_k: float
    calibration_sigma: tuple[float, ...]
    regressors: tuple[str, ...]
    beta: np.ndarray  # (4, p)
    covariance: np.ndarray  # (4, p, p)
    observations: int

    def predict(self, t_s: float, temperature_k: float = math.nan) -> tuple[np.ndarray, np.ndarray]:
        """δ (4,) and its covariance (4, 4) at t [s] and T [K] (DriftError: T needed)."""
        if not self.regressors:
            return np.zeros(4), np.diag(np.square(self.calibration_sigma))
        g = _regressor_row(
            self.t_ref_s, self.temperature_ref_k, t_s, temperature_k, self.regressors
        )
        mean, var = np.zeros(4), np.zeros(4)
        for c in range(4):
            mean[c] = float(g @ self.beta[c])
            var[c] = float(g @ self.covariance[c] @ g) + self.calibration_sigma[c] ** 2
        return mean, np.diag(var)

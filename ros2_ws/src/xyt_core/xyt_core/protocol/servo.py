"""Image-based visual servo for self-calibration (paper II-B, step 2).

Drives the tool tip to a fixed image point by moving the X and Y joints at a
fixed Theta. The image Jacobian follows from eq. 8 and the chain of §II-A:

    dw = (1/lambda) R dp,   dp = [[1, sin(gamma)], [0, cos(gamma)]] d(X, Y),

which does not depend on Theta, so one Jacobian serves every pose. When lambda
and zeta are unknown the Jacobian is estimated on line: two probe moves (one per
axis) give a first estimate, Broyden rank-one updates refine it after every step.

Pure logic, no ROS: the node feeds the controller one centroid (taken after
the stages settled) and the joints it was taken at, and moves to the target the
controller returns until it reports convergence or raises `ServoFailed`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import ClassVar

import numpy as np

from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    image_rotation,
    joints_for_image_point,
    tool_tip_joint_jacobian,
)

__all__ = [
    "CircleFit",
    "CirclePredictor",
    "PosePredictor",
    "ServoConfig",
    "ServoController",
    "ServoFailed",
    "ServoPhase",
    "ServoStep",
    "correct_servo_residuals",
    "image_jacobian",
    "jacobian_from_text",
    "jacobian_to_text",
    "servoed_joints",
]

#: dataset / session metadata keys of the self-calibration's servo
TARGET_U_KEY = "target_u_px"
TARGET_V_KEY = "target_v_px"
JACOBIAN_KEY = "servo_jacobian_px_per_m"


class ServoFailed(RuntimeError):
    """The servo could not bring the tool tip to the target; `reason` says why."""

    def __init__(self, reason: str, iterations: int, error_px: float) -> None:
        super().__init__(reason)
        self.reason = reason
        self.iterations = iterations
        self.error_px = error_px


class ServoPhase(StrEnum):
    """What the controller is doing with the move it returns."""

    PROBE_X = "probe_x"
    PROBE_Y = "probe_y"
    SERVO = "servo"
    CONVERGED = "converged"


@dataclass(frozen=True)
class ServoConfig:
    """Tuning of the visual servo (SI units; pixels for image errors)."""

    tolerance_px: float = 0.3  # converged when |w - w*| <= tolerance
    gain: float = 1.0  # step damping, fraction of the Newton step taken (0, 1]
    max_step_m: float = 100e-6  # largest joint step per iteration (per axis vector norm)
    min_step_m: float = 20e-9  # steps shorter than this are not commanded (stage resolution)
    max_iterations: int = 25  # measurements per pose before giving up
    probe_step_m: float = 20e-6  # probe move per axis when the Jacobian is unknown
    divergence_ratio: float = 2.0  # error above ratio x best error ...
    divergence_patience: int = 3  # ... for this many consecutive steps = diverging
    min_probe_response_px: float = 2.0  # a probe must move the sphere at least this much
    # one-step servo (PosePredictor): a frame this close to the target is kept as it is
    # (its residual is corrected before identification); farther, one Newton move more
    accept_px: float = 1.0

    def __post_init__(self) -> None:
        checks = {
            "tolerance_px": self.tolerance_px > 0,
            "gain": 0 < self.gain <= 1,
            "max_step_m": self.max_step_m > 0,
            "min_step_m": 0 <= self.min_step_m < self.max_step_m,
            "max_iterations": self.max_iterations >= 1,
            "probe_step_m": 0 < self.probe_step_m <= self.max_step_m,
            "divergence_ratio": self.divergence_ratio > 1,
            "divergence_patience": self.divergence_patience >= 1,
            "min_probe_response_px": self.min_probe_response_px > 0,
            "accept_px": self.accept_px > 0,
        }
        for name, ok in checks.items():
            if not ok:
                raise ValueError(f"ServoConfig.{name} = {getattr(self, name)!r} is out of range")


def image_jacobian(scale: float, zeta: float, gamma: float = 0.0) -> np.ndarray:
    """Image Jacobian d(u, v)/d(X, Y) in px/m: (1/lambda) R [[1, sin g], [0, cos g]] (eq. 8)."""
    if not (scale > 0 and math.isfinite(scale)):
        raise ValueError(f"scale (lambda) must be a positive number of m/px, got {scale!r}")
    # d(x_R, y_R)/d(X, Y) does not depend on Theta, L or tau: evaluate at the origin.
    params = KinematicParameters(gamma=gamma, length=0.0, tau=0.0)
    axes = tool_tip_joint_jacobian(0.0, 0.0, 0.0, params)[:, :2]
    return image_rotation(zeta) @ axes / scale


def jacobian_to_text(jacobian: np.ndarray) -> str:
    """A 2x2 image Jacobian (px/m) as one metadata line: "j11 j12 j21 j22"."""
    jac = np.asarray(jacobian, dtype=float)
    if jac.shape != (2, 2) or not np.all(np.isfinite(jac)):
        raise ValueError(f"jacobian must be a finite 2x2 matrix, got {jacobian!r}")
    return " ".join(repr(float(v)) for v in jac.ravel())


def jacobian_from_text(text: str) -> np.ndarray:
    """The 2x2 Jacobian of `jacobian_to_text` (ValueError when it is not four numbers)."""
    try:
        values = [float(v) for v in text.split()]
    except ValueError:
        values = []
    if len(values) != 4 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"{JACOBIAN_KEY} must be four finite numbers, got {text!r}")
    jac = np.array(values).reshape(2, 2)
    _check_conditioning(jac, JACOBIAN_KEY)
    return jac


def correct_servo_residuals(
    x: np.ndarray,
    y: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    target: tuple[float, float],
    jacobian: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Joints [m] that would have put the tool tip exactly on the servo target.

    The servo stops once the centroid w_n is within its tolerance of the target w*
    (0.3 px by default, about 0.3 µm), so the recorded joints hold the tool tip at
    w_n, not at the fixed point eq. 2 assumes; the residuals are partly random and
    partly correlated with Θ (each pose is approached along the circle), which
    biases γ, L and τ. Eq. 8 is affine, so q_n + J⁻¹ (w* − w_n) is where the tip
    would have been on target: exact up to the Jacobian's error times a
    sub-tolerance residual (a 5 % error in J leaves 0.015 px of 0.3 px).
    """
    w = np.column_stack([np.asarray(u, dtype=float), np.asarray(v, dtype=float)])
    if not np.all(np.isfinite(w)):
        raise ValueError("every servoed pose needs a finite centroid (u, v) to be corrected")
    dq = np.linalg.solve(np.asarray(jacobian, dtype=float), (np.asarray(target) - w).T).T
    return np.asarray(x, dtype=float) + dq[:, 0], np.asarray(y, dtype=float) + dq[:, 1]


def servoed_joints(
    x: np.ndarray,
    y: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    metadata: Mapping[str, str],
) -> tuple[np.ndarray, np.ndarray, str]:
    """Self-calibration joints for eq. 2, servo residuals corrected when the session says how.

    `metadata` (a dataset's or a session bag's) holds the target and, when the
    servo knew it from the start, the image Jacobian. Returns (x, y, how): `how`
    says whether the residuals were corrected. The live identification and every
    offline one go through here, so they agree.
    """
    text = metadata.get(JACOBIAN_KEY, "").strip()
    if not text:
        return np.asarray(x, float), np.asarray(y, float), "none (no servo Jacobian recorded)"
    try:
        target = (float(metadata[TARGET_U_KEY]), float(metadata[TARGET_V_KEY]))
    except (KeyError, ValueError) as exc:
        raise ValueError(f"{JACOBIAN_KEY} is recorded but the servo target is not: {exc}") from exc
    xc, yc = correct_servo_residuals(x, y, u, v, target, jacobian_from_text(text))
    return xc, yc, "servo residuals corrected with the recorded image Jacobian"


@dataclass(frozen=True)
class ServoStep:
    """The controller's answer to one measurement."""

    phase: ServoPhase
    iteration: int  # measurements used so far for this pose (1 after the first)
    error_px: float  # |w - w*| of the measurement just given
    x: float  # [m] next X joint target (the current joints when converged)
    y: float  # [m] next Y joint target

    @property
    def converged(self) -> bool:
        return self.phase is ServoPhase.CONVERGED


@dataclass
class _Sample:
    w: np.ndarray
    q: np.ndarray


@dataclass
class ServoController:
    """Visual servo of one pose: `update(u, v, x, y)` -> next X, Y target or converged.

    `jacobian` (px/m, 2x2) may be given (from `image_jacobian`, or the `jacobian`
    of a previous pose's controller); when None it is estimated with two probe
    moves. The Jacobian is refined with Broyden's update after every move, and
    the refined estimate is available afterwards as `jacobian`.
    """

    target_u: float
    target_v: float
    config: ServoConfig = field(default_factory=ServoConfig)
    jacobian: np.ndarray | None = None
    broyden: bool = True

    def __post_init__(self) -> None:
        if self.jacobian is not None:
            jac = np.asarray(self.jacobian, dtype=float).copy()
            if jac.shape != (2, 2) or not np.all(np.isfinite(jac)):
                raise ValueError(f"jacobian must be a finite 2x2 matrix, got {self.jacobian!r}")
            _check_conditioning(jac, "given jacobian")
            self.jacobian = jac
        self._target = np.array([self.target_u, self.target_v], dtype=float)
        self._iterations = 0
        self._best = math.inf
        self._worse = 0
        self._previous: _Sample | None = None
        self._probe_origin: _Sample | None = None
        self._probe_x: _Sample | None = None
        self._phase = ServoPhase.SERVO if self.jacobian is not None else ServoPhase.PROBE_X
        self.history: list[tuple[float, float, float, float, float]] = []  # u, v, x, y, err

    @property
    def iterations(self) -> int:
        """Measurements used so far."""
        return self._iterations

    @property
    def phase(self) -> ServoPhase:
        return self._phase

    def update(self, u: float, v: float, x: float, y: float) -> ServoStep:
        """Take one centroid (px) measured at joints (m); return the next move or converged."""
        if not all(math.isfinite(a) for a in (u, v, x, y)):
            raise ValueError(f"non-finite servo input u={u} v={v} x={x} y={y}")
        w = np.array([u, v], dtype=float)
        q = np.array([x, y], dtype=float)
        self._iterations += 1
        error = float(np.linalg.norm(w - self._target))
        self.history.append((u, v, x, y, error))

        if error <= self.config.tolerance_px and self._phase is not ServoPhase.PROBE_Y:
            return self._finish(error, q)

        if self._phase is ServoPhase.PROBE_X:
            self._probe_origin = _Sample(w, q)
            self._phase = ServoPhase.PROBE_Y
            target = q + np.array([self.config.probe_step_m, 0.0])
            return self._answer(ServoPhase.PROBE_X, error, target)
        if self._phase is ServoPhase.PROBE_Y and self._probe_x is None:
            self._probe_x = _Sample(w, q)
            target = q + np.array([0.0, self.config.probe_step_m])
            return self._answer(ServoPhase.PROBE_Y, error, target)
        if self._phase is ServoPhase.PROBE_Y:
            self.jacobian = self._probe_estimate(_Sample(w, q))
            self._phase = ServoPhase.SERVO
            if error <= self.config.tolerance_px:
                return self._finish(error, q)
        elif self._previous is not None and self.broyden:
            self._broyden_update(self._previous, _Sample(w, q))

        self._check_progress(error)
        self._previous = _Sample(w, q)
        assert self.jacobian is not None
        step = self.config.gain * np.linalg.solve(self.jacobian, self._target - w)
        norm = float(np.linalg.norm(step))
        if norm > self.config.max_step_m:
            step *= self.config.max_step_m / norm
        elif norm < self.config.min_step_m:
            raise self._fail(
                f"servo stalled: error {error:.3f} px above tolerance "
                f"{self.config.tolerance_px} px needs a step of {norm * 1e9:.1f} nm, "
                f"below the smallest step {self.config.min_step_m * 1e9:.1f} nm",
                error,
            )
        return self._answer(ServoPhase.SERVO, error, q + step)

    # -- internals -------------------------------------------------------------------------

    def _answer(self, phase: ServoPhase, error: float, target: np.ndarray) -> ServoStep:
        if self._iterations >= self.config.max_iterations:
            raise self._fail(
                f"servo did not converge in {self.config.max_iterations} iterations: "
                f"error {error:.3f} px > tolerance {self.config.tolerance_px} px",
                error,
            )
        return ServoStep(phase, self._iterations, error, float(target[0]), float(target[1]))

    def _finish(self, error: float, q: np.ndarray) -> ServoStep:
        self._phase = ServoPhase.CONVERGED
        return ServoStep(ServoPhase.CONVERGED, self._iterations, error, float(q[0]), float(q[1]))

    def _fail(self, reason: str, error: float) -> ServoFailed:
        return ServoFailed(reason, self._iterations, error)

    def _probe_estimate(self, after_y: _Sample) -> np.ndarray:
        assert self._probe_origin is not None and self._probe_x is not None
        o, px = self._probe_origin, self._probe_x
        dq_x, dq_y = px.q - o.q, after_y.q - px.q
        dw_x, dw_y = px.w - o.w, after_y.w - px.w
        for name, dw in (("X", dw_x), ("Y", dw_y)):
            if np.linalg.norm(dw) < self.config.min_probe_response_px:
                raise self._fail(
                    f"probe move along {name} moved the sphere only "
                    f"{np.linalg.norm(dw):.2f} px (< {self.config.min_probe_response_px} px): "
                    "is the stage moving and the camera seeing the tool tip?",
                    float(np.linalg.norm(after_y.w - self._target)),
                )
        dq = np.column_stack([dq_x, dq_y])
        dw = np.column_stack([dw_x, dw_y])
        if abs(np.linalg.det(dq)) < (0.1 * self.config.probe_step_m) ** 2:
            raise self._fail(
                "probe moves were not carried out (joint readings barely changed)",
                float(np.linalg.norm(after_y.w - self._target)),
            )
        jac = dw @ np.linalg.inv(dq)
        _check_conditioning(jac, "probe-estimated jacobian", self)
        return jac

    def _broyden_update(self, before: _Sample, after: _Sample) -> None:
        assert self.jacobian is not None
        dq = after.q - before.q
        dw = after.w - before.w
        dq2 = float(dq @ dq)
        # Too small a move is dominated by centroid noise: keep the estimate.
        if dq2 < (10 * self.config.min_step_m) ** 2 or np.linalg.norm(dw) < 1.0:
            return
        candidate = self.jacobian + np.outer(dw - self.jacobian @ dq, dq) / dq2
        try:
            _check_conditioning(candidate, "Broyden update")
        except ValueError:
            return
        self.jacobian = candidate

    def _check_progress(self, error: float) -> None:
        if error < self._best:
            self._best = error
            self._worse = 0
            return
        if error > self.config.divergence_ratio * self._best:
            self._worse += 1
            if self._worse >= self.config.divergence_patience:
                raise self._fail(
                    f"servo diverging: error {error:.2f} px, best so far {self._best:.2f} px",
                    error,
                )


def _check_conditioning(
    jac: np.ndarray, what: str, controller: ServoController | None = None
) -> None:
    singular = np.linalg.svd(jac, compute_uv=False)
    if singular[-1] <= 0 or singular[0] / singular[-1] > 1e3:
        message = f"{what} is singular (singular values {singular[0]:.3g}, {singular[-1]:.3g} px/m)"
        if controller is not None:
            last = controller.history[-1][4] if controller.history else math.nan
            raise ServoFailed(message, controller.iterations, last)
        raise ValueError(message)


@dataclass
class PosePredictor:
    """Where the tool tip is on the fixed image point at Θ: a servo that arrives in one move.

    `predict(theta)` is the prior model's inverse kinematics (eqs. 1 and 8: nominal or
    last calibration) for the target, plus a correction learned from the poses done so
    far: `learn(theta, x, y)` takes the joints that had the tip on target (the
    residual-corrected joints, `correct_servo_residuals`). The error of a prior's
    inverse kinematics is, to first order in its parameter errors, a + b cos Θ + c sin Θ
    per axis (exactly so for errors in γ, L, τ and the image origin; see `correction`).
    The image Jacobian follows from the prior camera and γ (`image_jacobian`). No ROS;
    the procedure moves the stages.
    """

    params: KinematicParameters
    camera: CameraParameters
    target_u: float
    target_v: float
    learned: list[tuple[float, float, float]] = field(default_factory=list)  # theta, dx, dy

    HARMONIC_SPAN: ClassVar[float] = math.radians(60.0)
    LOCAL_POSES: ClassVar[int] = 4

    def __post_init__(self) -> None:
        if not all(math.isfinite(float(v)) for v in (self.target_u, self.target_v)):
            raise ValueError(f"target must be finite, got ({self.target_u}, {self.target_v})")

    #: the prior predicts from the first pose on (`CirclePredictor` needs poses first)
    ready: ClassVar[bool] = True

    @property
    def jacobian(self) -> np.ndarray:
        """Image Jacobian d(u, v)/d(X, Y) [px/m] of the prior (eq. 8)."""
        return image_jacobian(
            float(self.camera.scale), float(self.camera.zeta), float(self.params.gamma)
        )

    def _prior(self, theta: float) -> np.ndarray:
        x, y = joints_for_image_point(
            (self.target_u, self.target_v), float(theta), self.params, self.camera
        )
        return np.array([x, y], dtype=float)

    def correction(self, theta: float) -> np.ndarray:
        """Learned joint correction [m] at Θ (zero before the first pose).

        Once the poses span `HARMONIC_SPAN` of Θ: the least-squares a + b cos Θ + c sin Θ
        over all of them (exact for a prior with wrong γ, L, τ or image origin: the
        difference of two inverse kinematics is that harmonic). Before: a straight line
        in Θ through the last `LOCAL_POSES` (the next pose is a small step further),
        or the offset of the only one.
        """
        if not self.learned:
            return np.zeros(2)
        data = np.asarray(self.learned, dtype=float)
        t, d = data[:, 0], data[:, 1:]
        if len(data) >= 3 and np.ptp(t) >= self.HARMONIC_SPAN:
            basis = np.column_stack([np.ones_like(t), np.cos(t), np.sin(t)])
            coef, *_ = np.linalg.lstsq(basis, d, rcond=None)
            return np.array([1.0, math.cos(theta), math.sin(theta)]) @ coef
        t, d = t[-self.LOCAL_POSES :], d[-self.LOCAL_POSES :]
        if len(t) < 2 or np.ptp(t) < 1e-6:
            return d.mean(axis=0)
        slope, offset = np.polyfit(t - t[-1], d, 1)
        return offset + slope * (theta - t[-1])

    def predict(self, theta: float) -> tuple[float, float]:
        """Joints (X, Y) [m] expected to put the tool tip on the target at Θ [rad]."""
        q = self._prior(theta) + self.correction(theta)
        return float(q[0]), float(q[1])

    def learn(self, theta: float, x: float, y: float) -> None:
        """Record joints [m] that had the tool tip on the target at Θ [rad]."""
        if not all(math.isfinite(v) for v in (theta, x, y)):
            raise ValueError(f"non-finite pose theta={theta} x={x} y={y}")
        q = self._prior(theta)
        self.learned.append((float(theta), x - q[0], y - q[1]))


@dataclass(frozen=True)
class CircleFit:
    """The tool tip's circle in joint space at the servo target (eq. 1 with p = p* fixed).

    q(Θ) = c − L M⁻¹ (cos(Θ + τ − γ), sin(Θ + τ − γ)), M = [[1, sin γ], [0, cos γ]]:
    `centre` c = M⁻¹ p* [m], `length` L [m], `tau_minus_gamma` [rad], at the assumed γ.
    """

    centre: tuple[float, float]
    length: float
    tau_minus_gamma: float
    gamma: float
    poses: int

    def joints(self, theta: float) -> tuple[float, float]:
        """Joints (X, Y) [m] on the circle at Θ [rad]."""
        phi = float(theta) + self.tau_minus_gamma
        q = np.asarray(self.centre) - self.length * _shear_inverse(self.gamma) @ np.array(
            [math.cos(phi), math.sin(phi)]
        )
        return float(q[0]), float(q[1])


def _shear_inverse(gamma: float) -> np.ndarray:
    """M⁻¹ of the joints → robot frame map M = [[1, sin γ], [0, cos γ]] (eq. 1)."""
    return np.array([[1.0, -math.tan(gamma)], [0.0, 1.0 / math.cos(gamma)]])


@dataclass
class CirclePredictor:
    """The one-step servo without a prior model: the tool tip's circle fitted on line.

    With the tip on the fixed image point the joints lie on a circle (`CircleFit`), known
    from the first two servoed poses up to the γ it assumes (`gamma`: the nominal 0 unless
    told). Each `learn(theta, x, y)` (the residual-corrected joints on target) refines the
    fit: centre, L and τ − γ by linear least squares in (c, L cos(τ − γ), L sin(τ − γ)).
    Once the poses span `HARMONIC_SPAN` of Θ, `predict` takes the general
    c + B (cos Θ, sin Θ) instead, which holds for any γ (the circle at the assumed γ is one
    of its members). Before the first two poses it is not `ready`: the first pose is
    servoed from `start`, the second from the first's joints (Newton moves with the
    Jacobian known after the scale factor: `jacobian`, px/m). No ROS.
    """

    target_u: float
    target_v: float
    jacobian: np.ndarray
    start: tuple[float, float]
    gamma: float = 0.0
    learned: list[tuple[float, float, float]] = field(default_factory=list)  # theta, x, y

    HARMONIC_SPAN: ClassVar[float] = PosePredictor.HARMONIC_SPAN
    MIN_POSES: ClassVar[int] = 2

    def __post_init__(self) -> None:
        values = (self.target_u, self.target_v, *self.start, self.gamma)
        if not all(math.isfinite(float(v)) for v in values):
            raise ValueError(f"target, start and gamma must be finite, got {values}")
        jac = np.asarray(self.jacobian, dtype=float)
        if jac.shape != (2, 2) or not np.all(np.isfinite(jac)):
            raise ValueError(f"jacobian must be a finite 2x2 matrix, got {self.jacobian!r}")
        _check_conditioning(jac, "given jacobian")
        self.jacobian = jac

    @property
    def ready(self) -> bool:
        """True once the circle is fitted (`MIN_POSES` learned): a prediction then lands."""
        return len(self.learned) >= self.MIN_POSES

    def fit(self) -> CircleFit | None:
        """The circle through the learned poses (least squares), None before `MIN_POSES`."""
        if not self.ready:
            return None
        t, q = self._data()
        m_inv = _shear_inverse(self.gamma)
        # q_n = c − M⁻¹ R(Θ_n) (a, b), with (a, b) = L (cos, sin)(τ − γ): linear in c, a, b
        rows = np.zeros((2 * len(t), 4))
        for n, theta in enumerate(t):
            c, s = math.cos(theta), math.sin(theta)
            rows[2 * n : 2 * n + 2, :2] = np.eye(2)
            rows[2 * n : 2 * n + 2, 2:] = -m_inv @ np.array([[c, -s], [s, c]])
        coef, *_ = np.linalg.lstsq(rows, q.ravel(), rcond=None)
        return CircleFit(
            (float(coef[0]), float(coef[1])), float(math.hypot(coef[2], coef[3])),
            float(math.atan2(coef[3], coef[2])), float(self.gamma), len(t),
        )  # fmt: skip

    def predict(self, theta: float) -> tuple[float, float]:
        """Joints (X, Y) [m] expected to put the tool tip on the target at Θ [rad]."""
        if not self.learned:
            return float(self.start[0]), float(self.start[1])
        t, q = self._data()
        if len(t) >= 3 and np.ptp(t) >= self.HARMONIC_SPAN:
            basis = np.column_stack([np.ones_like(t), np.cos(t), np.sin(t)])
            coef, *_ = np.linalg.lstsq(basis, q, rcond=None)
            x, y = np.array([1.0, math.cos(theta), math.sin(theta)]) @ coef
            return float(x), float(y)
        fit = self.fit()
        if fit is None:  # one pose: its joints (the next is a chord away)
            return float(q[-1, 0]), float(q[-1, 1])
        return fit.joints(theta)

    def learn(self, theta: float, x: float, y: float) -> None:
        """Record joints [m] that had the tool tip on the target at Θ [rad]."""
        if not all(math.isfinite(v) for v in (theta, x, y)):
            raise ValueError(f"non-finite pose theta={theta} x={x} y={y}")
        self.learned.append((float(theta), float(x), float(y)))

    def _data(self) -> tuple[np.ndarray, np.ndarray]:
        data = np.asarray(self.learned, dtype=float)
        return data[:, 0], data[:, 1:]

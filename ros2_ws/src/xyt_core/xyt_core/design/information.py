"""Predicted covariance of the identified parameters for any poses (Fisher information).

* **Self-calibration** (§II-B, eq. 2): the residual of pose n is P(q_n) − c (robot
  frame, m), c the fixed point (a nuisance parameter), with Jacobian
  [∂P/∂(γ, L, τ), −I] and covariance J_q Σ_q J_qᵀ + λ² (σ_c²/k + tol²/4) I
  (positioning repeatability through the joint Jacobian, k centroid frames averaged,
  the servo tolerance when its residuals are not corrected).
* **Classical calibration** (§II-C, eq. 3): Jacobian ``costs.classical_jacobian`` of
  (γ, L, τ, ζ, u0, v0), λ known; image covariance σ_c²/k I + R J_q Σ_q J_qᵀ Rᵀ / λ².

The models of ``synthetic.self_calibration_crb`` / ``classical_crb``, per measurement
and whitened (L⁻¹ J with C = L Lᵀ) so that a design's information is a sum over its
points. The covariance is the inverse information (the Cramér–Rao bound), which the
least-squares identification attains. No ROS.
"""

from __future__ import annotations

import math

import numpy as np

from xyt_core.identification.costs import classical_jacobian
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    image_rotation,
    joints_for_image_point,
    tool_tip_joint_jacobian,
    tool_tip_parameter_jacobian,
)
from xyt_core.model.paper import IMAGE_CENTRE_PX
from xyt_core.protocol.synthetic import NoiseModel

__all__ = [
    "DESIGN_NOISE",
    "SIM_CAMERA_CENTROID_SIGMA_PX",
    "classical_information",
    "covariance_from_information",
    "predict_classical",
    "predict_self_calibration",
    "self_calibration_information",
]

#: Centroid σ per image axis of the simulated camera (MicroscopeRenderer defaults,
#: find_sphere, 60 frames): about 0.003 px, far below a bench camera's ~0.1 px.
SIM_CAMERA_CENTROID_SIGMA_PX = 0.003
#: Noise of the design's predictions: the simulated stage's positioning repeatability
#: (sim_model.StageNoise: 0.1 µm linear, 2 µrad rotary; the encoders do not see it, so
#: it acts as joint noise), the synthetic datasets' 0.1 px centroid noise (a bench
#: camera's order), and no servo tolerance term (the residuals are corrected,
#: servo.correct_servo_residuals).
DESIGN_NOISE = NoiseModel(
    joint_sigma_m=0.1e-6, theta_sigma_rad=2e-6, centroid_sigma_px=0.1, servo_tolerance_px=0.0
)


def _check_noise(noise: NoiseModel, frames: int) -> None:
    if frames < 1:
        raise ValueError(f"frames per measurement must be >= 1, got {frames}")
    if noise.joint_sigma_m == 0 and noise.centroid_sigma_px == 0 and noise.servo_tolerance_px == 0:
        raise ValueError("the noise model is all zero: every design would have σ = 0")


def _whitened(jac: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """L⁻¹ J with C = L Lᵀ, (N, 2, p): its Gram matrix is the Fisher information Jᵀ C⁻¹ J."""
    chol = np.linalg.cholesky(cov)
    return np.linalg.solve(chol, jac)


def _joint_cov(
    noise: NoiseModel, x: np.ndarray, y: np.ndarray, theta: np.ndarray, prior: KinematicParameters
) -> np.ndarray:
    jq = tool_tip_joint_jacobian(x, y, theta, prior)
    sq = np.diag([noise.joint_sigma_m**2, noise.joint_sigma_m**2, noise.theta_sigma_rad**2])
    return jq @ sq @ np.swapaxes(jq, -1, -2)


def self_calibration_information(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    frames: int = 1,
) -> np.ndarray:
    """Whitened Jacobians (N, 2, 5) of self-calibration poses, parameters (γ, L, τ, c_x, c_y).

    Their Gram matrices sum to the Fisher information; see the module docstring.
    """
    _check_noise(noise, frames)
    x, y, theta = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, theta)))
    lam2 = float(camera.scale) ** 2
    image_var = lam2 * (noise.centroid_sigma_px**2 / frames + noise.servo_tolerance_px**2 / 4.0)
    cov = _joint_cov(noise, x, y, theta, prior) + image_var * np.eye(2)
    jp = tool_tip_parameter_jacobian(x, y, theta, prior)
    jac = np.concatenate([jp, np.broadcast_to(-np.eye(2), jp.shape[:-1] + (2,))], axis=-1)
    return _whitened(jac, cov)


def classical_information(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    frames: int = 1,
) -> np.ndarray:
    """Whitened Jacobians (N, 2, 6) of classical measurements, parameters (γ, L, τ, ζ, u0, v0)."""
    _check_noise(noise, frames)
    x, y, theta = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (x, y, theta)))
    scale = float(camera.scale)
    rot = image_rotation(float(camera.zeta))
    cov = rot @ _joint_cov(noise, x, y, theta, prior) @ rot.T / scale**2
    cov = cov + noise.centroid_sigma_px**2 / frames * np.eye(2)
    vec = np.array(
        [prior.gamma, prior.length, prior.tau, camera.zeta, camera.u0, camera.v0], dtype=float
    )
    return _whitened(classical_jacobian(vec, x, y, theta, scale), cov)


def covariance_from_information(whitened: np.ndarray, keep: int) -> np.ndarray:
    """Covariance of the first `keep` parameters from whitened Jacobians (..., 2, p); inf
    where the information is singular (a parameter the design cannot determine)."""
    g = whitened.reshape(-1, whitened.shape[-1])
    info = g.T @ g
    norms = np.sqrt(np.diag(info))
    if np.any(norms == 0):
        return np.full((keep, keep), math.inf)
    scaled = info / np.outer(norms, norms)
    s = np.linalg.svd(scaled, compute_uv=False)
    if s[-1] <= 1e-12 * s[0]:
        cov = np.full((keep, keep), math.inf)
        return cov
    cov = np.linalg.inv(scaled) / np.outer(norms, norms)
    return cov[:keep, :keep]


def predict_self_calibration(
    thetas: np.ndarray,
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    *,
    target_px: tuple[float, float] = IMAGE_CENTRE_PX,
    frames: int = 1,
) -> np.ndarray:
    """Predicted covariance (3×3) of (γ, L, τ) for self-calibration poses at `thetas` [rad]."""
    thetas = np.asarray(thetas, dtype=float)
    x, y = joints_for_image_point(np.asarray(target_px, float), thetas, prior, camera)
    return covariance_from_information(
        self_calibration_information(x, y, thetas, prior, camera, noise, frames), 3
    )


def predict_classical(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    prior: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel = DESIGN_NOISE,
    *,
    frames: int = 1,
) -> np.ndarray:
    """Predicted covariance (6×6) of (γ, L, τ, ζ, u0, v0) for classical measurements."""
    return covariance_from_information(
        classical_information(x, y, theta, prior, camera, noise, frames), 6
    )

"""Synthetic calibration datasets with known truth, and their Cramér–Rao bounds.

Also the trajectories themselves (joint targets), so that the calibration node
plans the same paths it is tested against:

* ``self_calibration_thetas``: Θ_n of the self-calibration (paper §II-B: 72 poses at
  5° steps);
* ``classical_trajectory``: five concentric squares, 1081 measurements (paper §IV),
  Θ constant on each square and different between squares so that L and τ are
  separable from w0 (with Θ constant they are not).

Noise model (``NoiseModel``), all independent:

* joint_sigma_m, theta_sigma_rad: Gaussian encoder reading noise (reading = true + e);
* centroid_sigma_px: Gaussian noise of a measured centroid (per image axis);
* servo_tolerance_px: self-calibration only; the visual servo stops when the *measured*
  centroid is within this distance of the target, modelled as uniform in the disc.

In a self-calibration pose the true tool tip is therefore at target + d − ε (image),
d the servo error and ε the centroid noise; the recorded joints are the encoder
readings of that pose. In a classical measurement the stages sit at the planned
joints and the measured centroid is the projection of the true tool tip plus ε.

Defaults keep the 200.9 µm sphere (radius ≈ 107 px at λ = 0.9379 µm/px) inside a
1024 × 768 image with ``PAPER_CAMERA``, for both paper parameter sets (tested).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from xyt_core.identification.costs import classical_jacobian
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    image_rotation,
    image_to_robot,
    joints_for_tool_tip,
    robot_to_image,
    tool_tip_joint_jacobian,
    tool_tip_parameter_jacobian,
    tool_tip_position,
)
from xyt_core.model.paper import (
    CLASSICAL_CENTRE_M,
    CLASSICAL_MEASUREMENTS,
    CLASSICAL_SIDE_M,
    CLASSICAL_SQUARES,
    IMAGE_CENTRE_PX,
    PAPER_CAMERA,
    PAPER_CLASSICAL_KINEMATICS,
    PAPER_SELF_CALIBRATION,
    SELF_CALIBRATION_POSES,
    SELF_CALIBRATION_STEP_RAD,
)


@dataclass(frozen=True)
class NoiseModel:
    """Measurement noise of a synthetic dataset (see module docstring); SI and px."""

    joint_sigma_m: float = 50e-9
    theta_sigma_rad: float = 5e-6
    centroid_sigma_px: float = 0.1
    servo_tolerance_px: float = 0.5

    def __post_init__(self) -> None:
        for name in ("joint_sigma_m", "theta_sigma_rad", "centroid_sigma_px", "servo_tolerance_px"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"NoiseModel.{name} must be finite and >= 0, got {value}")


#: Noise of the order of the paper's bench: PI M-111 encoders (~50 nm), sub-pixel
#: centroids, a 0.5 px servo tolerance (ISO 9283 repeatability 0.5–0.8 µm).
PAPER_NOISE = NoiseModel()
NO_NOISE = NoiseModel(0.0, 0.0, 0.0, 0.0)


def self_calibration_thetas(
    poses: int = SELF_CALIBRATION_POSES,
    step: float = SELF_CALIBRATION_STEP_RAD,
    start: float = 0.0,
) -> np.ndarray:
    """Θ_n = start + n·step, n = 0..poses−1 [rad] (paper §II-B: 72 poses, 5° steps)."""
    if poses < 1:
        raise ValueError(f"poses must be >= 1, got {poses}")
    return start + step * np.arange(poses)


def classical_trajectory(
    n_measurements: int = CLASSICAL_MEASUREMENTS,
    squares: int = CLASSICAL_SQUARES,
    side: float = CLASSICAL_SIDE_M,
    centre: tuple[float, float] = CLASSICAL_CENTRE_M,
    theta_values: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint targets (x, y, theta) of the classical calibration: concentric squares.

    Square k (k = 0..squares−1) has side side·(squares − k)/squares, is centred on
    ``centre`` (joint space, m), starts at its (−, −) corner and runs +X, +Y, −X, −Y,
    with its share of the measurements evenly spaced along the perimeter. Θ is
    theta_values[k] on square k; default k·2π/squares (the tool tip offsets at
    different Θ make L and τ identifiable).
    """
    if squares < 1 or n_measurements < squares:
        raise ValueError(
            f"need squares >= 1 and n_measurements >= squares, got {squares}, {n_measurements}"
        )
    if theta_values is None:
        theta_values = 2.0 * np.pi * np.arange(squares) / squares
    theta_values = np.asarray(theta_values, dtype=float)
    if theta_values.shape != (squares,):
        raise ValueError(f"theta_values must have {squares} values, got {theta_values.shape}")
    counts = np.full(squares, n_measurements // squares)
    counts[: n_measurements % squares] += 1
    xs, ys, ts = [], [], []
    for k in range(squares):
        s = side * (squares - k) / squares
        t = 4.0 * np.arange(counts[k]) / counts[k]  # perimeter position in sides, [0, 4)
        edge = np.floor(t).astype(int)
        f = t - edge
        # corners (−,−) → (+,−) → (+,+) → (−,+) → back
        corner = np.array([[-0.5, -0.5], [0.5, -0.5], [0.5, 0.5], [-0.5, 0.5], [-0.5, -0.5]])
        a = corner[edge] + (corner[edge + 1] - corner[edge]) * f[:, None]
        xs.append(centre[0] + s * a[:, 0])
        ys.append(centre[1] + s * a[:, 1])
        ts.append(np.full(counts[k], theta_values[k]))
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(ts)


@dataclass(frozen=True)
class SyntheticDataset:
    """A simulated calibration sequence with its truth.

    x, y, theta: joint readings [m, rad]; u, v: measured centroids [px];
    servo_error: distance of the measured centroid to the servo target [px] (self;
    NaN for classical); true_*: the true joints; params, camera, noise: the truth
    used; target_px: the self-calibration fixed point in the image (None for classical).
    """

    sequence: str
    x: np.ndarray
    y: np.ndarray
    theta: np.ndarray
    u: np.ndarray
    v: np.ndarray
    servo_error: np.ndarray
    true_x: np.ndarray
    true_y: np.ndarray
    true_theta: np.ndarray
    params: KinematicParameters
    camera: CameraParameters
    noise: NoiseModel
    target_px: tuple[float, float] | None = None
    true_u: np.ndarray = field(default_factory=lambda: np.empty(0))
    true_v: np.ndarray = field(default_factory=lambda: np.empty(0))

    def __len__(self) -> int:
        return int(self.x.size)

    @property
    def fixed_point_m(self) -> np.ndarray | None:
        """Self-calibration fixed point in the robot frame [m] (None for classical)."""
        if self.target_px is None:
            return None
        return image_to_robot(np.asarray(self.target_px), self.camera)

    def crb_covariance(self) -> np.ndarray:
        """Cramér–Rao covariance of the identified parameters for this design and noise."""
        if self.sequence == "self":
            return self_calibration_crb(
                self.params, self.camera, self.noise, self.true_x, self.true_y, self.true_theta
            )
        return classical_crb(
            self.params, self.camera, self.noise, self.true_x, self.true_y, self.true_theta
        )

    def write_csv(self, path: str | Path, **metadata: str) -> Path:
        """Write as a dataset CSV (xyt_core.records.dataset format); returns the path."""
        from xyt_core.records.dataset import DatasetWriter

        with DatasetWriter(
            path,
            sequence=self.sequence,
            scale_m_per_px=float(self.camera.scale),
            metadata={"synthetic": "true", **metadata},
            sync_each=False,  # written at once: one fsync at close
        ) as writer:
            for n in range(len(self)):
                writer.append(
                    pose=n,
                    x=float(self.x[n]),
                    y=float(self.y[n]),
                    theta=float(self.theta[n]),
                    u=float(self.u[n]),
                    v=float(self.v[n]),
                    servo_error=float(self.servo_error[n]),
                    stamp=float(n),
                )
        return Path(path)


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    return seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)


def _uniform_disc(rng: np.random.Generator, radius: float, n: int) -> np.ndarray:
    r = radius * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(0.0, 2.0 * np.pi, size=n)
    return np.stack([r * np.cos(a), r * np.sin(a)], axis=-1)


def self_calibration_dataset(
    params: KinematicParameters = PAPER_SELF_CALIBRATION,
    camera: CameraParameters = PAPER_CAMERA,
    noise: NoiseModel = PAPER_NOISE,
    *,
    thetas: np.ndarray | None = None,
    target_px: tuple[float, float] = IMAGE_CENTRE_PX,
    seed: int | np.random.Generator | None = 0,
) -> SyntheticDataset:
    """Self-calibration poses (§II-B): tool tip servoed to target_px at each Θ_n (72 × 5°)."""
    rng = _rng(seed)
    theta_true = self_calibration_thetas() if thetas is None else np.asarray(thetas, dtype=float)
    n = theta_true.size
    servo = _uniform_disc(rng, noise.servo_tolerance_px, n)
    centroid_noise = rng.normal(0.0, noise.centroid_sigma_px, size=(n, 2))
    target = np.asarray(target_px, dtype=float)
    measured = target + servo
    true_w = measured - centroid_noise
    x_true, y_true = joints_for_tool_tip(image_to_robot(true_w, camera), theta_true, params)
    return SyntheticDataset(
        sequence="self",
        x=x_true + rng.normal(0.0, noise.joint_sigma_m, size=n),
        y=y_true + rng.normal(0.0, noise.joint_sigma_m, size=n),
        theta=theta_true + rng.normal(0.0, noise.theta_sigma_rad, size=n),
        u=measured[:, 0],
        v=measured[:, 1],
        servo_error=np.hypot(servo[:, 0], servo[:, 1]),
        true_x=np.asarray(x_true),
        true_y=np.asarray(y_true),
        true_theta=theta_true,
        params=params,
        camera=camera,
        noise=noise,
        target_px=(float(target[0]), float(target[1])),
        true_u=true_w[:, 0],
        true_v=true_w[:, 1],
    )


def classical_dataset(
    params: KinematicParameters = PAPER_CLASSICAL_KINEMATICS,
    camera: CameraParameters = PAPER_CAMERA,
    noise: NoiseModel = PAPER_NOISE,
    *,
    n_measurements: int = CLASSICAL_MEASUREMENTS,
    squares: int = CLASSICAL_SQUARES,
    side: float = CLASSICAL_SIDE_M,
    centre: tuple[float, float] = CLASSICAL_CENTRE_M,
    theta_values: np.ndarray | None = None,
    seed: int | np.random.Generator | None = 0,
) -> SyntheticDataset:
    """Classical calibration measurements (§II-C, §IV) along ``classical_trajectory``."""
    x_true, y_true, theta_true = classical_trajectory(
        n_measurements, squares, side, centre, theta_values
    )
    return classical_dataset_at(x_true, y_true, theta_true, params, camera, noise, seed=seed)


def classical_dataset_at(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    params: KinematicParameters = PAPER_CLASSICAL_KINEMATICS,
    camera: CameraParameters = PAPER_CAMERA,
    noise: NoiseModel = PAPER_NOISE,
    *,
    seed: int | np.random.Generator | None = 0,
) -> SyntheticDataset:
    """Classical measurements (§II-C) at given true joints x, y [m], theta [rad] (any design)."""
    rng = _rng(seed)
    x_true, y_true, theta_true = (
        np.array(a)
        for a in np.broadcast_arrays(
            np.asarray(x, dtype=float), np.asarray(y, dtype=float), np.asarray(theta, dtype=float)
        )
    )
    if x_true.ndim != 1:
        raise ValueError(f"joints must be 1-D arrays of measurements, got shape {x_true.shape}")
    n = x_true.size
    true_w = robot_to_image(tool_tip_position(x_true, y_true, theta_true, params), camera)
    measured = true_w + rng.normal(0.0, noise.centroid_sigma_px, size=(n, 2))
    return SyntheticDataset(
        sequence="classical",
        x=x_true + rng.normal(0.0, noise.joint_sigma_m, size=n),
        y=y_true + rng.normal(0.0, noise.joint_sigma_m, size=n),
        theta=theta_true + rng.normal(0.0, noise.theta_sigma_rad, size=n),
        u=measured[:, 0],
        v=measured[:, 1],
        servo_error=np.full(n, np.nan),
        true_x=x_true,
        true_y=y_true,
        true_theta=theta_true,
        params=params,
        camera=camera,
        noise=noise,
        true_u=true_w[:, 0],
        true_v=true_w[:, 1],
    )


# --- Cramér–Rao bounds ----------------------------------------------------------


def _joint_noise_covariance(
    noise: NoiseModel, x: np.ndarray, y: np.ndarray, theta: np.ndarray, params: KinematicParameters
) -> np.ndarray:
    """Robot-frame covariance (N, 2, 2) of the tool tip due to encoder noise (linearised)."""
    jq = tool_tip_joint_jacobian(x, y, theta, params)
    sq = np.diag([noise.joint_sigma_m**2, noise.joint_sigma_m**2, noise.theta_sigma_rad**2])
    return jq @ sq @ np.swapaxes(jq, -1, -2)


def _fisher_covariance(jac: np.ndarray, cov: np.ndarray) -> np.ndarray:
    info = np.einsum("nkp,nkl,nlq->pq", jac, np.linalg.inv(cov), jac)
    return np.linalg.inv(info)


def self_calibration_crb(
    params: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
) -> np.ndarray:
    """Cramér–Rao covariance (3×3) of (γ, L, τ) from self-calibration poses at true joints.

    Linearised errors-in-variables model: residual P(q_n) − c has covariance
    J_q Σ_q J_qᵀ + λ²(σ_c² + tol²/4) I (servo disc and centroid noise moved to the
    robot frame by the reflection R); the fixed point c is a nuisance parameter, and
    the bound is the (γ, L, τ) block of the inverse Fisher information. For the
    non-Gaussian servo disc this is the bound of the Gaussian with the same covariance
    (the covariance the least-squares estimator attains).
    """
    lam2 = float(camera.scale) ** 2
    image_var = lam2 * (noise.centroid_sigma_px**2 + noise.servo_tolerance_px**2 / 4.0)
    cov = _joint_noise_covariance(noise, x, y, theta, params) + image_var * np.eye(2)
    jp = tool_tip_parameter_jacobian(x, y, theta, params)
    jac = np.concatenate([jp, np.broadcast_to(-np.eye(2), jp.shape[:-1] + (2,))], axis=-1)
    return _fisher_covariance(jac, cov)[:3, :3]


def classical_crb(
    params: KinematicParameters,
    camera: CameraParameters,
    noise: NoiseModel,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
) -> np.ndarray:
    """Cramér–Rao covariance (6×6) of (γ, L, τ, ζ, u0, v0) from classical measurements.

    Image residual covariance σ_c² I + R J_q Σ_q J_qᵀ Rᵀ / λ² (linearised encoder noise).
    """
    scale = float(camera.scale)
    rot = image_rotation(float(camera.zeta))
    cov_q = _joint_noise_covariance(noise, x, y, theta, params)
    cov = rot @ cov_q @ rot.T / scale**2 + noise.centroid_sigma_px**2 * np.eye(2)
    vec = np.array(
        [params.gamma, params.length, params.tau, camera.zeta, camera.u0, camera.v0], dtype=float
    )
    jac = classical_jacobian(vec, x, y, theta, scale)
    return _fisher_covariance(jac, cov)

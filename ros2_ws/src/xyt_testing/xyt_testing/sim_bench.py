"""Synthetic measurements from the simulated bench's physics (xyt_sim), for the extended model,
drift and uncertainty tests and benchmarks/extended_model.py, self_compensation.py.

ROS-free. It lives here, not in xyt_sim, because it drives xyt_core's procedures and ISO 9283
summary (`SimRig`, `validate`): xyt_sim imports nothing of the code under test.

Truth comes from xyt_sim only: the stage's chain gives the true tool tip at the platform
positions, the optics the true image point. A move approaches every target from below on
both axes (procedures.UnidirectionalRig), so the backlash is a constant lag of half of it;
the platform scatters about the commanded joints by the positioning repeatability, which
the encoders do not see (the readings are the commanded joints, quantised); the centroid
has Gaussian noise per frame, averaged over `frames`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from xyt_sim.budget import ErrorBudget, load_budget
from xyt_sim.chain import Geometry, ideal_tool_tip, tool_tip
from xyt_sim.errors import BenchErrors, realise
from xyt_sim.optics import Camera, image_point

GEOMETRY = Geometry(gamma=-0.0096, length=86.9e-6, tau=4.310)
CAMERA = Camera(scale_m_per_px=0.9379e-6, zeta=-0.025, u0=841.093, v0=157.548)
#: A warm bench: 4 h after power-on the warm-up has settled (e^-8), the room cycle remains.
WARM_S = 4 * 3600.0
CENTROID_SIGMA_PX = 0.1
#: Seconds per classical measurement on the simulated bench (settled move + a frame).
MEASUREMENT_S = 0.25


@dataclass
class SimBench:
    """One simulated bench: truth geometry and camera, realised errors, a noise stream."""

    errors: BenchErrors
    geometry: Geometry = GEOMETRY
    camera: Camera = CAMERA
    centroid_sigma_px: float = CENTROID_SIGMA_PX
    seed: int = 0

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    @property
    def budget(self) -> ErrorBudget:
        return self.errors.budget

    def platform(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, ...]:
        lin = self.budget.linear
        rot = self.budget.rotary
        n = np.size(x)
        lag = 0.5 * lin.backlash_m
        return (
            x - lag + self.rng.normal(0.0, lin.repeatability_m, n),
            y - lag + self.rng.normal(0.0, lin.repeatability_m, n),
            theta + self.rng.normal(0.0, rot.repeatability_rad, n),
        )

    def readings(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> tuple[np.ndarray, ...]:
        q = self.budget.linear.resolution_m
        qr = self.budget.rotary.resolution_rad
        rnd = (lambda a, s: np.round(a / s) * s) if q > 0 else (lambda a, s: a)
        return rnd(x, q), rnd(y, q), (np.round(theta / qr) * qr if qr > 0 else theta)

    def measure(
        self,
        x: np.ndarray,
        y: np.ndarray,
        theta: np.ndarray,
        t0_s: float = WARM_S,
        frames: int = 1,
    ) -> tuple[np.ndarray, ...]:
        """Commanded joints → (x, y, theta readings, u, v measured centroids)."""
        x, y, theta = (np.asarray(a, float) for a in np.broadcast_arrays(x, y, theta))
        t = t0_s + MEASUREMENT_S * np.arange(x.size)
        xp, yp, tp = self.platform(x, y, theta)
        tip = tool_tip(self.geometry, self.errors, xp, yp, tp, t)
        w = np.stack(
            [image_point(tip[i], self.camera, self.errors, float(t[i])) for i in range(x.size)]
        )
        w = w + self.rng.normal(0.0, self.centroid_sigma_px / math.sqrt(frames), w.shape)
        xr, yr, tr = self.readings(x, y, theta)
        return xr, yr, tr, w[:, 0], w[:, 1]

    def tip_error(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray, t_s: float = WARM_S):
        """True tip minus the DH model's tip at the same (platform) joints, (N, 2) [m]."""
        return tool_tip(self.geometry, self.errors, x, y, theta, t_s) - ideal_tool_tip(
            self.geometry, x, y, theta
        )


def bench(seed: int, overrides: dict | None = None, noise_seed: int = 100) -> SimBench:
    """The `bench` budget with overrides, realised with budget seed `seed`."""
    budget = load_budget("bench", overrides=overrides or {})
    return SimBench(realise(budget, seed), seed=noise_seed)


def scale_from_moves(sim: SimBench, x: np.ndarray, y: np.ndarray, theta: np.ndarray, u, v):
    """λ from eq. 7 on the consecutive same-Θ increments of a classical sequence."""
    from xyt_core.model.kinematics import scale_factor_per_axis

    same = np.abs(np.diff(theta)) < 1e-9
    dq = np.stack([np.diff(x), np.diff(y)], -1)[same]
    dw = np.stack([np.diff(u), np.diff(v)], -1)[same]
    keep = np.hypot(dq[:, 0], dq[:, 1]) > 1e-6
    return scale_factor_per_axis(dq[keep], dw[keep])


def rotary_truth(sim: SimBench, x0: float, y0: float, t_s: float = WARM_S) -> dict[str, np.ndarray]:
    """True rotary_1 (counter-rotating) and rotary_2 coefficients [m]: the Fourier projection
    of the true tip error over a revolution at joints (x0, y0)."""
    th = np.linspace(0, 2 * math.pi, 720, endpoint=False)
    e = sim.tip_error(np.full_like(th, x0), np.full_like(th, y0), th, t_s)
    basis = np.stack(
        [np.ones_like(th)] + [f(k * th) for k in (1, 2, 3, 4) for f in (np.cos, np.sin)],
        -1,
    )
    cx = np.linalg.lstsq(basis, e[:, 0], rcond=None)[0]
    cy = np.linalg.lstsq(basis, e[:, 1], rcond=None)[0]
    a1, b1, c1, d1 = cx[1], cx[2], cy[1], cy[2]
    return {
        "rotary_1": np.array([(a1 - d1) / 2, (b1 + c1) / 2]),
        "rotary_2": np.array([cx[3], cx[4], cy[3], cy[4]]),
    }


def axis_truth(
    sim: SimBench, ref, theta0: float = 0.0, t_s: float = WARM_S
) -> dict[str, np.ndarray]:
    """True x/y axis polynomial coefficients [m] (degree 2, 3 in u) and the linear slopes
    (for axis_scale), from a cubic fit of the true tip error along each axis over ±h."""
    u = np.linspace(-1, 1, 201)
    out = {}
    for axis in ("x", "y"):
        s = ref.half_range_m * u
        x = ref.x_ref + (s if axis == "x" else 0 * s)
        y = ref.y_ref + (s if axis == "y" else 0 * s)
        e = sim.tip_error(x, y, np.full_like(u, theta0), t_s)
        v = np.vander(u, 4, increasing=True)
        cx = np.linalg.lstsq(v, e[:, 0], rcond=None)[0]
        cy = np.linalg.lstsq(v, e[:, 1], rcond=None)[0]
        out[f"{axis}_axis_2"] = np.array([cx[2], cy[2]])
        out[f"{axis}_axis_3"] = np.array([cx[3], cy[3]])
        out[f"{axis}_slope"] = np.array([cx[1], cy[1]]) / ref.half_range_m
    return out


def validation_targets(
    n_side: int = 3, half_px: float = 100.0, thetas_deg=(15, 75, 135, 195, 255, 315)
):
    """Held-out test points: an n_side² grid of image targets about the image centre at Θ
    values no calibration used (the calibration's Θ are multiples of 30°)."""
    g = np.linspace(-half_px, half_px, n_side)
    gu, gv = np.meshgrid(511.5 + g, 383.5 + g, indexing="ij")
    w = np.stack([gu.ravel(), gv.ravel()], -1)
    th = np.radians(np.asarray(thetas_deg, float))
    return np.repeat(w, th.size, axis=0), np.tile(th, w.shape[0])


def validate(sim: SimBench, joints_for, targets_px, thetas, scale, cycles: int = 30, t0_s=WARM_S):
    """Move to each image target (joints from `joints_for(w, theta)`) `cycles` times and
    measure; AP/RP per ISO 9283 in metres (image error × λ). Returns (summary, errors (k, n, 2))."""
    from xyt_core.model.iso9283 import iso9283_summary

    x, y = joints_for(targets_px, thetas)
    x, y = np.atleast_1d(x), np.atleast_1d(y)
    xs, ys, ts = (np.repeat(a, cycles) for a in (x, y, thetas))
    _, _, _, u, v = sim.measure(xs, ys, ts, t0_s=t0_s)
    w = np.stack([u, v], -1).reshape(len(x), cycles, 2)
    err = (w - targets_px[:, None, :]) * scale
    return iso9283_summary(np.zeros((len(x), 2)), list(err)), err


#: simulated seconds per move and per frame of ``SimRig`` (a settled move, one frame)
RIG_MOVE_S, RIG_FRAME_S = 0.5, 0.15


class SimRig:
    """A ``rig.Rig`` on the simulated bench's physics (xyt_sim), with a clock.

    Each move advances the clock by RIG_MOVE_S, each frame by RIG_FRAME_S (the thermal
    terms follow it); the platform lags the encoders by half the backlash in the direction
    of the last motion and scatters by the repeatability; the readings are the commanded
    joints; a frame images the true tip through the optics with the bench's centroid noise.
    `log`: (t, platform, commanded, true tip, measured centroid) of every frame.
    """

    def __init__(self, sim: SimBench, t0_s: float = 0.0) -> None:
        self.sim = sim
        self.t = t0_s
        self.q = np.zeros(3)
        self.cmd = np.zeros(3)
        self.direction = np.ones(2)
        self.log: list[tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []

    def move(self, x: float, y: float, theta: float):
        from xyt_core.protocol.rig import Joints

        lin, rot = self.sim.budget.linear, self.sim.budget.rotary
        target = np.array([x, y], float)
        moved = target != self.cmd[:2]
        self.direction[moved] = np.sign(target - self.cmd[:2])[moved]
        lag = 0.5 * lin.backlash_m * self.direction
        rng = self.sim.rng
        scatter = rng.normal(0.0, [lin.repeatability_m, lin.repeatability_m, rot.repeatability_rad])
        self.q = np.array([x - lag[0], y - lag[1], theta]) + scatter
        self.cmd = np.array([x, y, theta], float)
        self.t += RIG_MOVE_S
        return Joints(float(x), float(y), float(theta))

    def measure(self):
        from xyt_core.protocol.rig import CentroidSample, Joints

        self.t += RIG_FRAME_S
        tip = tool_tip(self.sim.geometry, self.sim.errors, *self.q, self.t)
        w = image_point(tip, self.sim.camera, self.sim.errors, self.t)
        w = w + self.sim.rng.normal(0.0, self.sim.centroid_sigma_px, 2)
        self.log.append((self.t, self.q.copy(), self.cmd.copy(), tip.copy(), w.copy()))
        sample = CentroidSample(True, float(w[0]), float(w[1]), self.t, "")
        return sample, Joints(*(float(v) for v in self.cmd))

    def cancelled(self) -> bool:
        return False

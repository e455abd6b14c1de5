"""The simulated XYΘ micropositioner: three velocity-limited axes and the true tool tip.

No ROS here: `sim_stage` wraps it. Motion is evaluated analytically (a
constant-velocity segment per axis, then a settling time), so the state at any
simulated time is exact whatever rate the node samples it at.

Noise model (all optional, SI units):

- positioning repeatability: where a move ends, the true axis position is the
  target plus a Gaussian error (the closed loop's residual error);
- encoder quantisation: joint readings are the true positions rounded to the
  encoder resolution (plus the backlash offset below);
- backlash: the encoder sits on the motor side; the platform lags it by half
  the backlash in the direction of the last motion, so readings of a point
  approached from opposite directions differ by the backlash;
- thermal drift: the tool tip moves slowly (robot frame, m/s), off by default.

These are `StageNoise`, a view of the error budget's linear/rotary repeatability,
resolution and backlash and thermal drift_x/y terms. The other terms of the budget
(guide errors through the Abbe offsets, straightness, scale error, rotary run-out,
wobble and encoder error, the thermal history moving the tool) are in the true tool
tip, which comes from the stage's own physical chain (`xyt_sim.chain.tool_tip`) of
the true platform positions with the true parameters and the budget's errors drawn
for `budget_seed`, plus the drift; never from the identification code. The default
budget is `ideal`: every term beyond StageNoise off.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from xyt_core.model.kinematics import JointLimits, KinematicParameters
from xyt_core.model.names import AXES
from xyt_core.model.paper import PAPER_SELF_CALIBRATION
from xyt_sim.budget import ErrorBudget, load_budget
from xyt_sim.chain import Geometry, tool_tip
from xyt_sim.errors import BenchErrors, realise
from xyt_sim.truth import ErrorState, error_state


@dataclass(frozen=True)
class StageNoise:
    """Noise of the simulated stage (SI units); zero disables a term."""

    repeatability_m: float = (
        0.1e-6  # [m] 1-sigma end-of-move error, linear axes (M-111.1DG ~0.1 µm)
    )
    repeatability_rad: float = 2e-6  # [rad] 1-sigma end-of-move error, rotary axis
    resolution_m: float = 7e-9  # [m] encoder quantum, linear axes
    resolution_rad: float = math.radians(1e-6)  # [rad] 1 µ°, the MCS angle unit
    backlash_m: float = 0.2e-6  # [m] lost motion on reversal, linear axes
    drift_x_m_s: float = 0.0  # [m/s] thermal drift of the tool tip, robot x
    drift_y_m_s: float = 0.0  # [m/s] thermal drift of the tool tip, robot y

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not math.isfinite(value) or (not name.startswith("drift") and value < 0):
                raise ValueError(f"StageNoise.{name} must be finite and >= 0, got {value}")

    @classmethod
    def from_budget(cls, budget: ErrorBudget) -> StageNoise:
        """The budget's terms StageNoise models: repeatability, resolution, backlash, drift."""
        return cls(
            repeatability_m=budget.linear.repeatability_m,
            repeatability_rad=budget.rotary.repeatability_rad,
            resolution_m=budget.linear.resolution_m,
            resolution_rad=budget.rotary.resolution_rad,
            backlash_m=budget.linear.backlash_m,
            drift_x_m_s=budget.thermal.drift_x_m_s,
            drift_y_m_s=budget.thermal.drift_y_m_s,
        )


@dataclass
class _Axis:
    """One axis: the platform and its encoder move on the same time segment."""

    velocity: float  # [unit/s]
    position: float = 0.0  # platform position at segment start
    target: float = 0.0  # platform position at segment end
    encoder_start: float = 0.0  # encoder reading at segment start
    encoder_target: float = 0.0  # encoder reading at segment end (the commanded target)
    start_time: float = 0.0
    end_time: float = 0.0  # motion ends; on target after settle
    direction: float = 1.0  # sign of the last motion (backlash side)
    stuck: bool = False

    def _fraction(self, t: float) -> float:
        if t >= self.end_time or self.end_time <= self.start_time:
            return 1.0
        if not math.isfinite(self.end_time):
            # stuck: creeps towards half way, never arrives
            return 0.5 * (1.0 - math.exp(-(t - self.start_time)))
        return max(0.0, (t - self.start_time) / (self.end_time - self.start_time))

    def true_position(self, t: float) -> float:
        return self.position + self._fraction(t) * (self.target - self.position)

    def encoder(self, t: float) -> float:
        return self.encoder_start + self._fraction(t) * (self.encoder_target - self.encoder_start)

    def moving(self, t: float) -> bool:
        return t < self.end_time


@dataclass
class SimulatedStage:
    """Three axes with velocity limits, settling, noise and soft limits.

    budget: the bench's error budget (default: the `ideal` budget file); budget_seed:
    which stage of that make (the shapes of its smooth error terms). noise: the
    budget's repeatability / resolution / backlash / drift terms; None takes them from
    the budget, a StageNoise given (or assigned later) overrides them. time_origin_s:
    the simulated time [s] of power-on, from which the thermal history (and the
    constant-rate drift) runs: t − time_origin_s is the time the budget's thermal model
    sees (sim_stage sets it to the start of the clock it publishes).
    """

    params: KinematicParameters = PAPER_SELF_CALIBRATION
    limits: JointLimits = field(
        default_factory=lambda: JointLimits(
            -7.5e-3, 7.5e-3, -7.5e-3, 7.5e-3, -2 * math.pi, 2 * math.pi
        )
    )
    velocity_m_s: float = 1.0e-3
    velocity_rad_s: float = math.radians(45.0)
    settle_s: float = 0.05
    noise: StageNoise | None = None
    seed: int = 0
    initial: tuple[float, float, float] = (0.0, 0.0, 0.0)
    budget: ErrorBudget | None = None
    budget_seed: int = 0
    time_origin_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("velocity_m_s", "velocity_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name} must be > 0, got {value}")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ValueError(f"settle_s must be >= 0, got {self.settle_s}")
        if not math.isfinite(self.time_origin_s):
            raise ValueError(f"time_origin_s must be finite, got {self.time_origin_s}")
        self.limits.check(*self.initial)
        if self.budget is None:
            self.budget = load_budget("ideal")
        if self.noise is None:
            self.noise = StageNoise.from_budget(self.budget)
        self._errors: BenchErrors = realise(self.budget, self.budget_seed)
        self._geometry = Geometry(
            float(self.params.gamma), float(self.params.length), float(self.params.tau)
        )
        self._rng = np.random.default_rng(self.seed)
        vel = (self.velocity_m_s, self.velocity_m_s, self.velocity_rad_s)
        self._axes = [
            _Axis(velocity=v, position=p, target=p, encoder_start=p, encoder_target=p)
            for v, p in zip(vel, self.initial, strict=True)
        ]

    # -- commands ---------------------------------------------------------------
    def move_to(self, target: tuple[float, float, float], t: float) -> float:
        """Start a move of all three axes at simulated time t; return when it will be settled.

        The closed loop drives the encoder to the target; the platform ends
        half the backlash behind it (in the direction of motion) plus its
        repeatability error, neither of which the encoder sees.
        """
        if not all(math.isfinite(v) for v in target):
            raise ValueError(f"target must be finite, got {target}")
        self.limits.check(*target)
        sigmas = (
            self.noise.repeatability_m,
            self.noise.repeatability_m,
            self.noise.repeatability_rad,
        )
        backlash = (self.noise.backlash_m, self.noise.backlash_m, 0.0)
        done = t
        for i, axis in enumerate(self._axes):
            platform, reading = axis.true_position(t), axis.encoder(t)
            if target[i] != reading:
                axis.direction = math.copysign(1.0, target[i] - reading)
            error = self._rng.normal(0.0, sigmas[i]) if sigmas[i] > 0 else 0.0
            axis.position, axis.encoder_start, axis.start_time = platform, reading, t
            axis.encoder_target = target[i]
            axis.target = target[i] - 0.5 * backlash[i] * axis.direction + error
            if axis.stuck:
                axis.end_time = math.inf
            else:
                axis.end_time = t + abs(target[i] - reading) / axis.velocity
            done = max(done, axis.end_time)
        return done + self.settle_s

    def stop(self, t: float) -> None:
        """Stop every axis where it is now."""
        for axis in self._axes:
            axis.position = axis.target = axis.true_position(t)
            axis.encoder_start = axis.encoder_target = axis.encoder(t)
            axis.start_time = axis.end_time = t

    def set_stuck(self, axis: str, stuck: bool = True) -> None:
        """Fault injection: the axis never reaches its next target."""
        self._axes[AXES.index(axis)].stuck = stuck

    # -- state ------------------------------------------------------------------
    def true_joints(self, t: float) -> np.ndarray:
        """True platform positions (x [m], y [m], theta [rad]) at time t."""
        return np.array([axis.true_position(t) for axis in self._axes])

    def joint_readings(self, t: float) -> np.ndarray:
        """What the encoders read (x [m], y [m], theta [rad]), quantised to their resolution."""
        readings = np.array([axis.encoder(t) for axis in self._axes])
        res = (self.noise.resolution_m, self.noise.resolution_m, self.noise.resolution_rad)
        for i, q in enumerate(res):
            if q > 0:
                readings[i] = round(readings[i] / q) * q
        return readings

    def joint_velocities(self, t: float) -> np.ndarray:
        """Joint velocities at time t (unit/s)."""
        out = np.zeros(3)
        for i, axis in enumerate(self._axes):
            if axis.start_time <= t < axis.end_time < math.inf:
                out[i] = (axis.encoder_target - axis.encoder_start) / (
                    axis.end_time - axis.start_time
                )
        return out

    def moving(self, t: float) -> bool:
        """True while any axis moves."""
        return any(axis.moving(t) for axis in self._axes)

    def on_target(self, t: float) -> bool:
        """True when every axis has stopped and settled."""
        return t >= self.settled_at()

    def settled_at(self) -> float:
        """Simulated time [s] at which every axis has stopped and settled (inf: stuck)."""
        return max(axis.end_time for axis in self._axes) + self.settle_s

    def axes_on_target(self, t: float) -> tuple[bool, ...]:
        """Per axis (x, y, theta): stopped and settled at time t (a stuck axis never is)."""
        return tuple(t >= axis.end_time + self.settle_s for axis in self._axes)

    @property
    def errors(self) -> BenchErrors:
        """The bench's realised error terms (budget and seeded shapes)."""
        return self._errors

    def thermal_time(self, t: float) -> float:
        """Simulated seconds since power-on at simulated time t (what the thermal model sees)."""
        return t - self.time_origin_s

    def tool_tip(self, t: float) -> np.ndarray:
        """True tool tip in the robot frame [m] at time t (the physical chain plus drift)."""
        x, y, theta = self.true_joints(t)
        t_s = self.thermal_time(t)
        p = tool_tip(self._geometry, self._errors, x, y, theta, t_s)
        return p + np.array([self.noise.drift_x_m_s, self.noise.drift_y_m_s]) * t_s

    def error_state(self, t: float) -> ErrorState:
        """Ground truth of every error term at time t (temperature, drifts, error motions);
        its t_s is the time since power-on."""
        x, y, theta = self.true_joints(t)
        return error_state(self._geometry, self._errors, x, y, theta, self.thermal_time(t))

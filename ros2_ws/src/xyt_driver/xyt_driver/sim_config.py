"""sim_stage's parameters: names, defaults, meaning, validation, and the stage they make (no ROS).

Names follow driver_node's (`x_min`, `publish_rate`, `default_timeout`, …) so one
launch file or YAML can address either node. Units are SI; angles in radians.
The noise parameters default to the error budget's terms (docs/error_budget.md).
"""

from __future__ import annotations

import math

from xyt_core.model.kinematics import JointLimits, KinematicParameters
from xyt_core.model.names import AXES
from xyt_sim.budget import ErrorBudget, budget_from_parameters

from xyt_driver.sim_model import SimulatedStage, StageNoise

BUDGET_DEFAULT = "(default: the error budget's)"
ERROR_TERMS_TOPIC = "/xyt/sim/ground_truth/errors"
TEMPERATURE_TOPIC = "/xyt/sim/temperature"

# name -> (default, description); every one is validated in validate(). The defaults
# of the noise terms are the ideal budget's; the node declares them with the chosen
# budget's values (see the module docstring).
PARAMETERS: dict[str, tuple[object, str]] = {
    "error_budget": ("ideal", "error budget: a name (ideal, bench) or a YAML file path"),
    "budget_seed": (0, "which stage of the budget's make: seed of its error terms' shapes"),
    "temperature_rate": (1.0, f"[Hz, simulated time] rate of {TEMPERATURE_TOPIC}"),
    "error_terms_rate": (10.0, f"[Hz, real time] rate of {ERROR_TERMS_TOPIC}"),
    "time_scale": (1.0, "simulated seconds per real second (with publish_clock)"),
    "publish_clock": (
        False,
        "publish /clock (simulated time); the node itself then runs on it (no use_sim_time)",
    ),
    "clock_rate": (200.0, "[Hz, real time] rate of /clock, ground truth and the physics tick"),
    "publish_rate": (50.0, "[Hz, simulated time] joint state rate"),
    "true_gamma": (-0.0096, "[rad] true gamma (paper Table II)"),
    "true_length": (86.9e-6, "[m] true L (paper Table II)"),
    "true_tau": (4.310, "[rad] true tau (paper Table II)"),
    "x_min": (-7.5e-3, "[m] X soft limit"),
    "x_max": (7.5e-3, "[m] X soft limit"),
    "y_min": (-7.5e-3, "[m] Y soft limit"),
    "y_max": (7.5e-3, "[m] Y soft limit"),
    "theta_min": (-2 * math.pi, "[rad] Theta soft limit"),
    "theta_max": (2 * math.pi, "[rad] Theta soft limit"),
    "initial_x": (0.0, "[m] X at start"),
    "initial_y": (0.0, "[m] Y at start"),
    "initial_theta": (0.0, "[rad] Theta at start"),
    "velocity": (1.0e-3, "[m/s] linear axes velocity"),
    "angular_velocity": (math.radians(45.0), "[rad/s] rotary axis velocity"),
    "settle_time": (0.05, "[s] settling after motion before on target"),
    "repeatability": (0.1e-6, f"[m] 1-sigma end-of-move error, linear axes {BUDGET_DEFAULT}"),
    "angular_repeatability": (2e-6, f"[rad] 1-sigma end-of-move error, rotary {BUDGET_DEFAULT}"),
    "resolution": (7e-9, f"[m] linear encoder resolution {BUDGET_DEFAULT}"),
    "angular_resolution": (math.radians(1e-6), f"[rad] rotary resolution {BUDGET_DEFAULT}"),
    "backlash": (0.2e-6, f"[m] linear axes backlash {BUDGET_DEFAULT}"),
    "drift_x": (0.0, f"[m/s] constant-rate drift of the tool tip, robot x {BUDGET_DEFAULT}"),
    "drift_y": (0.0, f"[m/s] constant-rate drift of the tool tip, robot y {BUDGET_DEFAULT}"),
    "seed": (0, "random seed of the noise"),
    "start_referenced": (True, "axes start referenced (a real stage needs /xyt/reference first)"),
    "reference_time": (2.0, "[s] duration of a simulated reference move"),
    "default_timeout": (0.0, "[s] move timeout when the goal gives none; 0 = from distance"),
    "fault_abort_next_move": (False, "fault injection: abort the next move (runtime settable)"),
    "fault_stuck_axis": ("", "fault injection: 'x', 'y' or 'theta' never reaches target"),
    "warmup_now": (
        False,
        "set true: the thermal warm-up starts now (time since power-on + start_s = 0; runtime)",
    ),
}
RUNTIME = {"fault_abort_next_move", "fault_stuck_axis", "drift_x", "drift_y", "warmup_now"}


def validate(p: dict[str, object]) -> None:
    """ValueError "parameter '<name>' <what> (got <value>)" for the first bad value."""

    def need(cond: bool, name: str, what: str) -> None:
        if not cond:
            raise ValueError(f"parameter '{name}' {what} (got {p[name]!r})")

    for name, (default, _) in PARAMETERS.items():
        if isinstance(default, float):
            need(
                isinstance(p[name], (int, float)) and math.isfinite(p[name]),
                name,
                "must be a finite number",
            )
    for name in (
        "time_scale",
        "clock_rate",
        "publish_rate",
        "velocity",
        "angular_velocity",
        "reference_time",
        "temperature_rate",
        "error_terms_rate",
    ):
        need(p[name] > 0, name, "must be > 0")
    for name in (
        "settle_time",
        "repeatability",
        "angular_repeatability",
        "resolution",
        "angular_resolution",
        "backlash",
        "default_timeout",
    ):
        need(p[name] >= 0, name, "must be >= 0")
    for axis in AXES:
        need(p[f"{axis}_min"] < p[f"{axis}_max"], f"{axis}_min", f"must be below {axis}_max")
        need(
            p[f"{axis}_min"] <= p[f"initial_{axis}"] <= p[f"{axis}_max"],
            f"initial_{axis}",
            "must be within the soft limits",
        )
    need(p["true_length"] >= 0, "true_length", "must be >= 0")
    need(
        p["fault_stuck_axis"] in ("", *AXES),
        "fault_stuck_axis",
        "must be '', 'x', 'y' or 'theta'",
    )


def make_stage(p: dict[str, object], budget: ErrorBudget) -> SimulatedStage:
    """The simulated stage the (validated) parameters `p` describe, on `budget`."""
    stage = SimulatedStage(
        params=KinematicParameters(p["true_gamma"], p["true_length"], p["true_tau"]),
        limits=JointLimits(
            p["x_min"], p["x_max"], p["y_min"], p["y_max"], p["theta_min"], p["theta_max"]
        ),
        velocity_m_s=p["velocity"],
        velocity_rad_s=p["angular_velocity"],
        settle_s=p["settle_time"],
        noise=StageNoise(
            p["repeatability"],
            p["angular_repeatability"],
            p["resolution"],
            p["angular_resolution"],
            p["backlash"],
            p["drift_x"],
            p["drift_y"],
        ),
        seed=p["seed"],
        initial=(p["initial_x"], p["initial_y"], p["initial_theta"]),
        budget=budget,
        budget_seed=int(p["budget_seed"]),
    )
    if p["fault_stuck_axis"]:
        stage.set_stuck(p["fault_stuck_axis"])
    return stage


load_error_budget = budget_from_parameters  # the one rule, in xyt_sim.budget


def budget_noise_defaults(budget: ErrorBudget) -> dict[str, float]:
    """The noise parameters' defaults: the budget's terms (explicit values override them)."""
    n = StageNoise.from_budget(budget)
    return {
        "repeatability": n.repeatability_m,
        "angular_repeatability": n.repeatability_rad,
        "resolution": n.resolution_m,
        "angular_resolution": n.resolution_rad,
        "backlash": n.backlash_m,
        "drift_x": n.drift_x_m_s,
        "drift_y": n.drift_y_m_s,
    }

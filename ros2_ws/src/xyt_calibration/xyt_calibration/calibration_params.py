"""calibration_node's parameters: the schema, its validation, declaration on a node."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from rcl_interfaces.msg import ParameterDescriptor
from xyt_core.design.bench_time import MOVE_OVERHEAD_S
from xyt_core.records.store import DEFAULT_DIRECTORY
from xyt_core.records.text import bounded

# name -> (default, description, minimum or None); validated on start and on set
PARAMETERS: dict[str, tuple[Any, str, float | None]] = {
    "store_dir": (DEFAULT_DIRECTORY, "directory of calibration.yaml and its history/", None),
    "data_dir": ("~/.xyt/sessions", "directory of the datasets (CSV, one per sequence run)", None),
    "report_dir": ("~/.xyt/reports", "directory of the per-run report folders", None),
    "move_timeout": (60.0, "[s, wall] longest wait for the driver to finish one move", 0.1),
    "vision_timeout": (
        5.0,
        "[s, wall] longest wait for a centroid from a frame taken after the stages settled",
        0.1,
    ),
    "service_timeout": (5.0, "[s, wall] longest wait for a driver service or server", 0.1),
    "identify_timeout": (600.0, "[s, wall] longest identification before it is stopped", 1.0),
    "settle_margin": (
        0.0,
        "[s, node clock] a frame must be stamped this long after a move finished",
        0.0,
    ),
    "frames_per_sample": (1, "centroids averaged per measurement (distinct frames)", 1),
    "pipeline": (
        True,
        "move on once a pose's frame is taken (its /camera/camera_info), its centroid matched "
        "by stamp later; off, or a camera without camera_info: wait for each centroid",
        None,
    ),
    "move_overhead": (
        MOVE_OVERHEAD_S,
        "[s] per-move latency the designs' bench-time model adds (measured default)",
        0.0,
    ),
    "found_attempts": (3, "frames tried before the sphere counts as out of view", 1),
    "servo_tolerance": (0.3, "[px] default visual servo tolerance", 1e-3),
    "servo_reseat": (
        True,
        "after the servo converged, approach its final target afresh and record that frame",
        None,
    ),
    "servo_one_step": (
        True,
        "without a calibration with kinematics, once lambda and zeta are known: fit the tool "
        "tip's circle from the first servoed poses and move to each later pose in one step; "
        "off: servo every such pose iteratively",
        None,
    ),
    "servo_gain": (1.0, "[1] fraction of the servo's Newton step taken, (0, 1]", 0.05),
    "servo_max_step": (100e-6, "[m] largest servo step", 1e-7),
    "servo_max_iterations": (25, "measurements per pose before the pose counts as failed", 2),
    "servo_probe_step": (20e-6, "[m] probe move when the image Jacobian is unknown", 1e-7),
    "max_failed_fraction": (0.1, "[1] share of self-calibration poses allowed to fail", 0.0),
    "approach_margin": (
        5e-6,
        "[m] every move ends moving +X, +Y (backlash on one side); 0 = off",
        0.0,
    ),
    "workspace_x": (300e-6, "[m] X joint of the workspace centre (scale path, servo start)", None),
    "workspace_y": (210e-6, "[m] Y joint of the workspace centre (scale path, servo start)", None),
    "scale_width": (300e-6, "[m] default side of the scale rectangle along X", 1e-6),
    "scale_height": (200e-6, "[m] default side of the scale rectangle along Y", 1e-6),
    "probe_dx": (100e-6, "[m] X move that gives the robot x axis in the image (self model)", 1e-6),
    "validation_approach": (30e-6, "[m] approach offset before each ISO 9283 point", 0.0),
    "classical_centre_x": (300e-6, "[m] X joint of the classical squares' centre", None),
    "classical_centre_y": (210e-6, "[m] Y joint of the classical squares' centre", None),
    "record_sessions": (
        True,
        "record each sequence's topics in a rosbag2 bag by its dataset",
        None,
    ),
    "record_images": (False, "also record /camera/image_raw in the session bags", None),
    "publish_markers": (
        True,
        "publish /xyt_calibration/markers (built only while someone subscribes)",
        None,
    ),
    "temperature_topic": (
        "/xyt/sim/temperature",
        "sensor_msgs/Temperature [degC] of the bench for the drift model ('' = none)",
        None,
    ),
    "drift_check_period": (
        0.0,
        "[s, node clock] re-anchor (apply) this long after the last check ended, while no "
        "sequence runs; 0 = off",
        0.0,
    ),
    "validation_drift": (
        False,
        "a classical Validate of the active calibration feeds its mean image error (the tool "
        "tip's offset at its Theta, sigma from the scatter) to the drift model as an observation",
        None,
    ),
    "error_model": (
        "plain",
        "'plain' or 'extended': a classical calibration also selects the extended error model "
        "(xyt_core.identification.extended_model) and Validate places its points through it "
        "(IK, FK and MoveToolTip use a calibration's extended model whenever it has one)",
        None,
    ),
    "repeatability_linear": (
        0.1e-6,
        "[m] 1 sigma end-of-move scatter of X, Y, in the predicted covariances",
        0.0,
    ),
    "repeatability_rotary": (2e-6, "[rad] the same of Theta", 0.0),
    "noise_frames": (
        10,
        "centroids a Validate measures at rest at its first test point (one move, these frames "
        "of bench time): the sigma of one measurement, in the predicted sigma and the result; "
        "0 = assume centroid_sigma",
        0,
    ),
    "centroid_sigma": (
        0.1,
        "[px] sigma of one centroid measurement assumed when noise_frames is 0 (a bench "
        "camera's typical figure)",
        0.0,
    ),
}
#: the data folders are fixed at start: a request cannot move the roots
PATH_PARAMS = ("store_dir", "data_dir", "report_dir")
#: parameters read once at start besides the paths
FIXED_PARAMS = (*PATH_PARAMS, "temperature_topic")
#: string parameters that may be empty
MAY_BE_EMPTY = ("temperature_topic",)
#: the data roots (name -> path parameter): every file a request names must lie in one
DATA_ROOTS = {"store": "store_dir", "sessions": "data_dir", "reports": "report_dir"}
#: string parameters with a fixed set of values
CHOICES = {"error_model": ("plain", "extended")}
#: parameters that are fractions, with their upper bound
MAXIMA = {"servo_gain": 1.0, "max_failed_fraction": 1.0}


def check_parameters(values: dict[str, Any]) -> list[str]:
    """Why each of `values` (name -> value; unknown names ignored) is not acceptable."""
    problems = []
    for name, value in values.items():
        if name not in PARAMETERS:
            continue
        problem = _problem(name, value)
        if problem:
            problems.append(problem)
    for name, maximum in MAXIMA.items():
        value = values.get(name)
        if isinstance(value, (int, float)) and not isinstance(value, bool) and value > maximum:
            problems.append(f"parameter '{name}' must be <= {maximum:g}, got {value!r}")
    if values.get("noise_frames") == 1:  # one frame has no scatter
        problems.append("parameter 'noise_frames' must be 0 (assume centroid_sigma) or >= 2, got 1")
    return [bounded(p) for p in problems]


def _problem(name: str, value: Any) -> str:
    default, _, minimum = PARAMETERS[name]
    if isinstance(default, bool):
        ok = isinstance(value, bool)
        return "" if ok else f"parameter '{name}' must be true or false, got {value!r}"
    if name in CHOICES:
        ok = value in CHOICES[name]
        return "" if ok else f"parameter '{name}' must be one of {CHOICES[name]}, got {value!r}"
    if isinstance(default, str):
        ok = isinstance(value, str) and (bool(value.strip()) or name in MAY_BE_EMPTY)
        return "" if ok else f"parameter '{name}' must be a non-empty path, got {value!r}"
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return f"parameter '{name}' must be a number, got {value!r}"
    if isinstance(default, int) and not isinstance(value, int):
        return f"parameter '{name}' must be an integer, got {value!r}"
    if not math.isfinite(value):
        return f"parameter '{name}' must be finite, got {value!r}"
    if minimum is not None and value < minimum:
        return f"parameter '{name}' must be >= {minimum:g}, got {value!r}"
    return ""


def declare_parameters(node: Any) -> dict[str, Any]:
    """Declare the schema on `node`; the values, or ValueError naming every bad one."""
    for name, (default, text, _minimum) in PARAMETERS.items():
        fixed = name in FIXED_PARAMS
        node.declare_parameter(
            name,
            default,
            ParameterDescriptor(
                description=text + (" (read-only: set at start)" if fixed else ""),
                read_only=fixed,
            ),
        )
    values = {n: node.get_parameter(n).value for n in PARAMETERS}
    problems = check_parameters(values)
    if problems:
        raise ValueError("; ".join(problems))
    return values


def directory(values: dict[str, Any], name: str) -> Path:
    """A path parameter as a Path (``~`` expanded)."""
    return Path(str(values[name])).expanduser()

"""Benchmark: the paper's protocol on a simulated bench with an error budget.

Scale factor -> self-calibration (72 poses, 5 deg) -> classical calibration (1081
measurements) -> ISO 9283 validation of both models (Table IV points, 30 cycles),
through the calibration node on the simulated graph (the demo's run,
`xyt_calibration.demo.run_demo`), with sim_stage and sim_camera on the error budget
`--error-budget` (ideal, bench or a YAML file; docs/error_budget.md) drawn for
`--budget-seed`.

Human lines first (the demo's tables, then the ground truth of the error terms at the
start and end of each step, from /xyt/sim/ground_truth/errors, to attribute the
residuals); the last line is one JSON object:

    {"error_budget", "budget_seed", "plain": {"self": {"AP_um", "RP_um"},
     "classical": {"AP_um", "RP_um"}}, "bench_s", "self_vs_classical_sigma": {"L", "tau"}}

AP/RP: largest over the five test points (µm); bench_s: simulated seconds of the whole
run (sum of the steps); self_vs_classical_sigma: (self − classical) of L and τ over
sqrt(σ_self² + σ_classical²). Extra keys (`time_scale`, `quick`, `steps`, `truth`,
`calibrations`, `thermal`) help the reading, the keys above are the contract.

Compensation (`compensated`, `predicted_over_measured`): after the protocol (plain, the
paper's 5 squares), calibration_node's `error_model` is set to "extended" and a second
classical calibration runs (EXTENDED_MEASUREMENTS on 12 squares, one Θ each: the paper's 5
cannot separate the rotary harmonics), its extended model selected on its measurements;
then the same test points are validated again: the classical model through its extended
model, the self model with the extended model's robot-frame terms, its γ combined with that
model's, L, τ re-anchored on its frame probe's Θ = 0 / π images and the frame origin moved
by the model's displacement there (xyt_core.protocol.run_validate: _validation_model,
_reanchored_tool).
predicted_over_measured: per model, the mean over the test points of the predicted radial
σ (Iso9283Point.predicted_sigma_m: the self model's measured through its located frame,
with that frame's own errors; plus the centroid noise the measurement adds: the Validate
result's centroid_sigma_px, which the node measures at rest, `noise_frames`) over the
measured RMS distance attained − target over every cycle. `RP_difference_se_um`: the
standard error of compensated − plain RP (bootstrap over the cycles,
``iso9283.rp_max_standard_error``; RP of 30 cycles is itself ±7 %), and
`RP_no_worse_within_2_se` "RP no worse than plain" read at that precision.
The test points are the
ISO 9283 plan's (Table IV), reached by inverse kinematics, none of them a pose any
identification used: `test_point_distance_um` is, per model, the smallest joint-space
distance from a test point's joints to any pose of the self-calibration or classical
dataset at the same Θ.

    python benchmarks/accuracy.py [--error-budget bench] [--budget-seed 1] [--quick | --smoke]
                                  [--drift-only]

`--smoke` (the test suite's short mode, tests/test_benchmarks.py) runs every step of the
protocol, the compensation and the drift steps on tiny sizes (`SMOKE`): its figures mean
nothing; `--quick` is the short run whose figures are quoted. It brings up one graph, not
two: the drift steps run on the protocol's graph after its steps (its scale factor, which
the protocol applied, is not calibrated again), and that graph has the drift graph's
budget (ΔT = 0 until `warmup_now`, room cycle off).

`"drift"` (`drift_figures`): a second graph on the same budget whose warm-up
waits (ΔT = 0) until sim_stage's `warmup_now` is set after the calibration, then +1 K with
a 60 s time constant (room cycle off): scale, classical calibration (apply; error_model
extended, EXTENDED_MEASUREMENTS on 12 squares, as the compensated step), ISO 9283 of
the classical model cold, then after ΔT ≈ 1 K (``after_K``, from the simulator's
temperature) plain (``plain_AP_um``) and after one Reanchor with apply
(``reanchored_AP_um``; ``reanchor_bench_s``: the bench time model's seconds of its poses,
``bench_time.BenchTiming``; ``reanchor_sim_s``: simulated seconds it took, which on a
loaded machine include the processes' latency).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import threading
from pathlib import Path

from xyt_calibration.demo import DemoConfig, run_demo, summary_lines
from xyt_common.requests import parameter_client, set_parameter

ERROR_TERMS_TOPIC = "/xyt/sim/ground_truth/errors"
#: calibration_node's error_model before each step (the compensated validations)
ERROR_MODEL_BEFORE = {"classical-extended": "extended"}
#: measurements of the extended model's classical calibration (12 squares, one Θ each)
EXTENDED_MEASUREMENTS = 300
#: calibration_node's error_model for the drift graph's classical calibration (drift_figures)
DRIFT_ERROR_MODEL = "extended"
#: --smoke: tiny sizes of every step (the code paths of the full run, no meaningful figure)
SMOKE = {
    "poses": 8,
    "theta_step_deg": 45.0,
    "measurements": 40,
    "cycles": 2,
    "scale_repetitions": 2,
    "extended_measurements": 60,
    "warmup_time_constant_s": 5.0,
}
#: error terms shown per step (SI keys of xyt_sim.truth.ErrorState.as_dict)
SHOWN = ("delta_t_k", "camera_drift_x_m", "camera_drift_y_m", "tool_drift_x_m", "tool_drift_y_m")


class ErrorTerms:
    """The simulator's error terms over the run: (simulated stamp [s], {key: value})."""

    def __init__(self) -> None:
        self.samples: list[tuple[float, dict[str, float]]] = []
        self._lock = threading.Lock()

    def attach(self, node: object) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

        qos = QoSProfile(
            depth=10,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        )
        node.create_subscription(DiagnosticArray, ERROR_TERMS_TOPIC, self._on_msg, qos)

    def _on_msg(self, msg: object) -> None:
        values: dict[str, float] = {}
        for status in msg.status:
            for kv in status.values:
                try:
                    values[kv.key] = float(kv.value)
                except ValueError:
                    pass
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with self._lock:
            self.samples.append((stamp, values))

    def near(self, t: float) -> dict[str, float]:
        """The sample closest to simulated time t (empty if none)."""
        with self._lock:
            if not self.samples:
                return {}
            return min(self.samples, key=lambda s: abs(s[0] - t))[1]


def sigma_difference(a: object, b: object, name: str) -> float:
    """(a − b) / sqrt(σa² + σb²) of parameter `name` of two Calibration messages."""
    sa = a.std_dev[list(a.parameter_names).index(name)]
    sb = b.std_dev[list(b.parameter_names).index(name)]
    diff = getattr(a, name) - getattr(b, name)
    if name == "tau":
        diff = math.remainder(diff, 2 * math.pi)
    return float(diff / math.hypot(sa, sb)) if math.hypot(sa, sb) > 0 else math.nan


def reanchor_bench_s(result: object) -> float:
    """Bench seconds (bench_time.BenchTiming) of a Reanchor result's poses, from its dataset."""
    from xyt_core.design.bench_time import BenchTiming
    from xyt_core.records.dataset import read_dataset

    data = read_dataset(result.dataset_path)
    return float(BenchTiming().sequence_s(data.x, data.y, data.theta, 1))


def drift_figures(args: argparse.Namespace) -> dict[str, float]:
    """Re-anchor after a 1 K warm-up that follows the calibration (see the docstring)."""
    import os

    from xyt_calibration.self_calib import sim_params
    from xyt_calibration.sim_graph import SimGraph, graph_node

    out = _no_drift_figures()
    work = Path(tempfile.mkdtemp(prefix="xyt-bench-drift-"))
    budget = drift_budget(args, work)
    graph = SimGraph(time_scale=args.time_scale, params=sim_params(work), log_dir=work / "logs",
                     error_budget=budget, budget_seed=args.budget_seed)  # fmt: skip
    try:
        with graph_node(graph, f"xyt_bench_drift_{os.getpid()}") as node:
            _drift_steps(node, args, out, [])
    except Exception as exc:  # noqa: BLE001 - the benchmark reports the other figures
        print(f"drift: failed: {exc}")
    return out


def _no_drift_figures() -> dict[str, float]:
    """`drift` before any of its steps ran (NaN figures: what a failed step leaves)."""
    nan = math.nan
    return {"after_K": nan, "cold_AP_um": nan, "plain_AP_um": nan, "reanchored_AP_um": nan,
            "reanchor_bench_s": nan, "reanchor_poses": 0}  # fmt: skip


class SharedDrift:
    """--smoke: the drift steps on the protocol's graph (run_demo's `after`), which then has
    the drift budget (`budget`), instead of a second graph of its own."""

    def __init__(self, args: argparse.Namespace, work: Path) -> None:
        self.args = args
        self.budget = drift_budget(args, work)
        self.out = _no_drift_figures()

    def after(self, node: object, client: object) -> None:
        try:
            # the protocol's first step calibrated and applied this graph's scale
            _drift_steps(node, self.args, self.out, [], client, scale=False)
        except Exception as exc:  # noqa: BLE001 - the benchmark reports the other figures
            print(f"drift: failed: {exc}")


def drift_budget(args: argparse.Namespace, work: Path) -> Path:
    """The drift graph's budget file in `work`: `--error-budget` with a 1 K warm-up that
    waits for sim_stage's `warmup_now` (module docstring)."""
    budget = work / "warmup_after_calibration.yaml"
    base = (
        args.error_budget
        if args.error_budget in ("ideal", "bench")
        else str(Path(args.error_budget).resolve())
    )
    constant = SMOKE["warmup_time_constant_s"] if args.smoke else 60.0
    budget.write_text(
        f"base: {base}\nthermal:\n  warmup_k: 1.0\n  warmup_time_constant_s: {constant}\n"
        "  start_s: -1.0e6\n  room_amplitude_k: 0.0\n"
    )
    return budget


def _drift_steps(
    node: object,
    args: argparse.Namespace,
    out: dict,
    temps: list[float],
    client: object | None = None,
    scale: bool = True,
) -> None:
    """drift_figures' steps on a running graph with the drift budget, `out` filled as they
    go; `client`: a CalibrationClient of `node` already in use (a new one otherwise);
    `scale` False: the graph's scale factor is calibrated and applied already."""
    import time

    from sensor_msgs.msg import Temperature
    from xyt_calibration.self_calib import CalibrationClient

    nan = math.nan
    node.create_subscription(Temperature, "/xyt/sim/temperature",
                             lambda m: temps.append(m.temperature), 10)  # fmt: skip
    client = client if client is not None else CalibrationClient(node)

    def run(kind: str, **fields: object) -> object:
        status, result = client.run(kind, client.goal(kind, **fields), None, 3600.0)
        if status != 4:  # GoalStatus.STATUS_SUCCEEDED
            raise RuntimeError(f"{kind}: {result.message}")
        return result

    cycles = _cycles(args)
    if scale:
        run("scale", repetitions=SMOKE["scale_repetitions"] if args.smoke else 5, apply=True)
    # the model a cell would re-anchor: the extended one (the plain one's own error,
    # 1.2 um cold on budget seed 2, would hide what the re-anchor restores)
    if not set_parameter(parameter_client(node, "calibration_node"), "error_model",
                         DRIFT_ERROR_MODEL):  # fmt: skip
        raise RuntimeError(f"calibration_node refused error_model {DRIFT_ERROR_MODEL}")
    out["error_model"] = DRIFT_ERROR_MODEL
    run("classical", measurements=_extended_measurements(args), apply=True)
    cold_t = temps[-1] if temps else nan
    out["cold_AP_um"] = run("validate", model="classical", cycles=cycles).ap_max_m * 1e6
    if not set_parameter(parameter_client(node, "sim_stage"), "warmup_now", True):
        raise RuntimeError("sim_stage refused warmup_now")
    constant = SMOKE["warmup_time_constant_s"] if args.smoke else 60.0
    deadline = time.monotonic() + 2 * 10 * constant / args.time_scale + 60.0
    while not (temps and temps[-1] - cold_t >= 0.99) and time.monotonic() < deadline:
        time.sleep(0.5)  # a benchmark: waits for the simulated warm-up to end
    out["after_K"] = (temps[-1] - cold_t) if temps else nan
    out["plain_AP_um"] = run("validate", model="classical", cycles=cycles).ap_max_m * 1e6
    re = run("reanchor", apply=True)
    out["reanchor_sim_s"], out["reanchor_poses"] = re.bench_s, int(re.poses)
    out["reanchor_bench_s"] = reanchor_bench_s(re)
    out["reanchor_tip_shift_um"] = re.tip_shift_m * 1e6
    out["reanchor_tip_sigma_um"] = re.tip_shift_sigma_m * 1e6
    out["reanchored_AP_um"] = run("validate", model="classical", cycles=cycles).ap_max_m * 1e6
    print(
        f"drift: dT {out['after_K']:+.3f} K after the calibration: AP cold "
        f"{out['cold_AP_um']:.3f} um, plain {out['plain_AP_um']:.3f} um, re-anchored "
        f"{out['reanchored_AP_um']:.3f} um ({re.poses} poses, "
        f"{out['reanchor_bench_s']:.1f} s bench, {re.bench_s:.1f} s simulated)"
    )


def _cycles(args: argparse.Namespace) -> int:
    return SMOKE["cycles"] if args.smoke else 5 if args.quick else 30


def _extended_measurements(args: argparse.Namespace) -> int:
    return SMOKE["extended_measurements"] if args.smoke else EXTENDED_MEASUREMENTS


class ErrorModelSwitch:
    """Sets calibration_node's error_model parameter before the steps of ERROR_MODEL_BEFORE."""

    def __init__(self) -> None:
        self.client = None
        self.log: list[str] = []

    def attach(self, node: object) -> None:
        self.client = parameter_client(node, "calibration_node")

    def before(self, step: str) -> None:
        value = ERROR_MODEL_BEFORE.get(step)
        if value is None or self.client is None:
            return
        ok = set_parameter(self.client, "error_model", value)
        self.log.append(f"{step}: error_model = {value} ({'set' if ok else 'REFUSED'})")


def _rms_error_m(result: object, metres_per_unit: float) -> float:
    """RMS distance attained − target over every point and cycle [m]."""
    err2 = [
        (a - p.target_a) ** 2 + (b - p.target_b) ** 2
        for p in result.points
        for a, b in zip(p.attained_a, p.attained_b, strict=True)
    ]
    return math.sqrt(sum(err2) / len(err2)) * metres_per_unit if err2 else math.nan


def _test_point_distance_um(steps: dict, name: str) -> float:
    """Smallest joint-space distance [µm] from a test point's joints to an identification pose
    at the same Θ (the self-calibration's and the classical datasets)."""
    import numpy as np
    from xyt_core.records.dataset import read_dataset

    step = steps.get(name)
    if step is None or not step.ok:
        return math.nan
    val = read_dataset(step.result.dataset_path)
    val = val.select(val.sequence == "validate")
    poses = []
    for name, method in (("self", "self"), ("classical", "classical"),
                         ("classical-extended", "classical")):  # fmt: skip
        s = steps.get(name)
        if s is not None and s.ok:
            d = read_dataset(s.result.dataset_path)
            d = d.select(d.sequence == method)
            poses.append(np.column_stack([d.x, d.y, d.theta]))
    if not poses or len(val.x) == 0:
        return math.nan
    ident = np.concatenate(poses)
    best = math.inf
    for x, y, t in zip(val.x, val.y, val.theta, strict=True):
        same = np.abs(np.remainder(ident[:, 2] - t + math.pi, 2 * math.pi) - math.pi) < 1e-4
        if same.any():
            best = min(best, float(np.hypot(ident[same, 0] - x, ident[same, 1] - y).min()))
    return best * 1e6


def _rp_se_um(result: object) -> float:
    """Bootstrap standard error [µm] of a validation's largest RP (`rp_max_m`), from its
    attained positions (m in the robot frame, px in the image: scaled as rp_max_m is)."""
    import numpy as np
    from xyt_core.model.iso9283 import iso9283_repeatability, rp_max_standard_error

    sets = [np.column_stack([p.attained_a, p.attained_b]) for p in result.points]
    if not sets or any(len(a) < 2 for a in sets):
        return math.nan
    per_unit = result.rp_max_m / max(iso9283_repeatability(a) for a in sets)
    return rp_max_standard_error(sets) * per_unit * 1e6


def compensated_figures(steps: dict, out: dict) -> None:
    """`compensated` AP/RP and `predicted_over_measured` per model (module doc)."""
    out["compensated"], out["predicted_over_measured"] = {}, {}
    out["test_point_distance_um"], out["extended_terms"] = {}, []
    classical = steps.get("classical-extended")
    lam = classical.result.calibration.scale if classical is not None and classical.ok else 0.0
    if lam:
        out["extended_terms"] = sorted(
            {n.split(".")[0] for n in classical.result.calibration.term_names if "." in n}
            - {"base", "reference"}
        )
    print("\nCompensated validation (the same test points, extended model):")
    for model in ("self", "classical"):
        step = steps.get(f"validate-{model}-compensated")
        ok = step is not None and step.ok
        out["compensated"][model] = {
            "AP_um": step.result.ap_max_m * 1e6 if ok else math.nan,
            "RP_um": step.result.rp_max_m * 1e6 if ok else math.nan,
        }
        out["test_point_distance_um"][model] = _test_point_distance_um(steps, f"validate-{model}")
        plain = steps.get(f"validate-{model}")
        if ok and plain is not None and plain.ok:
            # RP is an estimate too: "no worse" means within twice the difference's SE
            se = math.hypot(_rp_se_um(plain.result), _rp_se_um(step.result))
            out["compensated"][model]["RP_difference_se_um"] = se
            out["compensated"][model]["RP_no_worse_within_2_se"] = bool(
                step.result.rp_max_m * 1e6 <= plain.result.rp_max_m * 1e6 + 2.0 * se
            )
        ratio = math.nan
        if ok:
            per_unit = 1.0 if step.result.frame == "robot" else lam
            # the measured error has the centroid's noise, the tool tip's σ does not
            noise = step.result.centroid_sigma_px * lam  # [m] per image axis (measured)
            out["compensated"][model]["centroid_sigma_px"] = step.result.centroid_sigma_px
            predicted = [
                math.sqrt(p.predicted_sigma_m**2 + 2 * noise**2) for p in step.result.points
            ]
            ratio = (sum(predicted) / len(predicted)) / _rms_error_m(step.result, per_unit)
            print(
                f"  {model:<9} AP {out['compensated'][model]['AP_um']:.3f} um, RP "
                f"{out['compensated'][model]['RP_um']:.3f} um (difference from plain's SE "
                f"{out['compensated'][model].get('RP_difference_se_um', math.nan):.3f} um); "
                "predicted sigma per point "
                + ", ".join(f"{p.predicted_sigma_m * 1e6:.3f}" for p in step.result.points)
                + f" um; centroid noise {step.result.centroid_sigma_px:.4f} px (measured); "
                f"predicted/measured {ratio:.2f}; nearest identification pose "
                f"{out['test_point_distance_um'][model]:.1f} um"
            )
        else:
            print(f"  {model:<9} not run")
        out["predicted_over_measured"][model] = ratio
    print(f"  extended terms kept: {out['extended_terms']}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--error-budget", default="ideal", metavar="NAME|FILE")
    parser.add_argument("--budget-seed", type=int, default=0, metavar="N")
    parser.add_argument("--time-scale", type=float, default=4.0, help="simulated s per real s")
    parser.add_argument("--quick", action="store_true", help="24 poses, 300 measurements, 5 cycles")
    parser.add_argument(
        "--smoke", action="store_true", help="the test suite's short mode: tiny sizes"
    )
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--drift-only", action="store_true",
                        help="only the drift graph (the `drift` key)")  # fmt: skip
    args = parser.parse_args(argv)
    if args.drift_only:
        drift = drift_figures(args)
        print(json.dumps({"error_budget": args.error_budget, "budget_seed": args.budget_seed,
                          "drift": drift}, allow_nan=True))  # fmt: skip
        return 0 if math.isfinite(drift["reanchored_AP_um"]) else 1
    cycles = _cycles(args)
    poses, step_deg, measurements = (24, 15.0, 300) if args.quick else (72, 5.0, 1081)
    if args.smoke:
        poses, step_deg = SMOKE["poses"], SMOKE["theta_step_deg"]
        measurements = SMOKE["measurements"]
    workdir = args.workdir or Path(tempfile.mkdtemp(prefix="xyt-bench-accuracy-"))
    workdir.mkdir(parents=True, exist_ok=True)
    shared = SharedDrift(args, workdir) if args.smoke else None
    config = DemoConfig(
        time_scale=args.time_scale,
        poses=poses,
        theta_step_deg=step_deg,
        measurements=measurements,
        cycles=cycles,
        scale_repetitions=SMOKE["scale_repetitions"] if args.smoke else 5,
        workdir=workdir,
        error_budget=str(shared.budget) if shared is not None else args.error_budget,
        budget_seed=args.budget_seed,
        extra_steps=[
            ("classical-extended", "classical", {"measurements": _extended_measurements(args)}),
            *(
                (f"validate-{m}-compensated", "validate", {"model": m, "cycles": cycles})
                for m in ("self", "classical")
            ),
        ],
    )
    terms = ErrorTerms()
    switch = ErrorModelSwitch()
    marks: dict[str, tuple[float, float]] = {}

    def on_node(node: object) -> None:
        terms.attach(node)
        switch.attach(node)

    steps, truth, report, workdir = run_demo(
        config,
        say=print,
        progress=False,
        on_node=on_node,
        on_step=switch.before,
        after=shared.after if shared is not None else None,
    )
    print("\n".join(switch.log))
    print("\n".join(summary_lines(steps, truth, config.time_scale)))
    print(f"report: {report}")

    out: dict[str, object] = {
        "error_budget": args.error_budget,
        "budget_seed": args.budget_seed,
        "plain": {},
        "bench_s": float(sum(s.sim_s for s in steps.values())),
        "self_vs_classical_sigma": {"L": math.nan, "tau": math.nan},
    }
    for model in ("self", "classical"):
        step = steps.get(f"validate-{model}")
        if step is not None and step.ok:
            out["plain"][model] = {
                "AP_um": step.result.ap_max_m * 1e6,
                "RP_um": step.result.rp_max_m * 1e6,
            }
        else:
            out["plain"][model] = {"AP_um": math.nan, "RP_um": math.nan}
    self_step, classical_step = steps.get("self"), steps.get("classical")
    calibrations = {}
    if self_step is not None and self_step.ok and classical_step is not None and classical_step.ok:
        a, b = self_step.result.calibration, classical_step.result.calibration
        out["self_vs_classical_sigma"] = {
            "L": sigma_difference(a, b, "length"),
            "tau": sigma_difference(a, b, "tau"),
        }
        for method, msg in (("self", a), ("classical", b)):
            names = list(msg.parameter_names)
            calibrations[method] = {
                n: [float(getattr(msg, n)), float(msg.std_dev[i])] for i, n in enumerate(names)
            }
    compensated_figures(steps, out)
    # Ground truth of the error terms at each step's end (the step ran from end - sim_s).
    print("\nError terms (ground truth) at the end of each step:")
    thermal = {}
    if terms.samples:
        t = terms.samples[0][0]
        for name, step in steps.items():
            t += step.sim_s
            marks[name] = (t - step.sim_s, t)
        for name, (t0, t1) in marks.items():
            start, end = terms.near(t0), terms.near(t1)
            thermal[name] = {k: end.get(k, math.nan) for k in SHOWN}
            thermal[name]["t_s"] = end.get("t_s", math.nan)
            nan = math.nan
            print(
                f"  {name:<18} t {start.get('t_s', nan):7.0f} -> {end.get('t_s', nan):7.0f} s"
                f"  dT {start.get('delta_t_k', nan):+.3f} -> {end.get('delta_t_k', nan):+.3f} K"
                f"  camera drift ({end.get('camera_drift_x_m', nan) * 1e6:+.3f}, "
                f"{end.get('camera_drift_y_m', nan) * 1e6:+.3f}) um"
                f"  tool drift ({end.get('tool_drift_x_m', nan) * 1e6:+.3f}, "
                f"{end.get('tool_drift_y_m', nan) * 1e6:+.3f}) um"
            )
    else:
        print("  (none received)")
    out.update(
        time_scale=config.time_scale,
        quick=bool(args.quick),
        smoke=bool(args.smoke),
        workdir=str(workdir),
        steps={
            n: {"sim_s": s.sim_s, "wall_s": s.wall_s, "frames": s.frames, "ok": s.ok}
            for n, s in steps.items()
        },
        truth=truth,
        calibrations=calibrations,
        thermal=thermal,
    )
    out["drift"] = shared.out if shared is not None else drift_figures(args)
    # the contract's keys first, and the last line: the machine-readable result
    print(json.dumps(out, allow_nan=True))
    complete = len(steps) == 5 + len(config.extra_steps)
    return 0 if complete and all(s.ok for s in steps.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

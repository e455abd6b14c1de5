"""The main job: commission the simulated micropositioner, end to end (`demo`).

Brings up the simulated graph (sim_stage, sim_camera, vision_node, calibration_node)
as processes, on the ``bench`` error budget by default (``--error-budget ideal`` for the
kinematic model's errors alone), and sends calibration_node's Commission goal, the
command a user runs on a new bench (``calibrate commission``): reference where needed,
scale factor (eq. 7), self-calibration (II-B), ISO 9283 validation of the self model,
classical calibration (II-C; designed, extended error model), validation of the
classical model, the better one made active (``xyt_core.protocol.commissioning``). Prints
a bar per step with its ETA, each step's bench seconds, the identified parameters beside
the simulator's truth and the paper's values, AP / RP of both models (plain and
compensated) beside the paper's figures, the verdict and the report.

`run_demo` is the paper protocol step by step, one action per step (scale, self,
classical, both validations, then `DemoConfig.extra_steps`): the benchmarks'
(benchmarks/calibration_sim.py, accuracy.py) fixed sequence.

Note on the truth of u0, v0: the simulated encoders read the motor side of the
stages, which leads the platform by half the backlash in the direction of
motion. Every sequence approaches its poses moving +X, +Y, so the readings are
offset by a constant (b/2, b/2); the self-calibration's fixed point absorbs it,
the classical calibration's image offset w0 too. The "encoder frame" truth of
u0, v0 printed beside the simulator's accounts for it.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from xyt_common.ros_domain import claim_domain_id
from xyt_core.model.paper import (
    CLASSICAL_MEASUREMENTS,
    PAPER_AP_UM,
    PAPER_CAMERA,
    PAPER_FIGURES,
    PAPER_RP_UM,
    SELF_CALIBRATION_POSES,
    SELF_CALIBRATION_STEP_RAD,
)
from xyt_core.model.parameters import PARAMETERS
from xyt_sim.truth import encoder_frame_truth

TRUTH_PARAMETERS = {
    "sim_stage": {
        "true_gamma": "gamma",
        "true_length": "length",
        "true_tau": "tau",
        "backlash": "backlash",
    },  # fmt: skip
    "sim_camera": {
        "scale": "scale",
        "zeta": "zeta",
        "u0": "u0",
        "v0": "v0",
        "frame_rate": "frame_rate",
    },  # fmt: skip
}


@dataclass
class StepOutcome:
    """One action of the run, as seen from outside the node."""

    kind: str
    status: int
    result: Any
    wall_s: float
    sim_s: float  # whole goal, simulated clock
    collect_sim_s: float  # until identification started (= sim_s when none)
    frames: int  # centroids published during the goal
    measurements: int  # Measurement messages published during the goal

    @property
    def ok(self) -> bool:
        from action_msgs.msg import GoalStatus

        return self.status == GoalStatus.STATUS_SUCCEEDED


@dataclass
class GraphObserver:
    """Counts centroids and measurements and tracks the simulated clock."""

    node: Any
    centroids: int = 0
    measurements: int = 0
    identify_started: float | None = None
    _lock: threading.Lock = field(default_factory=threading.Lock)

    def __post_init__(self) -> None:
        from xyt_interfaces.msg import Centroid, Measurement

        self.node.create_subscription(Centroid, "/xyt/centroid", self._on_centroid, 50)
        self.node.create_subscription(
            Measurement, "/xyt_calibration/measurements", self._on_measurement, 200
        )

    def _on_centroid(self, _msg: Any) -> None:
        with self._lock:
            self.centroids += 1

    def _on_measurement(self, _msg: Any) -> None:
        with self._lock:
            self.measurements += 1

    def sim_now(self) -> float:
        return self.node.get_clock().now().nanoseconds * 1e-9

    def counts(self) -> tuple[int, int]:
        with self._lock:
            return self.centroids, self.measurements


def run_step(
    client: Any,
    observer: GraphObserver,
    kind: str,
    fields: dict[str, Any],
    on_feedback: Callable[[Any], None] | None = None,
    timeout: float | None = None,
) -> StepOutcome:
    """Send one goal; measure it on the simulated clock and count frames and samples."""
    marks: dict[str, float] = {}

    def feedback(fb: Any) -> None:
        if getattr(fb, "stage", "") == "identify" and "identify" not in marks:
            marks["identify"] = observer.sim_now()
        if on_feedback is not None:
            on_feedback(fb)

    c0, m0 = observer.counts()
    t0, s0 = time.monotonic(), observer.sim_now()
    status, result = client.run(kind, client.goal(kind, **fields), feedback, timeout)
    s1 = observer.sim_now()
    c1, m1 = observer.counts()
    return StepOutcome(
        kind,
        status,
        result,
        time.monotonic() - t0,
        s1 - s0,
        marks.get("identify", s1) - s0,
        c1 - c0,
        m1 - m0,
    )


def read_truth(node: Any, timeout: float = 10.0) -> dict[str, float]:
    """The simulator's true parameters, from the sim_stage and sim_camera ROS parameters."""
    from rcl_interfaces.srv import GetParameters

    truth: dict[str, float] = {}
    for owner, names in TRUTH_PARAMETERS.items():
        client = node.create_client(GetParameters, f"/{owner}/get_parameters")
        try:
            if not client.wait_for_service(timeout_sec=timeout):
                raise RuntimeError(f"/{owner}/get_parameters not available")
            done = threading.Event()
            future = client.call_async(GetParameters.Request(names=list(names)))
            future.add_done_callback(lambda _f, done=done: done.set())
            if not done.wait(timeout):
                raise RuntimeError(f"/{owner}/get_parameters did not answer")
            for name, value in zip(names, future.result().values, strict=True):
                truth[names[name]] = float(value.double_value)
        finally:
            node.destroy_client(client)
    return truth


# -- tables ------------------------------------------------------------------------------------


#: digits shown of each parameter (units and scales: xyt_core.model.parameters)
_DIGITS = {"gamma": 4, "length": 3, "tau": 3, "zeta": 4, "u0": 3, "v0": 3, "scale": 5}


def parameter_rows(
    method: str, msg: Any, truth: dict[str, float], encoder: dict[str, float]
) -> list[list[str]]:
    """Rows: parameter, identified ± σ, truth, error/σ (encoder-frame truth), paper."""
    rows = []
    for i, name in enumerate(msg.parameter_names):
        unit, f, d = PARAMETERS[name].display_unit, PARAMETERS[name].display_factor, _DIGITS[name]
        value, sigma = getattr(msg, name), msg.std_dev[i]
        true = truth.get(name, math.nan)
        z = (value - true) / sigma if sigma > 0 else math.nan
        z_enc = (value - encoder.get(name, true)) / sigma if sigma > 0 else math.nan
        paper = PAPER_FIGURES[method].get(name, math.nan)
        ztext = f"{z:+.2f}"
        if name in ("u0", "v0"):
            ztext += f" ({z_enc:+.2f} enc.)"
        rows.append(
            [
                f"{name} [{unit}]",
                f"{value * f:.{d}f} ± {sigma * f:.{d}f}",
                f"{true * f:.{d}f}",
                ztext,
                f"{paper * f:.{d}f}",
            ]
        )
    return rows


def format_table(header: list[str], rows: list[list[str]]) -> str:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    line = "  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True))
    out = [line, "  ".join("-" * w for w in widths)]
    out += ["  ".join(str(c).ljust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(out)


# -- the combined report -------------------------------------------------------------------------


def combined_report(root: Path, truth: dict[str, float], steps: dict[str, StepOutcome]) -> Path:
    """One report folder gathering every step (datasets, calibrations, plots, summary)."""
    from xyt_common.calibration_msg import calibration_from_msg
    from xyt_core.model.iso9283 import ValidationSummary, iso9283_summary
    from xyt_core.model.kinematics import ScaleFactor
    from xyt_core.records.dataset import read_dataset
    from xyt_core.records.report import RunReport

    report = RunReport(root, "demo", truth={k: v for k, v in truth.items() if k in _DIGITS})
    scale = steps.get("scale")
    if scale is not None and scale.ok:
        r = scale.result
        report.add_dataset(r.dataset_path)
        sides = max(r.measurements - 1, 0)  # increments between consecutive corners
        report.add_scale(
            ScaleFactor(
                r.scale,
                r.scale_std,
                r.scale_x,
                math.nan,
                r.scale_y,
                math.nan,
                (sides + 1) // 2,
                sides // 2,
            ),  # fmt: skip
            r.measurements,
            r.dataset_path,
        )
    for method in ("self", "classical"):
        step = steps.get(method)
        if step is None or not step.ok:
            continue
        cal = calibration_from_msg(step.result.calibration)
        data = read_dataset(step.result.dataset_path)
        data = data.select(data.sequence == method)
        if method == "classical":
            data = data.select(data.has_centroid)
        report.add_dataset(step.result.dataset_path)
        report.add_calibration(cal, data.x, data.y, data.theta, data.u, data.v)
    for model in ("self", "classical"):
        step = steps.get(f"validate-{model}")
        if step is None or not step.ok:
            continue
        r = step.result
        commanded = np.array([(p.target_a, p.target_b) for p in r.points])
        attained = [np.column_stack([p.attained_a, p.attained_b]) for p in r.points]
        lam = 1.0
        if r.frame == "image":
            classical = steps.get("classical")
            lam = classical.result.calibration.scale if classical else truth["scale"]
        report.add_dataset(r.dataset_path)
        report.add_validation(
            ValidationSummary(model, r.frame, iso9283_summary(commanded, attained), lam)
        )
    notes = [
        f"- {name}: {step.result.report_path or '—'} ({step.wall_s:.0f} s wall, "
        f"{step.sim_s:.0f} s simulated, {step.frames} frames)"
        for name, step in steps.items()
    ]
    report.add_note("steps", "Steps (each with its own report)", "\n".join(notes), order=8)
    report.add_note(
        "encoder",
        "Truth of u0, v0",
        "The encoders read the motor side, half the backlash ahead of the platform in "
        "the direction of motion; every pose is approached moving +X, +Y, so the readings "
        "are offset by a constant (b/2, b/2), which the classical image offset absorbs. "
        f"Encoder-frame truth: u0 = {encoder_frame_truth(truth)['u0']:.3f} px, "
        f"v0 = {encoder_frame_truth(truth)['v0']:.3f} px "
        f"(backlash {truth.get('backlash', 0.0) * 1e6:.2f} µm).",
        order=9,
    )
    report.write_summary()
    return report.path


# -- the run -------------------------------------------------------------------------------------


#: a step's goal fields, or a function of the steps so far giving them
StepFields = dict[str, Any] | Callable[[dict[str, Any]], dict[str, Any]]


@dataclass
class DemoConfig:
    """Sizes of the run (paper defaults) and the simulation's speed."""

    time_scale: float = 4.0
    poses: int = SELF_CALIBRATION_POSES
    theta_step_deg: float = math.degrees(SELF_CALIBRATION_STEP_RAD)
    measurements: int = CLASSICAL_MEASUREMENTS
    cycles: int = 30
    scale_repetitions: int = 5
    seed: int = 0
    workdir: Path | None = None
    graph_params: dict[str, dict[str, Any]] = field(default_factory=dict)
    step_timeout: float = 3600.0
    error_budget: str = "ideal"  # the simulated bench's error budget (name or YAML file)
    budget_seed: int = 0  # which bench of the budget's make
    private_domain: bool = True  # own ROS domain, so no other graph interferes
    #: steps after the protocol, each (name, kind, goal fields or fields(steps so far) -> goal
    #: fields); run whatever the one before gave, a failure does not end the demo (e.g. the
    #: designed runs of benchmarks/calibration_sim.py, the compensated ones of accuracy.py)
    extra_steps: Sequence[tuple[str, str, StepFields]] = ()


def run_demo(
    config: DemoConfig,
    say: Callable[[str], None] = print,
    progress: bool = True,
    on_node: Callable[[Any], None] | None = None,
    on_step: Callable[[str], None] | None = None,
    after: Callable[[Any, Any], None] | None = None,
) -> tuple[dict[str, StepOutcome], dict[str, float], Path, Path]:
    """Bring up the graph, run the paper protocol one action per step (the benchmarks'
    sequence); returns (steps, truth, report path, workdir).

    on_node(node): called with the demo's (spun, sim-time) node before the first step,
    e.g. to subscribe to the simulator's ground truth (benchmarks/accuracy.py);
    on_step(name): called before each step (e.g. to set a node parameter);
    after(node, client): called after the last step with the node and its CalibrationClient
    (its action clients discovered long before), before the graph stops: more work on the
    same graph (benchmarks/accuracy.py's short mode runs its drift steps so)."""
    from rclpy.signals import SignalHandlerOptions

    from xyt_calibration.self_calib import (
        ACTIONS,
        CalibrationClient,
        ProgressBar,
        feedback_detail,
        sim_params,
    )
    from xyt_calibration.sim_graph import SimGraph, graph_node

    workdir = config.workdir or Path(tempfile.mkdtemp(prefix="xyt-demo-"))
    workdir.mkdir(parents=True, exist_ok=True)
    if config.private_domain:
        claim_domain_id()  # the simulated graph must never reach a real bench
    params = sim_params(workdir)
    for node_name, values in config.graph_params.items():
        params.setdefault(node_name, {}).update(values)
    graph = SimGraph(
        time_scale=config.time_scale,
        params=params,
        log_dir=workdir / "logs",
        error_budget=config.error_budget,
        budget_seed=config.budget_seed,
    )
    steps: dict[str, StepOutcome] = {}
    say(
        f"starting the simulated graph (time scale {config.time_scale:g}, ROS domain "
        f"{os.environ.get('ROS_DOMAIN_ID', '0')}, error budget {config.error_budget} seed "
        f"{config.budget_seed}); files in {workdir}"
    )
    # Ctrl-C arrives as KeyboardInterrupt with the context alive (goal cancelled).
    init = {"signal_handler_options": SignalHandlerOptions.NO}
    with graph_node(graph, f"xyt_demo_{os.getpid()}", init=init) as node:
        observer = GraphObserver(node)
        truth = read_truth(node)
        client = CalibrationClient(node)
        if on_node is not None:
            on_node(node)
        plan = [
            ("scale", "scale", {"repetitions": config.scale_repetitions, "apply": True}),
            (
                "self",
                "self",
                {
                    "poses": config.poses,
                    "theta_step": math.radians(config.theta_step_deg),
                    "seed": config.seed,
                    "apply": True,
                },
            ),
            (
                "classical",
                "classical",
                {"measurements": config.measurements, "seed": config.seed, "apply": False},
            ),
            ("validate-self", "validate", {"model": "self", "cycles": config.cycles}),
            ("validate-classical", "validate", {"model": "classical", "cycles": config.cycles}),
        ]
        extra = {name for name, _, _ in config.extra_steps}
        for name, kind, fields in [*plan, *config.extra_steps]:
            if on_step is not None:
                on_step(name)
            if callable(fields):
                fields = fields(steps)
            bar = ProgressBar(f"{name:<18}") if progress else None

            def on_feedback(fb: Any, bar: ProgressBar | None = bar, kind: str = kind) -> None:
                if bar is not None:
                    bar.update(float(fb.progress), feedback_detail(kind, fb))

            try:
                step = run_step(client, observer, kind, fields, on_feedback, config.step_timeout)
            finally:
                if bar is not None:
                    bar.close()
            steps[name] = step
            state = "done" if step.ok else f"FAILED: {step.result.message}"
            say(
                f"{ACTIONS[kind][0]:<18} {state} ({step.wall_s:.0f} s wall, "
                f"{step.sim_s:.0f} s simulated, {step.frames} frames)"
            )
            if not step.ok and name not in extra:
                break
        if after is not None:
            after(node, client)
    # after the graph stopped: its four processes no longer compete with the plots' rendering
    report = combined_report(workdir / "reports", truth, steps)
    return steps, truth, report, workdir


def summary_lines(
    steps: dict[str, StepOutcome], truth: dict[str, float], time_scale: float = 1.0
) -> list[str]:
    """The tables printed at the end: parameters vs truth and paper; AP / RP vs paper."""
    encoder = encoder_frame_truth(truth)
    lines = []
    scale = steps.get("scale")
    if scale is not None and scale.ok:
        lines.append(
            f"Scale factor: λ = {scale.result.scale * 1e6:.5f} ± "
            f"{scale.result.scale_std * 1e6:.5f} µm/px (truth {truth['scale'] * 1e6:.5f}, "
            f"paper {PAPER_CAMERA.scale * 1e6:.4f})"
        )
    for method in ("self", "classical"):
        step = steps.get(method)
        if step is None or not step.ok:
            continue
        msg = step.result.calibration
        lines += [
            "",
            f"{'Self' if method == 'self' else 'Classical'} calibration "
            f"({msg.measurement_count} measurements, {step.collect_sim_s:.0f} s simulated):",
            format_table(
                ["parameter", "identified ± σ", "truth", "error/σ", "paper"],
                parameter_rows(method, msg, truth, encoder),
            ),
        ]
    rows = []
    for model in ("self", "classical"):
        step = steps.get(f"validate-{model}")
        if step is None or not step.ok:
            continue
        rows.append(
            [
                model,
                step.result.frame,
                f"{step.result.ap_max_m * 1e6:.3f}",
                f"{PAPER_AP_UM[model]:g}",
                f"{step.result.rp_max_m * 1e6:.3f}",
                f"{PAPER_RP_UM[model]:g}",
            ]
        )
    if rows:
        lines += [
            "",
            "ISO 9283 validation (largest over the 5 test points):",
            format_table(["model", "frame", "AP [µm]", "paper AP", "RP [µm]", "paper RP"], rows),
        ]
    lines += [
        "",
        "error/σ of u0, v0: against the camera's truth, and (enc.) against the truth of the",
        "model the joints see (the encoders lead the platform by half the backlash).",
    ]
    if time_scale > 1.0:
        lines.append(
            f"Durations are on the simulated clock at {time_scale:g}x real time: each wall-clock "
            f"millisecond the graph spends passing a message counts {time_scale:g} ms "
            "(benchmarks/calibration_sim.py measures at 1x)."
        )
    return lines


@dataclass
class CommissionDemo:
    """What one commissioning of the simulated bench gave."""

    status: int
    result: Any  # Commission.Result
    truth: dict[str, float]
    workdir: Path
    wall_s: float
    sim_s: float

    @property
    def ok(self) -> bool:
        from action_msgs.msg import GoalStatus

        return self.status == GoalStatus.STATUS_SUCCEEDED


def run_commission_demo(
    config: DemoConfig,
    goal_fields: dict[str, Any],
    say: Callable[[str], None] = print,
    progress: bool = True,
    on_feedback: Callable[[Any], None] | None = None,
) -> CommissionDemo:
    """Bring up the graph (`config`'s time scale, budget, workdir) and send one Commission
    goal with `goal_fields`; with `on_feedback`, each feedback goes there too."""
    from rclpy.signals import SignalHandlerOptions

    from xyt_calibration.commission_cli import StepBars
    from xyt_calibration.self_calib import CalibrationClient, ProgressBar, sim_params
    from xyt_calibration.sim_graph import SimGraph, graph_node

    workdir = config.workdir or Path(tempfile.mkdtemp(prefix="xyt-demo-"))
    workdir.mkdir(parents=True, exist_ok=True)
    if config.private_domain:
        claim_domain_id()  # the simulated graph must never reach a real bench
    params = sim_params(workdir)
    for node_name, values in config.graph_params.items():
        params.setdefault(node_name, {}).update(values)
    graph = SimGraph(time_scale=config.time_scale, params=params, log_dir=workdir / "logs",
                     error_budget=config.error_budget, budget_seed=config.budget_seed)  # fmt: skip
    say(
        f"starting the simulated graph (time scale {config.time_scale:g}, ROS domain "
        f"{os.environ.get('ROS_DOMAIN_ID', '0')}, error budget {config.error_budget} seed "
        f"{config.budget_seed}); files in {workdir}"
    )
    init = {"signal_handler_options": SignalHandlerOptions.NO}
    with graph_node(graph, f"xyt_demo_{os.getpid()}", init=init) as node:
        observer = GraphObserver(node)
        truth = read_truth(node)
        client = CalibrationClient(node)
        bars = StepBars(ProgressBar) if progress else None

        def feedback(fb: Any) -> None:
            if bars is not None:
                bars.update(fb)
            if on_feedback is not None:
                on_feedback(fb)

        t0, s0 = time.monotonic(), observer.sim_now()
        try:
            status, result = client.run("commission", client.goal("commission", **goal_fields),
                                        feedback, config.step_timeout)  # fmt: skip
        finally:
            if bars is not None:
                bars.close()
        return CommissionDemo(status, result, truth, workdir, time.monotonic() - t0,
                              observer.sim_now() - s0)  # fmt: skip


def commission_lines(demo: CommissionDemo, time_scale: float = 1.0) -> list[str]:
    """Each step's bench seconds, both models against the truth and the paper, AP / RP of
    both (plain / compensated) beside the paper's, and the verdict."""
    from xyt_common.calibration_msg import calibration_to_msg
    from xyt_core.records.calibration import CalibrationFileError, read_calibration

    from xyt_calibration.commission_cli import describe_commission, read_record_file

    truth, result = demo.truth, demo.result
    encoder = encoder_frame_truth(truth)
    record = read_record_file(result.record_path).get("steps", {})
    lines = describe_commission(result)
    for method in ("self", "classical"):
        step = record.get("validate-self" if method == "self" else method, {})
        path = step.get("calibration_path", "")
        try:
            msg = calibration_to_msg(read_calibration(path)) if path else None
        except CalibrationFileError:
            msg = None
        if msg is None:
            continue
        lines += [
            "",
            f"{'Self' if method == 'self' else 'Classical'} calibration "
            f"({msg.measurement_count} measurements):",
            format_table(
                ["parameter", "identified ± σ", "truth", "error/σ", "paper"],
                parameter_rows(method, msg, truth, encoder),
            ),  # fmt: skip
        ]
    rows = []
    for model in ("self", "classical"):
        v = record.get(f"validate-{model}", {})
        if not math.isfinite(v.get("ap_m", math.nan)):
            continue
        rows.append([
            model, "compensated" if v.get("compensated") else "plain",
            f"{v['ap_m'] * 1e6:.3f}", f"{PAPER_AP_UM[model]:g}",
            f"{v['rp_m'] * 1e6:.3f}", f"{PAPER_RP_UM[model]:g}",
        ])  # fmt: skip
    if rows:
        lines += [
            "",
            "ISO 9283 validation (largest over the 5 test points):",
            format_table(
                ["model", "model used", "AP [µm]", "paper AP", "RP [µm]", "paper RP"], rows
            ),  # fmt: skip
        ]
    lines += [
        "",
        "error/σ of u0, v0: against the camera's truth, and (enc.) against the truth of the",
        "model the joints see (the encoders lead the platform by half the backlash).",
        f"Wall time {demo.wall_s:.0f} s, simulated {demo.sim_s:.0f} s"
        + (f" at {time_scale:g}x real time" if time_scale != 1.0 else "")
        + ".",
    ]
    return lines


def main(argv: list[str] | None = None) -> int:
    """Entry point: `ros2 run xyt_calibration demo` (or `./run demo`)."""
    from rclpy.utilities import remove_ros_args

    raw = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog="demo",
        description="Commission the simulated XYTheta micropositioner (calibrate commission on "
        "the simulator): reference, scale factor, self-calibration, classical calibration "
        "(designed, extended model), ISO 9283 validation of both models, the better one active.",
    )
    parser.add_argument("--time-scale", type=float, default=4.0, help="simulated s per real s")
    parser.add_argument("--workdir", type=Path, help="where the store, data, reports go")
    parser.add_argument(
        "--error-budget", default="bench", metavar="NAME|FILE",
        help="the simulated bench's error budget: bench, ideal or a YAML file (bench)",
    )  # fmt: skip
    parser.add_argument(
        "--budget-seed", type=int, default=0, metavar="N",
        help="which bench of the budget's make (seed of its error shapes; 0)",
    )  # fmt: skip
    parser.add_argument(
        "--quick", action="store_true",
        help="24 poses at 15 deg, a 30 bench s classical design, 10 cycles",
    )  # fmt: skip
    from xyt_calibration import commission_cli

    commission_cli.add_arguments(parser)
    args = parser.parse_args(remove_ros_args(raw)[1:])
    if args.quick:
        args.poses, args.step_deg = args.poses or 24, args.step_deg or 15.0
        args.max_bench_s, args.cycles = args.max_bench_s or 30.0, 10
    config = DemoConfig(time_scale=args.time_scale, workdir=args.workdir,
                        error_budget=args.error_budget, budget_seed=args.budget_seed)  # fmt: skip
    from xyt_calibration.self_calib import GoalFailed
    from xyt_calibration.sim_graph import GraphError

    try:
        demo = run_commission_demo(config, commission_cli.commission_fields(args))
    except KeyboardInterrupt:
        print("\ndemo interrupted", file=sys.stderr)
        return 130
    except (GraphError, GoalFailed, RuntimeError) as exc:
        print(f"demo: {exc}", file=sys.stderr)
        return 1
    if not demo.ok:
        print(f"demo: commissioning failed: {demo.result.message}", file=sys.stderr)
    print("\n".join(commission_lines(demo, config.time_scale)))
    return 0 if demo.ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""calibrate (alias self_calib): the user's command; sends the calibration node's actions
and shows progress.

    calibrate [self] [--poses N] [--step-deg D] ...   SelfCalibrate (the default)
    calibrate self --design optimal --target-sigma length=20e-9   poses of an optimal design
    calibrate scale [--width UM] [--height UM]        CalibrateScale (eq. 7)
    calibrate classical [--measurements N]            ClassicalCalibrate
    calibrate self|classical ... --resume DATASET     resume an interrupted run from its dataset
    calibrate validate [--model self|classical]       Validate (ISO 9283)
    calibrate move robot|image A B [--theta DEG]      MoveToolTip
    calibrate reanchor [--poses N] [--no-apply]       Reanchor: re-estimate the drift (seconds)
    calibrate commission [--poses N] [--resume RECORD]  Commission: every step of a new bench,
                                                      the better validated model made active
    calibrate identify --dataset FILE|--bag BAG ...   offline identification (no ROS):
                                                      `identify_cli`, also ``identify``
    calibrate export-urdf [--calibration FILE] [-o FILE]   URDF of a calibration (no ROS)

``self_calib`` is the command's former name and stays an alias of it (the same entry
point; messages then name it so); ``self_calib --bag PATH [--method M] [--seed S]``, its
former spelling of offline re-identification, is ``calibrate identify --bag PATH``.

Prints a progress bar, then the identified parameters (µm, degrees, ± standard
deviation) and where the report is. Ctrl-C cancels the running goal cleanly (the
node stops the stages and keeps what was collected). ``--sim`` first brings up the
simulated graph (sim_stage, sim_camera, vision_node, calibration_node) as
processes, so the command works on a machine with nothing else running.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

#: the command's name; ALIASES: the names that run it too
PROG = "calibrate"
ALIASES = ("self_calib",)
SUBCOMMANDS = (
    "self", "scale", "classical", "validate", "move", "reanchor", "commission", "identify",
    "export-urdf",
)  # fmt: skip
ACTIONS = {
    "scale": ("CalibrateScale", "calibrate_scale"),
    "self": ("SelfCalibrate", "self_calibrate"),
    "classical": ("ClassicalCalibrate", "classical_calibrate"),
    "validate": ("Validate", "validate"),
    "move": ("MoveToolTip", "move_tool_tip"),
    "reanchor": ("Reanchor", "reanchor"),
    "commission": ("Commission", "commission"),
}
EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_CANCELLED = 0, 1, 2, 130
RESUME_HELP = (
    "resume the interrupted run whose dataset this is (a path in the node's data roots; "
    "relative: in its sessions folder): its samples are kept, only the rest is collected; "
    "give the interrupted run's other options again"
)


class GoalFailed(RuntimeError):
    """A goal was refused, aborted or not answered; the message says why."""


class CalibrationClient:
    """Action clients of the calibration node, on a node spun by a background executor.

    `run(kind, goal, feedback)` sends one goal and waits for its result; a
    KeyboardInterrupt while waiting cancels the goal and waits for it to end.
    """

    def __init__(self, node: Any, server_timeout: float = 30.0) -> None:
        from xyt_common.rclpy_fixes import SafeActionClient
        from xyt_interfaces import action

        self.node = node
        self.server_timeout = server_timeout
        self.types = {kind: getattr(action, name) for kind, (name, _) in ACTIONS.items()}
        self.clients = {
            kind: SafeActionClient(node, self.types[kind], f"/xyt_calibration/{topic}")
            for kind, (_, topic) in ACTIONS.items()
        }

    def goal(self, kind: str, **fields: Any) -> Any:
        """A goal message of the action `kind` with the given fields."""
        msg = self.types[kind].Goal()
        for key, value in fields.items():
            setattr(msg, key, value)
        return msg

    @staticmethod
    def _wait(future: Any, timeout: float | None, what: str, result_of: Any = None) -> Any:
        """A future's result, or with `result_of` (a goal handle) its result, re-asked for
        if the response is lost (`requests.wait_result`); GoalFailed on timeout."""
        from xyt_common.requests import RequestTimeout, wait_future, wait_result

        try:
            if result_of is not None:
                return wait_result(result_of, timeout, what, poll=0.1)
            return wait_future(future, timeout, what, poll=0.1)
        except RequestTimeout as exc:
            raise GoalFailed(str(exc)) from exc

    def run(
        self,
        kind: str,
        goal: Any,
        feedback: Callable[[Any], None] | None = None,
        timeout: float | None = None,
    ) -> tuple[int, Any]:
        """Send a goal, wait for the result: (GoalStatus code, result)."""
        client = self.clients[kind]
        if not client.wait_for_server(timeout_sec=self.server_timeout):
            raise GoalFailed(
                f"calibration node not found (no /xyt_calibration/{ACTIONS[kind][1]} within "
                f"{self.server_timeout:.0f} s): start it, or use --sim"
            )
        handle = self._wait(
            client.send_goal_async(
                goal, feedback_callback=lambda m: feedback and feedback(m.feedback)
            ),
            self.server_timeout,
            "goal response",
        )
        if not handle.accepted:
            raise GoalFailed(f"{ACTIONS[kind][0]} goal rejected")
        try:
            response = self._wait(None, timeout, "result", result_of=handle)
        except KeyboardInterrupt:
            print("\ncancelling (the stages stop, collected samples are kept) ...", file=sys.stderr)
            handle.cancel_goal_async()
            response = self._wait(None, 60.0, "result after cancel", result_of=handle)
        return response.status, response.result


class ProgressBar:
    """A one-line progress bar on stderr (plain lines when stderr is not a terminal)."""

    def __init__(self, label: str, stream: Any = None, width: int = 30) -> None:
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_text = ""
        self._last_time = 0.0

    def update(self, fraction: float, detail: str = "") -> None:
        fraction = min(max(fraction, 0.0), 1.0)
        filled = int(round(fraction * self.width))
        bar = "#" * filled + "." * (self.width - filled)
        text = f"{self.label} [{bar}] {fraction * 100:5.1f}% {detail}"
        if self.tty:
            self.stream.write("\r" + text.ljust(len(self._last_text)))
            self.stream.flush()
        elif time.monotonic() - self._last_time > 5.0 or fraction >= 1.0:
            self.stream.write(text + "\n")
            self._last_time = time.monotonic()
        self._last_text = text

    def close(self) -> None:
        if self.tty and self._last_text:
            self.stream.write("\n")
            self.stream.flush()


def feedback_detail(kind: str, fb: Any) -> str:
    """What the bar shows beside the percentage for one feedback message."""
    if kind in ("self", "classical") and fb.stage == "design":
        return "designed, predicted sigma " + predicted_text(fb.predicted_names, fb.predicted_sigma)
    if kind == "self":
        if fb.stage == "identify":
            return f"identify, cost {fb.cost:.4g}"
        return f"pose {fb.pose}/{fb.poses}, servo {fb.servo_iterations} it, {fb.servo_error:.2f} px"
    if kind == "classical":
        if fb.stage == "identify":
            return f"identify, cost {fb.cost:.4g}"
        return f"{fb.measurements} measurements"
    if kind == "scale":
        return f"{fb.measurements} corners"
    if kind == "validate":
        return f"point P{fb.point + 1}, cycle {fb.cycle + 1}"
    return fb.stage


def predicted_text(names: Any, sigma: Any) -> str:
    """'gamma 12.3 arcsec, length 16.2 nm, ...' of a design's predicted σ (SI in)."""
    units = {"length": (1e9, "nm"), "u0": (1e3, "mpx"), "v0": (1e3, "mpx")}
    parts = []
    for name, value in zip(names, sigma, strict=False):
        k, unit = units.get(name, (math.degrees(1.0) * 3600.0, "arcsec"))
        parts.append(f"{name} {value * k:.3g} {unit}")
    return ", ".join(parts)


def describe_bench(result: Any) -> list[str]:
    """Predicted σ (designed runs), bench seconds and frames per pose of a result."""
    lines = []
    if len(result.predicted_names):
        sigma = predicted_text(result.predicted_names, result.predicted_sigma)
        lines.append(
            f"  design: predicted sigma {sigma}, predicted {result.predicted_bench_s:.1f} bench s"
        )
    lines.append(
        f"  bench time {result.bench_s:.1f} s, {result.frames} frames, "
        f"{result.frames_per_pose:.2f} frames per pose"
    )
    return lines


def describe_calibration(msg: Any) -> list[str]:
    """Lines with each identified parameter in µm / degrees / px ± σ."""
    from xyt_core.model.parameters import format_parameter

    lines = []
    for i, name in enumerate(msg.parameter_names):
        sigma = msg.std_dev[i] if i < len(msg.std_dev) else math.nan
        lines.append("  " + format_parameter(name, getattr(msg, name), sigma))
    if math.isfinite(msg.scale):
        lines.append("  " + format_parameter("scale", msg.scale))
    lines.append(
        f"  residual RMS {msg.residual_rms_m * 1e6:.3f} µm, {msg.measurement_count} "
        f"measurements, identifiability: {msg.identifiability}"
    )
    return lines


def describe_result(kind: str, result: Any) -> list[str]:
    """What a successful goal's result means to a person."""
    lines: list[str] = []
    if kind in ("self", "classical"):
        lines.append(f"{'Self' if kind == 'self' else 'Classical'} calibration:")
        lines += describe_calibration(result.calibration)
        resumed = getattr(result, "poses_resumed", getattr(result, "measurements_resumed", 0))
        if resumed:
            lines.append(f"  {resumed} {'poses' if kind == 'self' else 'measurements'} resumed")
        lines += describe_bench(result)
    elif kind == "scale":
        lines.append(
            f"Scale factor: lambda = {result.scale * 1e6:.5f} ± {result.scale_std * 1e6:.5f} µm/px "
            f"(X {result.scale_x * 1e6:.5f}, Y {result.scale_y * 1e6:.5f}) "
            f"from {result.measurements} corners"
        )
    elif kind == "validate":
        unit, f = ("µm", 1e6) if result.frame == "robot" else ("px", 1.0)
        lines.append(f"ISO 9283 ({result.frame} frame):")
        for i, p in enumerate(result.points):
            lines.append(
                f"  P{i + 1} ({p.target_a * f:.1f}, {p.target_b * f:.1f}) {unit}: "
                f"AP {p.ap_m * 1e6:.3f} µm, RP {p.rp_m * 1e6:.3f} µm"
            )
        lines.append(
            f"  largest: AP {result.ap_max_m * 1e6:.3f} µm, RP {result.rp_max_m * 1e6:.3f} µm"
        )
    elif kind == "move":
        lines.append(
            f"joints x {result.x * 1e6:.2f} µm, y {result.y * 1e6:.2f} µm, "
            f"theta {math.degrees(result.theta):.3f} deg"
        )
        cov = list(getattr(result, "robot_covariance", []))
        if len(cov) == 4 and all(math.isfinite(v) for v in cov):
            sigma = math.sqrt(max(cov[0], 0.0)), math.sqrt(max(cov[3], 0.0))
            drift = ", drift compensated" if getattr(result, "drift_compensated", False) else ""
            lines.append(
                f"  predicted sigma x {sigma[0] * 1e6:.3f} µm, y {sigma[1] * 1e6:.3f} µm{drift}"
            )
        if result.measured:
            lines.append(
                f"  measured ({result.u:.2f}, {result.v:.2f}) px, "
                f"error {result.error_m * 1e6:.3f} µm"
            )
    elif kind == "commission":
        from xyt_calibration.commission_cli import describe_commission

        return describe_commission(result)
    elif kind == "reanchor":
        lines.append(
            f"Re-anchor ({result.poses} poses, {result.bench_s:.1f} s): tool tip shifted "
            f"{result.tip_shift_m * 1e6:.3f} ± {result.tip_shift_sigma_m * 1e6:.3f} µm; tool "
            f"{result.tool_drift_m * 1e6:.3f} ± {result.tool_drift_sigma_m * 1e6:.3f} µm, "
            f"image origin {result.image_drift_px:.3f} ± {result.image_drift_sigma_px:.3f} px; "
            f"residual {result.residual_rms_px:.3f} px"
        )
    if getattr(result, "report_path", ""):
        lines.append(f"Report: {result.report_path}")
    if getattr(result, "dataset_path", ""):
        lines.append(f"Dataset: {result.dataset_path}")
    return lines


def build_goal(client: CalibrationClient, args: argparse.Namespace) -> Any:
    """The goal message of the subcommand's arguments (SI units)."""
    kind = args.command
    if kind == "self":
        fields: dict[str, Any] = dict(
            poses=args.poses,
            theta_step=math.radians(args.step_deg),
            theta_start=math.radians(args.start_deg),
            tolerance=args.tolerance,
            seed=args.seed,
            apply=not args.no_apply,
            resume_dataset=args.resume or "",
        )
        if args.target is not None:
            fields.update(use_target=True, target_u=args.target[0], target_v=args.target[1])
        return client.goal("self", **fields, **design_fields(args))
    if kind == "scale":
        return client.goal(
            "scale",
            width=args.width * 1e-6,
            height=args.height * 1e-6,
            repetitions=args.repetitions,
            apply=not args.no_apply,
        )
    if kind == "classical":
        return client.goal(
            "classical",
            squares=args.squares,
            measurements=args.measurements,
            side=args.side * 1e-6,
            seed=args.seed,
            apply=not args.no_apply,
            resume_dataset=args.resume or "",
            **design_fields(args),
        )
    if kind == "validate":
        return client.goal(
            "validate", model=args.model, cycles=args.cycles, theta=math.radians(args.theta_deg)
        )
    if kind == "commission":
        from xyt_calibration.commission_cli import commission_fields

        return client.goal("commission", **commission_fields(args))
    if kind == "reanchor":
        fields = dict(
            poses=args.poses,
            theta_start=math.radians(args.start_deg),
            target_sigma=args.target_sigma_um * 1e-6,
            apply=not args.no_apply,
        )
        if args.target is not None:
            fields.update(use_target=True, target_u=args.target[0], target_v=args.target[1])
        return client.goal("reanchor", **fields)
    scale = 1e-6 if args.frame == "robot" else 1.0
    return client.goal(
        "move",
        frame=args.frame,
        a=args.a * scale,
        b=args.b * scale,
        theta=math.radians(args.theta_deg),
        measure=args.measure,
    )


def design_fields(args: argparse.Namespace) -> dict[str, Any]:
    """--design, --target-sigma NAME=VALUE (SI), --max-bench-s as goal fields."""
    names, values = [], []
    for item in args.target_sigma or []:
        name, sep, value = item.partition("=")
        try:
            if not sep:
                raise ValueError
            values.append(float(value))
        except ValueError:
            raise GoalFailed(f"--target-sigma wants NAME=VALUE (SI), got {item!r}") from None
        names.append(name.strip())
    return dict(
        design=args.design, target_sigma_names=names, target_sigma_values=values,
        max_bench_s=args.max_bench_s,
    )  # fmt: skip


def _design_arguments(p: argparse.ArgumentParser, what: str) -> None:
    p.add_argument(
        "--design", choices=("paper", "optimal"), default="",
        help=f"optimal: {what} chosen by optimal design from the active calibration (paper)",
    )  # fmt: skip
    p.add_argument(
        "--target-sigma", action="append", metavar="NAME=VALUE",
        help="--design optimal: requested sigma of a parameter, SI (rad, m, px); repeatable",
    )  # fmt: skip
    p.add_argument(
        "--max-bench-s", type=float, default=0.0, help="--design optimal: bench time budget [s]"
    )


def parser(prog: str = PROG) -> argparse.ArgumentParser:
    """The command line (the subcommand defaults to `self`)."""
    top = argparse.ArgumentParser(
        prog=prog,
        description="Calibrate the XYTheta micropositioner through a running calibration_node "
        "(or, with --sim, on the simulated graph it starts itself). Subcommands: "
        + ", ".join(SUBCOMMANDS)
        + " (default: self).",
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--sim", action="store_true", help="start the simulated graph first")
    common.add_argument(
        "--time-scale", type=float, default=5.0, help="--sim: simulated s per real s (5)"
    )
    common.add_argument(
        "--workdir", type=Path, default=None,
        help="--sim: directory for the calibration store, datasets, reports and logs",
    )  # fmt: skip
    common.add_argument(
        "--timeout", type=float, default=None, help="give up after this many seconds (wall)"
    )
    common.add_argument(
        "--error-budget", default="ideal", metavar="NAME|FILE",
        help="--sim: the simulated bench's error budget (ideal, bench or a YAML file; ideal)",
    )  # fmt: skip
    common.add_argument(
        "--budget-seed", type=int, default=0, metavar="N",
        help="--sim: which bench of the budget's make (seed of its error shapes; 0)",
    )  # fmt: skip
    sub = top.add_subparsers(dest="command")

    s = sub.add_parser("self", parents=[common], help="self-calibration (II-B)")
    s.add_argument("--poses", type=int, default=0, help="number of poses (72; 0 = the node's)")
    s.add_argument("--step-deg", type=float, default=5.0, help="Theta step [deg] (5)")
    s.add_argument("--start-deg", type=float, default=0.0, help="first Theta [deg] (0)")
    s.add_argument("--tolerance", type=float, default=0.0, help="servo tolerance [px] (node's)")
    s.add_argument("--target", type=float, nargs=2, metavar=("U", "V"), help="fixed point [px]")
    s.add_argument("--seed", type=int, default=0, help="differential evolution seed (0)")
    s.add_argument("--no-apply", action="store_true", help="do not make the result active")
    s.add_argument("--resume", metavar="DATASET", help=RESUME_HELP)
    s.add_argument("--camera-aoi", metavar="NODE", help=CAMERA_AOI_HELP)
    _design_arguments(s, "poses")

    c = sub.add_parser("scale", parents=[common], help="scale factor lambda (eq. 7)")
    c.add_argument("--width", type=float, default=0.0, help="rectangle along X [um] (node's)")
    c.add_argument("--height", type=float, default=0.0, help="rectangle along Y [um] (node's)")
    c.add_argument("--repetitions", type=int, default=5, help="times around (5)")
    c.add_argument("--no-apply", action="store_true", help="do not make lambda active")

    k = sub.add_parser("classical", parents=[common], help="classical calibration (II-C)")
    k.add_argument(
        "--measurements", type=int, default=0, help="measurements (1081; 0 = the node's)"
    )
    k.add_argument("--squares", type=int, default=5, help="squares (5)")
    k.add_argument("--side", type=float, default=0.0, help="largest square side [um] (300)")
    k.add_argument("--seed", type=int, default=0, help="differential evolution seed (0)")
    k.add_argument("--no-apply", action="store_true", help="do not make the result active")
    k.add_argument("--resume", metavar="DATASET", help=RESUME_HELP)
    _design_arguments(k, "measurement points")

    v = sub.add_parser("validate", parents=[common], help="ISO 9283 validation (IV-B)")
    v.add_argument("--model", choices=("self", "classical", ""), default="", help="model")
    v.add_argument("--cycles", type=int, default=30, help="cycles (30)")
    v.add_argument("--theta-deg", type=float, default=0.0, help="Theta for every point [deg]")

    m = sub.add_parser("move", parents=[common], help="move the tool tip (inverse kinematics)")
    m.add_argument("frame", choices=("robot", "image"))
    m.add_argument("a", type=float, help="x [um] (robot) or u [px] (image)")
    m.add_argument("b", type=float, help="y [um] (robot) or v [px] (image)")
    m.add_argument("--theta-deg", type=float, default=0.0, help="Theta [deg]")
    m.add_argument("--measure", action="store_true", help="measure the attained position")

    r = sub.add_parser(
        "reanchor", parents=[common], help="re-estimate the drift against the active calibration"
    )
    r.add_argument("--poses", type=int, default=0, help="poses (0: the fewest for the sigma)")
    r.add_argument("--start-deg", type=float, default=0.0, help="Theta of the first pose [deg]")
    r.add_argument(
        "--target-sigma-um", type=float, default=0.0, help="tool tip sigma to reach [um] (0.1)"
    )
    r.add_argument("--target", type=float, nargs=2, metavar=("U", "V"), help="fixed point [px]")
    r.add_argument(
        "--no-apply", action="store_true", help="only measure: do not update the drift model"
    )

    from xyt_calibration import commission_cli

    k = sub.add_parser(
        "commission", parents=[common],
        help="commission a new bench: reference as needed, scale, self, classical (designed, "
        "extended), ISO 9283 validation of both, the better model made active, one report",
    )  # fmt: skip
    commission_cli.add_arguments(k)

    sub.add_parser(
        "identify",
        add_help=False,
        help="offline identification from a dataset CSV or a session bag, no ROS graph "
        f"needed ({prog} identify --help)",
    )

    from xyt_core.records.store import DEFAULT_DIRECTORY

    e = sub.add_parser(
        "export-urdf",
        help="write the URDF of a calibration (no ROS graph needed)",
        description="Write the URDF of the stage with a calibration's geometry (gamma, L, tau) "
        "and image frame (lambda, zeta, u0, v0); nominal values (the paper's) where it has "
        "none. Without --calibration: the store's active calibration, else nominal.",
    )
    e.add_argument("--calibration", type=Path, metavar="FILE", help="calibration YAML file")
    e.add_argument(
        "--store", type=Path, default=Path(DEFAULT_DIRECTORY), metavar="DIR",
        help=f"calibration store directory, without --calibration ({DEFAULT_DIRECTORY})",
    )  # fmt: skip
    e.add_argument(
        "--driver-config", type=Path, metavar="FILE",
        help="driver parameter YAML for the joint limits (default: the shipped driver.yaml's)",
    )  # fmt: skip
    e.add_argument("-o", "--output", type=Path, metavar="FILE", help="output (default: stdout)")
    return top


CAMERA_AOI_HELP = (
    "ask camera node NODE (/sim_camera, /camera_node) for an AOI around --target during the "
    "sequence (a CCD reads fewer rows faster: docs/camera.md), the full frame after"
)


def with_camera_aoi(node: Any, args: argparse.Namespace, run: Any, prog: str = PROG) -> int:
    """run() with the camera's AOI around the fixed point when --camera-aoi asks for it."""
    camera = getattr(args, "camera_aoi", None)
    if not camera:
        return run()
    from xyt_vision.aoi_request import FULL_FRAME, request_aoi, request_aoi_around

    if args.target is None:
        print(f"{prog}: --camera-aoi needs --target U V (the point it surrounds)", file=sys.stderr)
        return EXIT_FAILED
    aoi, reason = request_aoi_around(node, camera, *args.target)
    if reason:
        print(f"{prog}: camera {camera} refused the AOI: {reason}", file=sys.stderr)
        return EXIT_FAILED
    print(f"camera {camera}: AOI {aoi.width} x {aoi.height} px at ({aoi.x}, {aoi.y})")
    try:
        return run()
    finally:
        request_aoi(node, camera, FULL_FRAME)


def parse(argv: list[str], prog: str = PROG) -> argparse.Namespace:
    """Parse, inserting the default subcommand `self` when none is given.

    ``identify`` (and the former ``--bag`` spelling without a subcommand) is not parsed
    here: its arguments are `identify_cli`'s, in ``identify_args``.
    """
    rest = list(argv)
    first = next((a for a in rest if a in SUBCOMMANDS), None)
    bag = any(a == "--bag" or a.startswith("--bag=") for a in rest)  # (--method self: no command)
    if first == "identify" or bag:
        if "identify" in rest:
            rest.remove("identify")
        return argparse.Namespace(command="identify", identify_args=rest)
    p = parser(prog)
    if first is None and not ({"-h", "--help"} & set(rest)):
        rest = ["self", *rest]
    return p.parse_args(rest)


def program_name(argv0: str) -> str:
    """The name the command was run by: `PROG`, or one of its `ALIASES`."""
    name = Path(argv0).name
    return name if name in ALIASES else PROG


def export_urdf(args: argparse.Namespace) -> int:
    """export-urdf: the URDF of a calibration file, the store's active one, or nominal (no ROS)."""
    from xyt_core.model.urdf import (
        DRIVER_LIMITS,
        calibration_urdf,
        limits_from_driver_config,
        write_urdf,
    )
    from xyt_core.records.calibration import CalibrationFileError, read_calibration
    from xyt_core.records.store import CalibrationStore

    try:
        limits = DRIVER_LIMITS
        if args.driver_config is not None:
            limits = limits_from_driver_config(args.driver_config)
        if args.calibration is not None:
            calibration = read_calibration(args.calibration)
        else:
            store = CalibrationStore(args.store.expanduser())
            calibration = store.load()
            if calibration is None:
                print(f"note: no active calibration in {store.directory}", file=sys.stderr)
        result = calibration_urdf(calibration, limits)
        if args.output is not None:
            write_urdf(args.output, result.xml)
        else:
            sys.stdout.write(result.xml)
    except (CalibrationFileError, ValueError, OSError) as exc:
        print(f"{PROG} export-urdf: {exc}", file=sys.stderr)
        return EXIT_FAILED
    for note in result.notes:
        print(f"note: {note}", file=sys.stderr)
    if args.output is not None:
        print(f"URDF written to {args.output}")
    return EXIT_OK


def sim_params(workdir: Path) -> dict[str, dict[str, Any]]:
    """Calibration node parameters that keep a --sim run's files in `workdir`."""
    return {
        "calibration_node": {
            "store_dir": str(workdir / "calibration"),
            "data_dir": str(workdir / "sessions"),
            "report_dir": str(workdir / "reports"),
        }
    }


def run_goal(client: CalibrationClient, kind: str, goal: Any, timeout: float | None) -> int:
    """Send one goal with a progress bar; print the outcome; return the exit code."""
    from action_msgs.msg import GoalStatus

    if kind == "commission":
        from xyt_calibration.commission_cli import StepBars

        bar: Any = StepBars(ProgressBar)
        on_feedback: Callable[[Any], None] = bar.update
    else:
        bar = ProgressBar(ACTIONS[kind][0])

        def on_feedback(fb: Any) -> None:
            bar.update(float(getattr(fb, "progress", 0.0)), feedback_detail(kind, fb))

    try:
        status, result = client.run(kind, goal, on_feedback, timeout)
    finally:
        bar.close()
    if status == GoalStatus.STATUS_SUCCEEDED:
        print("\n".join(describe_result(kind, result)))
        return EXIT_OK
    if status == GoalStatus.STATUS_CANCELED:
        print(f"cancelled: {result.message}", file=sys.stderr)
        _partial(kind, result)
        return EXIT_CANCELLED
    print(f"{ACTIONS[kind][0]} failed: {result.message}", file=sys.stderr)
    _partial(kind, result)
    return EXIT_FAILED


def _partial(kind: str, result: Any) -> None:
    """Where a failed or cancelled run's samples are, and how to resume it."""
    if getattr(result, "dataset_path", ""):
        print(f"Dataset (partial): {result.dataset_path}")
        if kind in ("self", "classical"):
            print(f"  resume it: {PROG} {kind} <same options> --resume {result.dataset_path}")
    if getattr(result, "record_path", ""):
        print(f"Record: {result.record_path}")
        print(f"  resume it: {PROG} commission <same options> --resume {result.record_path}")


def main(argv: list[str] | None = None) -> int:
    """Entry point of `ros2 run xyt_calibration calibrate` (and of its alias ``self_calib``)."""
    raw = list(sys.argv if argv is None else argv)
    plain = raw
    if "--ros-args" in raw:  # only then is rclpy needed to parse (--help, export-urdf need no ROS)
        from rclpy.utilities import remove_ros_args

        plain = remove_ros_args(raw)
    prog = program_name(plain[0]) if plain else PROG
    args = parse(plain[1:], prog)
    if args.command == "identify":
        from xyt_calibration import identify_cli

        return identify_cli.main(args.identify_args, prog=f"{prog} identify")
    if args.command == "export-urdf":
        return export_urdf(args)
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    graph = None
    if args.sim:
        from xyt_common.ros_domain import claim_domain_id

        claim_domain_id()  # the simulated graph is ours alone: it never reaches a real bench
    # No rclpy signal handler: Ctrl-C must reach us as KeyboardInterrupt with the
    # context still alive, so the goal can be cancelled and its result awaited.
    rclpy.init(args=raw, signal_handler_options=SignalHandlerOptions.NO)
    spinner = node = None
    try:
        if args.sim:
            from xyt_calibration.sim_graph import GraphError, SimGraph

            workdir = args.workdir or Path(tempfile.mkdtemp(prefix="xyt-self-calib-"))
            workdir.mkdir(parents=True, exist_ok=True)
            print(
                f"starting the simulated graph (time scale {args.time_scale:g}, ROS domain "
                f"{os.environ.get('ROS_DOMAIN_ID', '0')}, error budget {args.error_budget} "
                f"seed {args.budget_seed}) in {workdir}"
            )
            graph = SimGraph(
                time_scale=args.time_scale,
                params=sim_params(workdir),
                log_dir=workdir / "logs",
                error_budget=args.error_budget,
                budget_seed=args.budget_seed,
            )
            try:
                graph.start()
                graph.wait_ready(timeout=90.0)
            except GraphError as exc:
                print(f"{prog}: {exc}", file=sys.stderr)
                return EXIT_FAILED
        from rclpy.node import Node
        from xyt_common.rclpy_fixes import Spinner

        node = Node(f"self_calib_{os.getpid()}")
        spinner = Spinner(node)
        client = CalibrationClient(node)
        goal = build_goal(client, args)
        return with_camera_aoi(
            node, args, lambda: run_goal(client, args.command, goal, args.timeout), prog
        )
    except GoalFailed as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        return EXIT_CANCELLED
    finally:
        if spinner is not None:
            spinner.stop()
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
        if graph is not None:
            graph.stop()


if __name__ == "__main__":
    sys.exit(main())

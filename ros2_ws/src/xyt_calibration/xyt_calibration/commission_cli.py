"""`calibrate commission`: the Commission goal from the command line, one progress bar per
step with its ETA, the outcome as a person reads it (used by `self_calib` and `demo`)."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from xyt_core.protocol.commissioning import CLASSICAL_BENCH_S

__all__ = [
    "StepBars",
    "add_arguments",
    "commission_fields",
    "describe_commission",
    "read_record_file",
]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The per-step options of `calibrate commission` (0 / "" = each step's default)."""
    p.add_argument("--skip-reference", action="store_true",
                   help="do not reference axes the driver reports unreferenced")  # fmt: skip
    p.add_argument("--scale-repetitions", type=int, default=0, help="scale path: times around (5)")
    p.add_argument("--poses", type=int, default=0, help="self-calibration poses (72)")
    p.add_argument("--step-deg", type=float, default=0.0, help="self-calibration Θ step [deg] (5)")
    p.add_argument("--seed", type=int, default=0, help="differential evolution seed (0)")
    p.add_argument("--classical-design", choices=("optimal", "paper"), default="optimal",
                   help="classical: an optimal design within --max-bench-s, or the paper's "
                   "trajectory (optimal)")  # fmt: skip
    p.add_argument("--measurements", type=int, default=0,
                   help="classical measurements (paper: 1081; optimal: the budget's)")  # fmt: skip
    p.add_argument(
        "--max-bench-s",
        type=float,
        default=0.0,
        help=f"classical design's bench-time budget [s] ({CLASSICAL_BENCH_S:g})",
    )
    p.add_argument("--error-model", choices=("extended", "plain"), default="extended",
                   help="classical calibration's error model (extended)")  # fmt: skip
    p.add_argument("--cycles", type=int, default=30, help="ISO 9283 cycles per validation (30)")
    p.add_argument("--resume", metavar="RECORD",
                   help="go on with an interrupted commissioning: its record (the failed goal "
                   "names it; relative: in the node's sessions folder); the steps done are kept, "
                   "an interrupted self or classical step resumes from its samples")  # fmt: skip


def commission_fields(args: argparse.Namespace) -> dict[str, Any]:
    """The Commission goal's fields (SI) from the arguments."""
    return dict(
        skip_reference=bool(args.skip_reference),
        scale_repetitions=int(args.scale_repetitions),
        self_poses=int(args.poses),
        self_theta_step=math.radians(args.step_deg),
        seed=int(args.seed),
        classical_design=str(args.classical_design),
        classical_measurements=int(args.measurements),
        classical_max_bench_s=float(args.max_bench_s),
        error_model=str(args.error_model),
        cycles=int(args.cycles),
        resume=args.resume or "",
    )


class StepBars:
    """One progress bar per step, each with its ETA; `bar(label, stream)` makes one
    (``self_calib.ProgressBar``)."""

    def __init__(self, bar: Callable[[str, Any], Any], stream: Any = None) -> None:
        self.make_bar = bar
        self.stream = stream or sys.stderr
        self.bar: Any = None
        self.step = ""

    def update(self, fb: Any) -> None:
        """One Commission feedback."""
        if fb.step != self.step:
            self.close()
            self.step = fb.step
            label = f"{fb.step_index + 1}/{fb.steps} {fb.step:<18}"
            if fb.status == "skipped":
                self.stream.write(f"{label} done before (resumed)\n")
                return
            self.bar = self.make_bar(label, self.stream)
        if self.bar is None:
            return
        eta = f"ETA {fb.step_eta_s:.0f} s" if math.isfinite(fb.step_eta_s) else "ETA ?"
        self.bar.update(float(fb.step_progress),
                        f"{eta} (all {fb.eta_s:.0f} bench s) {fb.detail}")  # fmt: skip

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def read_record_file(path: str) -> dict[str, Any]:
    """A commissioning record on this machine as a dict ({} if it cannot be read)."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}


def describe_commission(result: Any) -> list[str]:
    """Each step's status, bench seconds and report, the total and the verdict."""
    lines = ["Commissioning:"]
    for name, status, bench, report in zip(result.steps, result.step_status, result.step_bench_s,
                                           result.step_reports, strict=False):  # fmt: skip
        b = f"{bench:7.1f} bench s" if math.isfinite(bench) else "      – bench s"
        lines.append(f"  {name:<19} {status:<8} {b}  {report}")
    lines.append(f"  {'total':<19} {'':<8} {result.bench_s:7.1f} bench s")
    if result.active_model:
        pred = ", ".join(f"{v * 1e6:.3f}" for v in result.predicted_sigma_m)
        meas = ", ".join(f"{v * 1e6:.3f}" for v in result.measured_sigma_m)
        lines += [
            f"Verdict: the {result.active_model} model is active, AP {result.ap_m * 1e6:.3f} µm, "
            f"RP {result.rp_m * 1e6:.3f} µm",
            f"  σ per test point [µm]: predicted {pred}; measured {meas}",
        ]
    for label, path in (("Report", result.report_path), ("URDF", result.urdf_path),
                        ("Record", result.record_path)):  # fmt: skip
        if path:
            lines.append(f"{label}: {path}")
    return lines

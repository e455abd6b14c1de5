"""Benchmark: the self model's plain and compensated validation, ROS-free.

accuracy.py's protocol (scale, self-calibration, classical, ISO 9283 of both models, then
error_model "extended", a second classical calibration and both validations again) run
on xyt_core's session runs against ``xyt_testing.sim_bench.SimRig`` (xyt_sim's physics on the
`bench` budget, a clock for its thermal terms) in a few minutes instead of a graph's
twenty, for budget seeds 1-3. Per seed and model: AP/RP [µm] and predicted_over_measured
(accuracy.py's definition). The simulated clock advances by SimRig's nominal times, not
by a graph's latencies, so the thermal state at each step differs from accuracy.py's.

Human lines first; the last line is one JSON object.

    python benchmarks/self_compensation.py [--full | --quick] [--seeds 1 2 3] [--noise-seeds K]

--quick: budget seed 1 only, 12 poses at 30°, 150 measurements, 3 cycles (the same code
paths).

With --noise-seeds K each budget seed is run K times with fresh repeatability and centroid
noise, and the mean RP difference (compensated − plain) is printed with its standard error.
--centroid-sigma PX sets SimRig's centroid noise (default 0.1 px, a bench camera's; the
graph's sim_camera with vision_node gives ~0.003 px). Validate measures it at rest and
predicted/measured adds what it measured (ValidationSummary.centroid_sigma_px).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import tempfile
from pathlib import Path

import numpy as np
from xyt_core.protocol.run_classical import ClassicalRequest, run_classical
from xyt_core.protocol.run_scale import ScaleRequest, run_scale
from xyt_core.protocol.run_self import SelfRequest, run_self
from xyt_core.protocol.run_validate import ValidateRequest, run_validate
from xyt_core.protocol.session import CalibrationSession, IdentificationRunner, SessionSettings
from xyt_core.protocol.state import CalibrationState
from xyt_core.records.store import CalibrationStore
from xyt_testing.sim_bench import CENTROID_SIGMA_PX, SimRig, bench


def predicted_over_measured(summary) -> float:
    """Mean predicted σ (plus the centroid noise Validate measured) over the measured RMS
    error."""
    noise = summary.centroid_sigma_px * summary.scale
    predicted = np.mean([math.hypot(p, math.sqrt(2) * noise) for p in summary.predicted_sigma_m])
    err2 = np.concatenate([((p.attained - p.commanded) ** 2).sum(-1) for p in summary.iso.points])
    per_unit = 1.0 if summary.frame == "robot" else summary.scale
    return float(predicted / (math.sqrt(err2.mean()) * per_unit))


#: poses, Θ step [deg], classical measurements, validation cycles
SIZES = {"full": (72, 5.0, 1081, 30), "default": (24, 15.0, 300, 5), "quick": (12, 30.0, 150, 3)}


def run_seed(
    seed: int,
    size: str,
    workdir: Path,
    noise_seed: int | None = None,
    centroid_sigma_px: float = CENTROID_SIGMA_PX,
) -> dict[str, dict[str, float]]:
    """The protocol on budget seed `seed`; `noise_seed` (default 100 + seed) draws the
    repeatability and centroid noise (σ `centroid_sigma_px` per image axis)."""
    sim = bench(seed, noise_seed=100 + seed if noise_seed is None else noise_seed)
    sim.centroid_sigma_px = centroid_sigma_px
    rig = SimRig(sim)
    state = CalibrationState(
        CalibrationStore(workdir / "store"), conditions=lambda: (rig.t, math.nan)
    )
    for d in ("sessions", "reports"):
        (workdir / d).mkdir(parents=True, exist_ok=True)
    settings = {"s": SessionSettings()}

    def run(sequence, fn, req):
        session = CalibrationSession(
            sequence, rig, state, IdentificationRunner(), sessions_dir=workdir / "sessions",
            reports_dir=workdir / "reports", settings=settings["s"],
        )  # fmt: skip
        return session.run(fn, req)

    poses, step, measurements, cycles = SIZES[size]
    run("scale", run_scale, ScaleRequest(apply=True))
    run("self", run_self, SelfRequest(poses=poses, theta_step=math.radians(step), apply=True))
    run("classical", run_classical, ClassicalRequest(measurements=measurements))
    out: dict[str, dict[str, float]] = {}
    for label in ("plain", "compensated"):
        if label == "compensated":
            settings["s"] = dataclasses.replace(settings["s"], error_model="extended")
            run("classical", run_classical, ClassicalRequest(measurements=min(300, measurements)))
        for model in ("self", "classical"):
            s = run("validate", run_validate, ValidateRequest(model=model, cycles=cycles)).summary
            out[f"{label}.{model}"] = {
                "AP_um": s.ap_max_m * 1e6,
                "RP_um": s.rp_max_m * 1e6,
                "predicted_over_measured": predicted_over_measured(s),
            }
    return out


def noise_study(seeds: list[int], size: str, draws: int, centroid_sigma_px: float) -> int:
    """RP compensated − plain over `draws` noise draws per budget seed: is a difference of
    one run (RP of 30 cycles is ±7 %) a bias of the compensation or the draw?"""
    study: dict[str, dict[str, float]] = {}
    for seed in seeds:
        runs = []
        for k in range(draws):
            with tempfile.TemporaryDirectory(prefix="xyt-self-comp-") as tmp:
                runs.append(run_seed(seed, size, Path(tmp), 1000 * seed + k, centroid_sigma_px))
        for model in ("self", "classical"):
            d = np.array([r[f"compensated.{model}"]["RP_um"] - r[f"plain.{model}"]["RP_um"]
                          for r in runs])  # fmt: skip
            ap = np.array([r[f"compensated.{model}"]["AP_um"] for r in runs])
            pm = np.array([r[f"compensated.{model}"]["predicted_over_measured"] for r in runs])
            got = study[f"seed{seed}.{model}"] = {
                "RP_difference_mean_um": float(d.mean()),
                "RP_difference_se_um": float(d.std(ddof=1) / math.sqrt(d.size)),
                "RP_difference_positive_fraction": float((d > 0).mean()),
                "compensated_AP_um_mean": float(ap.mean()),
                "compensated_AP_le_0_5_fraction": float((ap <= 0.5).mean()),
                "predicted_over_measured_mean": float(pm.mean()),
            }
            print(
                f"seed {seed} {model:<9} RP comp-plain {got['RP_difference_mean_um']:+.4f} "
                f"± {got['RP_difference_se_um']:.4f} um (positive in "
                f"{got['RP_difference_positive_fraction']:.0%} of {draws}); compensated AP "
                f"mean {got['compensated_AP_um_mean']:.3f} um, <= 0.5 um in "
                f"{got['compensated_AP_le_0_5_fraction']:.0%}; predicted/measured mean "
                f"{got['predicted_over_measured_mean']:.2f}",
                flush=True,
            )
    print(json.dumps({"full": size == "full", "noise_draws": draws, "study": study}))
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--full", action="store_true", help="72 poses, 1081 measurements, 30 cycles"
    )
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument(
        "--noise-seeds", type=int, default=0, metavar="K",
        help="instead: K noise draws per budget seed, and the mean RP difference with its SE",
    )  # fmt: skip
    parser.add_argument(
        "--centroid-sigma", type=float, default=CENTROID_SIGMA_PX, metavar="PX",
        help="SimRig's centroid noise per image axis [px]",
    )  # fmt: skip
    parser.add_argument(
        "--quick", action="store_true", help="budget seed 1: 12 poses, 150 measurements, 3 cycles"
    )
    args = parser.parse_args(argv)
    size = "full" if args.full else "quick" if args.quick else "default"
    seeds = [1] if args.quick else args.seeds
    if args.noise_seeds:
        return noise_study(seeds, size, args.noise_seeds, args.centroid_sigma)
    results = {}
    for seed in seeds:
        with tempfile.TemporaryDirectory(prefix="xyt-self-comp-") as tmp:
            results[seed] = got = run_seed(
                seed, size, Path(tmp), centroid_sigma_px=args.centroid_sigma
            )
        for key, v in got.items():
            print(
                f"seed {seed} {key:<22} AP {v['AP_um']:.3f} um  RP {v['RP_um']:.3f} um  "
                f"predicted/measured {v['predicted_over_measured']:.2f}",
                flush=True,
            )
    print(json.dumps({"full": args.full, "quick": args.quick, "results": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())

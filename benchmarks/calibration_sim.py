"""Benchmark: the main job's sequences on the simulated micropositioner (issue 6).

Scale factor -> self-calibration (72 poses, 5 deg) -> classical calibration (1081
measurements) -> ISO 9283 validation of both models (30 cycles), through the
calibration node, with the simulator's default noise and bench-like stage speeds
(1 mm/s, 45 deg/s, 50 ms settling) and the camera at 7.5 frames per second.

Durations are on the simulated clock. The camera's frames per simulated second
is reported too (`fps`): with `--time-scale` above what the machine can render and
process, fewer than 7.5 frames arrive per simulated second and the sequences
take longer in simulated time; the default 1.0 runs the simulation in real time.

Human lines first; the last line is one JSON object: for `self` and `classical`
`sim_s`, `collect_sim_s`, `measurements`, `frames`, `fps`, `param_error` (estimate
minus truth, SI), `param_sigma` and `error_over_sigma`; `validation` with `AP_um`
and `RP_um` per model; `targets` with the issue's four checks.

Truth is that of the model the joints see. The model maps joint *readings* to
the image; the simulated encoders sit on the motor side and lead the platform by
half the backlash, a constant (b/2, b/2) with the unidirectional approach, so the
readings -> image map has u0, v0 shifted by R(zeta) (b/2, b/2) / lambda from the
camera's platform-frame u0, v0 (0.11 px with the default 0.2 um backlash; gamma,
L, tau, zeta are unaffected). The classical entry also gives
`param_error_platform_frame` and `error_over_sigma_platform_frame` against the
unshifted values, and `targets` both checks.

    python benchmarks/calibration_sim.py [--time-scale 1.0] [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

from xyt_calibration.demo import DemoConfig, encoder_frame_truth, run_demo, summary_lines


def _errors(msg, truth):
    names = list(msg.parameter_names)
    error = {n: float(getattr(msg, n) - truth[n]) for n in names}
    sigma = {n: float(s) for n, s in zip(names, msg.std_dev, strict=True)}
    ratio = {n: error[n] / sigma[n] if sigma[n] > 0 else math.nan for n in names}
    return error, sigma, ratio


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--quick", action="store_true", help="24 poses, 300 measurements, 5 cycles")
    parser.add_argument("--workdir", type=Path, default=None)
    args = parser.parse_args(argv)
    config = DemoConfig(
        time_scale=args.time_scale,
        poses=24 if args.quick else 72,
        theta_step_deg=15.0 if args.quick else 5.0,
        measurements=300 if args.quick else 1081,
        cycles=5 if args.quick else 30,
        workdir=args.workdir or Path(tempfile.mkdtemp(prefix="xyt-bench-calibration-")),
    )
    steps, truth, report, workdir = run_demo(config, say=print, progress=False)
    print("\n".join(summary_lines(steps, truth)))
    print(f"report: {report}")
    out = {
        "time_scale": config.time_scale,
        "frame_rate_hz": truth.get("frame_rate", math.nan),
        "quick": bool(args.quick),
        "workdir": str(workdir),
    }
    scale = steps.get("scale")
    if scale is not None and scale.ok:
        out["scale"] = {
            "lambda": scale.result.scale,
            "error": scale.result.scale - truth["scale"],
            "sim_s": scale.sim_s,
            "measurements": scale.measurements,
        }
    encoder = encoder_frame_truth(truth)
    within, within_platform = [], []
    for method in ("self", "classical"):
        step = steps.get(method)
        if step is None or not step.ok:
            out[method] = {"error": step.result.message if step else "not run"}
            within.append(False)
            within_platform.append(False)
            continue
        msg = step.result.calibration
        error, sigma, ratio = _errors(msg, encoder)
        entry = {
            "sim_s": step.sim_s,
            "collect_sim_s": step.collect_sim_s,
            "wall_s": step.wall_s,
            "measurements": int(msg.measurement_count),
            "frames": step.frames,
            "fps": step.frames / step.sim_s if step.sim_s > 0 else math.nan,
            "param_error": error,
            "param_sigma": sigma,
            "error_over_sigma": ratio,
        }
        if method == "classical":
            raw_error, _, raw_ratio = _errors(msg, truth)
            entry["param_error_platform_frame"] = raw_error
            entry["error_over_sigma_platform_frame"] = raw_ratio
        else:
            raw_ratio = ratio
        within.append(all(abs(z) <= 3 for z in ratio.values()))
        within_platform.append(all(abs(z) <= 3 for z in raw_ratio.values()))
        out[method] = entry
    validation = {}
    for model in ("self", "classical"):
        step = steps.get(f"validate-{model}")
        if step is not None and step.ok:
            validation[model] = {
                "AP_um": step.result.ap_max_m * 1e6,
                "RP_um": step.result.rp_max_m * 1e6,
                "AP_um_per_point": [p.ap_m * 1e6 for p in step.result.points],
                "RP_um_per_point": [p.rp_m * 1e6 for p in step.result.points],
                "sim_s": step.sim_s,
            }
        else:
            validation[model] = {"error": step.result.message if step else "not run"}
    out["validation"] = validation
    out["targets"] = {
        "self_sim_s_under_180": out.get("self", {}).get("sim_s", math.inf) < 180.0,
        "classical_sim_s_under_300": out.get("classical", {}).get("sim_s", math.inf) < 300.0,
        "every_parameter_within_3_sigma": all(within),
        "every_parameter_within_3_sigma_platform_frame": all(within_platform),
        "validated_AP_under_1_um": all(v.get("AP_um", math.inf) < 1.0 for v in validation.values()),
    }
    print(json.dumps(out, allow_nan=True))
    return 0 if len(steps) == 5 and all(s.ok for s in steps.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

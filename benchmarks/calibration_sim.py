"""Benchmark: the main job's sequences on the simulated micropositioner.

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
and `RP_um` per model; `targets` with four checks of the main job (each step's simulated
time, every parameter within 3 σ of the truth, validated AP under 1 µm).

Truth is that of the model the joints see. The model maps joint *readings* to
the image; the simulated encoders sit on the motor side and lead the platform by
half the backlash, a constant (b/2, b/2) with the unidirectional approach, so the
readings -> image map has u0, v0 shifted by R(zeta) (b/2, b/2) / lambda from the
camera's platform-frame u0, v0 (0.11 px with the default 0.2 um backlash; gamma,
L, tau, zeta are unaffected). The classical entry also gives
`param_error_platform_frame` and `error_over_sigma_platform_frame` against the
unshifted values, and `targets` both checks.

`self_no_prior` is the protocol's self-calibration as it runs on the fresh graph: nothing
known but λ and ζ from the scale factor, so the one-step servo predicts each pose from the
tool tip's circle fitted on line from the first poses (``servo.CirclePredictor``): its
`bench_s` (the node's clock, first move to last frame), `frames_per_pose`, `sigma` and
`sigma_ratio` (achieved σ over the paper preset's predicted σ, per parameter) and `servo`
(the dataset's servo kind); `targets` adds its checks (≤ 30 bench s at time scale 1,
≤ 1.3 frames per pose, every ratio ≤ 1.05).

Then the designed runs (xyt_core.design) on the same graph, the active (validated) self
calibration as the design's prior: a self-calibration designed for the paper
protocol's σ (its predicted σ, ``design.paper_self_calibration_design``, the design's
own noise model; one-step servo), the most precise classical design within 60 bench
seconds, and the classical design asked for the paper protocol's σ within 60 s
(refused before any motion: σ_L ≥ sλ/√N). `classical.floor_within_60_s` is what no
classical design of 60 bench seconds can beat (``design.sigma_floor`` for the
``camera_frames_within(60)`` frames the camera takes at 7.5 frames/s, settled or on the
fly): `frames` and `sigma_ratio_floor` (floor over the paper preset's predicted σ; a
ratio > 1 makes "every ratio ≤ 1 within 60 s" unreachable for any design, and
`targets.classical_sigma_ratio_le_1_reachable_within_60_s` says so; τ's floor does not
depend on λ). Per method, `designed` holds `bench_s` (the node's clock, first move to
last frame), `frames`, `frames_per_pose`, `predicted_sigma`,
`predicted_bench_s`, `sigma` and `sigma_ratio` (achieved σ over the paper run's σ,
per parameter), `predicted_sigma_ratio` (the design's over the preset's) and
`error_over_sigma`; the paper runs get their `bench_s` and
`frames_per_pose` too; `targets` adds the designs' checks (self ≤ 30 bench s with
every ratio ≤ 1 and ≤ 2 frames per pose; classical ≤ 60 bench s with every ratio ≤ 1).

    python benchmarks/calibration_sim.py [--time-scale 1.0] [--quick | --smoke]

`commission` (`commission_entry`): the whole commissioning (calibration_node's Commission
goal, ``xyt_core.protocol.commissioning``: reference as needed, scale, self, validation
of the self model, designed classical with the extended model, validation of the
classical model, the better one active) from a fresh graph, on the `ideal` and the
`bench` error budget: per budget `bench_s` per step and `total_bench_s`, `wall_s`,
`verdict` (`model`, `AP_um`, `RP_um`, `predicted_sigma_um` and `measured_sigma_um` per
test point), each validation's `AP_um` / `RP_um` and whether it was compensated, and
`targets.total_bench_s_le_300_on_bench`. `--no-commission` leaves it out, `--commission-only`
runs it alone (the JSON line then holds `time_scale`, `quick`, `smoke` and `commission`).

`--smoke` (the test suite's short mode, tests/test_benchmarks.py): every step on tiny
sizes (8 poses, 40 measurements, 2 cycles, an 8-pose design; the commissioning with 8
poses, a 10 bench s classical design and 2 cycles, on the bench budget only); its figures
mean nothing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path

from xyt_calibration.demo import DemoConfig, run_demo, summary_lines
from xyt_core.design.optimal import paper_classical_design, paper_self_calibration_design
from xyt_core.design.search import camera_frames_within, sigma_floor
from xyt_core.model.paper import PAPER_CAMERA, PAPER_SELF_CALIBRATION
from xyt_core.records.dataset import read_dataset
from xyt_sim.truth import encoder_frame_truth

#: the paper protocols' predicted σ on the simulator (sim.yaml's truth is the paper's)
PRESET_SIGMA = {
    "self": paper_self_calibration_design(PAPER_SELF_CALIBRATION, PAPER_CAMERA).sigma,
    "classical": paper_classical_design(PAPER_SELF_CALIBRATION, PAPER_CAMERA).sigma,
}


def _errors(msg, truth):
    names = list(msg.parameter_names)
    error = {n: float(getattr(msg, n) - truth[n]) for n in names}
    sigma = {n: float(s) for n, s in zip(names, msg.std_dev, strict=True)}
    ratio = {n: error[n] / sigma[n] if sigma[n] > 0 else math.nan for n in names}
    return error, sigma, ratio


def _paper_sigma(steps, method):
    """(names, σ) the paper-preset run of `method` achieved, or None when it failed."""
    step = steps.get(method)
    if step is None or not step.ok:
        return None
    msg = step.result.calibration
    return list(msg.parameter_names), [float(s) for s in msg.std_dev]


def _designed_steps(config, smoke=False):
    """The designed runs after the protocol: (name, kind, fields(steps)). With `smoke`,
    8 self poses (no σ target) and a 10 s classical budget instead."""

    def at_preset_sigma(method):
        sigma = PRESET_SIGMA[method]
        return {"target_sigma_names": list(sigma), "target_sigma_values": list(sigma.values())}

    def self_fields(steps):
        target = {"poses": 8} if smoke else at_preset_sigma("self")
        return {"design": "optimal", "seed": config.seed, "apply": False, **target}

    def classical_fields(steps):
        budget = 10.0 if smoke else 60.0
        return {"design": "optimal", "max_bench_s": budget, "seed": config.seed, "apply": False}

    def classical_at_paper_sigma(steps):
        return {**classical_fields(steps), **at_preset_sigma("classical")}

    return (
        ("self-designed", "self", self_fields),
        ("classical-designed", "classical", classical_fields),
        ("classical-designed-at-paper-sigma", "classical", classical_at_paper_sigma),
    )


def _designed_entry(method, step, paper, truth):
    """The designed run's bench time, frames and σ against the paper run's."""
    if step is None or not step.ok:
        return {"error": step.result.message if step else "not run"}
    r, msg = step.result, step.result.calibration
    error, sigma, ratio = _errors(msg, truth)
    reference = dict(zip(*paper, strict=True)) if paper is not None else {}
    predicted = dict(zip(r.predicted_names, r.predicted_sigma, strict=True))
    preset = PRESET_SIGMA[method]
    return {
        "points": int(msg.measurement_count),
        "bench_s": r.bench_s,
        "frames": int(r.frames),
        "frames_per_pose": r.frames_per_pose,
        "predicted_sigma": predicted,
        "preset_predicted_sigma": preset,
        "predicted_sigma_ratio": {n: v / preset[n] for n, v in predicted.items()},
        "predicted_bench_s": r.predicted_bench_s,
        "sigma": sigma,
        "paper_sigma": reference,
        "sigma_ratio": {n: sigma[n] / reference[n] for n in sigma if reference.get(n, 0) > 0},
        "error_over_sigma": ratio,
        "sim_s": step.sim_s,
        "wall_s": step.wall_s,
    }


def _show_designed(method, entry):
    if "error" in entry:
        print(f"{method} designed: FAILED: {entry['error']}")
        return
    ratios = ", ".join(f"{n} {v:.3f}" for n, v in entry["sigma_ratio"].items())
    predicted = ", ".join(f"{n} {v:.3f}" for n, v in entry["predicted_sigma_ratio"].items())
    print(
        f"{method} designed: {entry['points']} points, {entry['bench_s']:.1f} bench s "
        f"(predicted {entry['predicted_bench_s']:.1f}), {entry['frames']} frames, "
        f"{entry['frames_per_pose']:.3f} frames/pose; sigma/paper run's sigma: {ratios}; "
        f"predicted sigma/preset's: {predicted}"
    )


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--quick", action="store_true", help="24 poses, 300 measurements, 5 cycles")
    parser.add_argument(
        "--smoke", action="store_true", help="the test suite's short mode: tiny sizes"
    )
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--no-commission", action="store_true", help="leave out `commission`")
    parser.add_argument("--commission-only", action="store_true", help="only `commission`")
    args = parser.parse_args(argv)
    if args.commission_only:
        work = args.workdir or Path(tempfile.mkdtemp(prefix="xyt-bench-commission-"))
        out = {"time_scale": args.time_scale, "quick": bool(args.quick), "smoke": bool(args.smoke),
               "commission": commission_entry(args, work)}  # fmt: skip
        print(json.dumps(out, allow_nan=True))
        budgets = COMMISSION_BUDGETS["smoke" if args.smoke else "quick" if args.quick else "full"]
        return 0 if all(out["commission"][b].get("ok") for b in budgets) else 1
    config = DemoConfig(
        time_scale=args.time_scale,
        poses=24 if args.quick else 72,
        theta_step_deg=15.0 if args.quick else 5.0,
        measurements=300 if args.quick else 1081,
        cycles=5 if args.quick else 30,
        workdir=args.workdir or Path(tempfile.mkdtemp(prefix="xyt-bench-calibration-")),
    )
    if args.smoke:
        config.poses, config.theta_step_deg, config.measurements = 8, 45.0, 40
        config.cycles, config.scale_repetitions = 2, 2
    config.extra_steps = _designed_steps(config, args.smoke)
    steps, truth, report, workdir = run_demo(config, say=print, progress=False)
    print("\n".join(summary_lines(steps, truth)))
    print(f"report: {report}")
    out = {
        "time_scale": config.time_scale,
        "frame_rate_hz": truth.get("frame_rate", math.nan),
        "quick": bool(args.quick),
        "smoke": bool(args.smoke),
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
            "bench_s": step.result.bench_s,
            "frames_per_pose": step.result.frames_per_pose,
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
    for method in ("self", "classical"):
        truth_of = truth if method == "self" else encoder
        entry = _designed_entry(method, steps.get(f"{method}-designed"),
                                _paper_sigma(steps, method), truth_of)  # fmt: skip
        _show_designed(method, entry)
        out.setdefault(method, {})["designed"] = entry
    refused = steps.get("classical-designed-at-paper-sigma")
    refusal = refused.result.message if refused is not None and not refused.ok else None
    print(f"classical designed for the preset's sigma within 60 bench s: {refusal or 'met'}")
    out["classical"]["designed_at_paper_sigma_within_60_s"] = refusal
    floor = _floor_within(60.0)
    print(
        f"classical floor within 60 bench s ({floor['frames']} camera frames, any design): "
        + ", ".join(f"{n} {r:.3f}" for n, r in floor["sigma_ratio_floor"].items())
        + " of the preset's sigma"
    )
    out["classical"]["floor_within_60_s"] = floor
    out["self_no_prior"] = _no_prior_entry(steps.get("self"))
    _show_no_prior(out["self_no_prior"])
    self_d, cla_d = out["self"]["designed"], out["classical"]["designed"]
    no_prior = out["self_no_prior"]
    out["targets"] = {
        "self_sim_s_under_180": out.get("self", {}).get("sim_s", math.inf) < 180.0,
        "classical_sim_s_under_300": out.get("classical", {}).get("sim_s", math.inf) < 300.0,
        "every_parameter_within_3_sigma": all(within),
        "every_parameter_within_3_sigma_platform_frame": all(within_platform),
        "validated_AP_under_1_um": all(v.get("AP_um", math.inf) < 1.0 for v in validation.values()),
        "self_designed_bench_s_le_30": self_d.get("bench_s", math.inf) <= 30.0,
        "self_designed_sigma_ratio_le_1": _ratios_le_1(self_d),
        "self_designed_frames_per_pose_le_2": self_d.get("frames_per_pose", math.inf) <= 2.0,
        "self_no_prior_bench_s_le_30": no_prior.get("bench_s", math.inf) <= 30.0,
        "self_no_prior_frames_per_pose_le_1_3": no_prior.get("frames_per_pose", math.inf) <= 1.3,
        "self_no_prior_sigma_ratio_le_1_05": bool(no_prior.get("sigma_ratio"))
        and all(r <= 1.05 for r in no_prior["sigma_ratio"].values()),
        "classical_designed_bench_s_le_60": cla_d.get("bench_s", math.inf) <= 60.0,
        "classical_designed_sigma_ratio_le_1": _ratios_le_1(cla_d),
        "classical_sigma_ratio_le_1_reachable_within_60_s": all(
            r <= 1.0 for r in floor["sigma_ratio_floor"].values()
        ),
    }
    print("targets: " + ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in
                                  out["targets"].items()))  # fmt: skip
    if not args.no_commission:
        out["commission"] = commission_entry(args, config.workdir)
    print(json.dumps(out, allow_nan=True))
    protocol = ("scale", "self", "classical", "validate-self", "validate-classical")
    paper_ok = all(steps.get(n) is not None and steps[n].ok for n in protocol)
    return 0 if paper_ok else 1


def _no_prior_entry(step):
    """The fresh graph's self-calibration (after the scale factor, no model): bench time,
    frames per pose and σ against the paper preset's predicted σ."""
    if step is None or not step.ok:
        return {"error": step.result.message if step else "not run"}
    r, msg = step.result, step.result.calibration
    sigma = {n: float(v) for n, v in zip(msg.parameter_names, msg.std_dev, strict=True)}
    preset = PRESET_SIGMA["self"]
    return {
        "poses": int(msg.measurement_count),
        "bench_s": r.bench_s,
        "frames": int(r.frames),
        "frames_per_pose": r.frames_per_pose,
        "sigma": sigma,
        "preset_predicted_sigma": preset,
        "sigma_ratio": {n: sigma[n] / preset[n] for n in sigma if preset.get(n, 0) > 0},
        "servo": read_dataset(r.dataset_path).metadata.get("servo", ""),
    }


def _show_no_prior(entry):
    if "error" in entry:
        print(f"self without a prior: FAILED: {entry['error']}")
        return
    ratios = ", ".join(f"{n} {v:.3f}" for n, v in entry["sigma_ratio"].items())
    print(
        f"self without a prior ({entry['servo']}): {entry['poses']} poses, "
        f"{entry['bench_s']:.1f} bench s, {entry['frames_per_pose']:.3f} frames/pose; "
        f"sigma/preset's predicted sigma: {ratios}"
    )


#: per budget, the commissioning's per-step options: the defaults (the paper's 72 poses, a
#: 70 bench s classical design, 30 cycles), --quick and --smoke sizes
COMMISSION_SIZES = {
    "full": {},
    "quick": {"self_poses": 24, "self_theta_step": math.radians(15.0), "cycles": 5,
              "classical_max_bench_s": 30.0},
    "smoke": {"self_poses": 8, "self_theta_step": math.radians(45.0), "cycles": 2,
              "scale_repetitions": 2, "classical_max_bench_s": 10.0},
}  # fmt: skip


#: the error budgets commissioned per size: --smoke only the bench budget (the same code
#: path; a graph less in the suite's short mode)
COMMISSION_BUDGETS = {"full": ("ideal", "bench"), "quick": ("ideal", "bench"), "smoke": ("bench",)}


def commission_entry(args, workdir):
    """The `commission` entry: one commissioning from a fresh graph per error budget."""
    from xyt_calibration.demo import CommissionDemo, commission_lines, run_commission_demo

    size = "smoke" if args.smoke else "quick" if args.quick else "full"
    entry = {"sizes": size}
    for budget in COMMISSION_BUDGETS[size]:
        config = DemoConfig(time_scale=args.time_scale, error_budget=budget,
                            workdir=Path(workdir) / f"commission-{budget}")  # fmt: skip
        try:
            demo: CommissionDemo = run_commission_demo(config, COMMISSION_SIZES[size],
                                                       say=print, progress=False)  # fmt: skip
        except Exception as exc:  # noqa: BLE001 - the entry says why, the others stand
            entry[budget] = {"error": repr(exc)[:300]}
            continue
        print(f"commission on {budget}:")
        print("\n".join(commission_lines(demo, args.time_scale)))
        entry[budget] = _commission_figures(demo)
    bench = entry.get("bench", {}).get("total_bench_s", math.inf)
    entry["targets"] = {"total_bench_s_le_300_on_bench": bench <= 300.0}
    return entry


def _commission_figures(demo):
    from xyt_calibration.commission_cli import read_record_file

    r = demo.result
    record = read_record_file(r.record_path).get("steps", {})
    out = {
        "ok": demo.ok,
        "message": r.message[:300],
        "bench_s": dict(zip(r.steps, r.step_bench_s, strict=True)),
        "total_bench_s": r.bench_s,
        "wall_s": demo.wall_s,
        "sim_s": demo.sim_s,
        "validation": {
            m: {
                "AP_um": record.get(f"validate-{m}", {}).get("ap_m", math.nan) * 1e6,
                "RP_um": record.get(f"validate-{m}", {}).get("rp_m", math.nan) * 1e6,
                "compensated": bool(record.get(f"validate-{m}", {}).get("compensated")),
            }
            for m in ("self", "classical")
        },  # fmt: skip
    }
    if demo.ok:
        out["verdict"] = {
            "model": r.active_model, "AP_um": r.ap_m * 1e6, "RP_um": r.rp_m * 1e6,
            "predicted_sigma_um": [v * 1e6 for v in r.predicted_sigma_m],
            "measured_sigma_um": [v * 1e6 for v in r.measured_sigma_m],
        }  # fmt: skip
    return out


def _floor_within(bench_s):
    """What no classical design within `bench_s` can beat, over the preset's σ."""
    frames = camera_frames_within(bench_s)
    floor = sigma_floor("classical", PAPER_SELF_CALIBRATION, PAPER_CAMERA, frames=frames)
    preset = PRESET_SIGMA["classical"]
    return {"frames": frames, "sigma_floor": floor,
            "sigma_ratio_floor": {n: floor[n] / preset[n] for n in floor}}  # fmt: skip


def _ratios_le_1(entry):
    ratios = entry.get("sigma_ratio", {})
    return bool(ratios) and all(r <= 1.0 for r in ratios.values())


if __name__ == "__main__":
    sys.exit(main())

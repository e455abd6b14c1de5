"""Benchmark: optimal designs against the paper's protocols, and the one-step servo.

Per method: the designed point count, its predicted σ per parameter, the paper preset's
predicted σ, `sigma_ratio` (designed σ / preset σ, ≤ 1 is at least as good) and the
predicted bench seconds (``design.BenchTiming``: simulator speeds, 50 ms settling,
1/7.5 s frames, the unidirectional pre-moves) of the design and of the preset.

* self-calibration: the design that matches the preset's σ on every parameter;
* classical: the design that matches the preset's σ, and the most precise designs
  that fit 60 and 30 bench seconds (the bench-time targets; see the note on L below).

Then the self-calibration design is run through the procedures on a ROS-free
simulated rig (``xyt_driver.sim_model.SimulatedStage``: velocities, settling,
repeatability, backlash, quantisation; a camera with the design's centroid noise,
one frame per 1/7.5 s of simulated time): the iterative servo of today and the
one-step servo from the last calibration and from a nominal prior, with frames
per pose, simulated bench seconds and the identified error over σ.

Human lines first; the last line is one JSON object.

    python benchmarks/design.py [--quick]

--quick: a 12-pose self-calibration design on a 10° candidate grid, classical candidates on
a 9 x 7 image grid at 3 Θ levels (the same code paths; the ratios then differ).
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from xyt_core.design.bench_time import BenchTiming
from xyt_core.design.information import DESIGN_NOISE
from xyt_core.design.optimal import (
    design_classical,
    design_self_calibration,
    paper_classical_design,
    paper_self_calibration_design,
)
from xyt_core.design.result import DesignError, sigma_ratio
from xyt_core.identification.solver import identify_self_calibration
from xyt_core.model.kinematics import (
    CameraParameters,
    JointLimits,
    KinematicParameters,
    robot_to_image,
)
from xyt_core.model.paper import PAPER_CAMERA, PAPER_SELF_CALIBRATION
from xyt_core.protocol.rig import CentroidSample, Joints, Recorder, UnidirectionalRig
from xyt_core.protocol.self_collection import collect_self_calibration
from xyt_core.protocol.servo import PosePredictor, correct_servo_residuals
from xyt_driver.sim_model import SimulatedStage

TRUTH = PAPER_SELF_CALIBRATION  # sim.yaml's truth
CAMERA = PAPER_CAMERA
LIMITS = JointLimits(-7.5e-3, 7.5e-3, -7.5e-3, 7.5e-3, -2 * math.pi, 2 * math.pi)
TIMING = BenchTiming()
UNITS = {"gamma": 1e6, "length": 1e9, "tau": 1e6, "zeta": 1e6, "u0": 1e3, "v0": 1e3}
LABELS = {"gamma": "urad", "length": "nm", "tau": "urad", "zeta": "urad", "u0": "mpx", "v0": "mpx"}


class SimRig:
    """rig.Rig on SimulatedStage with a simulated clock and a camera (eq. 8 + noise)."""

    def __init__(self, start: tuple[float, float, float], seed: int) -> None:
        self.stage = SimulatedStage(params=TRUTH, limits=LIMITS, seed=seed, initial=start)
        self.rng = np.random.default_rng(seed + 1000)
        self.t = 0.0
        self.frames = 0
        self.moves = 0

    def _joints(self) -> Joints:
        return Joints(*(float(v) for v in self.stage.joint_readings(self.t)))

    def move(self, x: float, y: float, theta: float) -> Joints:
        self.t = self.stage.move_to((x, y, theta), self.t) + TIMING.move_overhead_s
        self.moves += 1
        return self._joints()

    def measure(self) -> tuple[CentroidSample, Joints]:
        self.t += TIMING.frame_period_s
        self.frames += 1
        w = robot_to_image(self.stage.tool_tip(self.t), CAMERA)
        w = w + self.rng.normal(0.0, DESIGN_NOISE.centroid_sigma_px, 2)
        return CentroidSample(True, float(w[0]), float(w[1]), self.t), self._joints()

    def cancelled(self) -> bool:
        return False


def run_servo(design, prior, camera, one_step: bool, seed: int = 3) -> dict:
    """The design's poses through collect_self_calibration on a SimRig."""
    target = design.target_px
    rig = SimRig((float(design.x[0]), float(design.y[0]), float(design.theta[0])), seed)
    predictor = PosePredictor(prior, camera, *target)
    jac = predictor.jacobian
    got = collect_self_calibration(
        UnidirectionalRig(rig, TIMING.approach_margin_m),
        design.theta,
        target,
        (float(design.x[0]), float(design.y[0])),
        Recorder("self"),
        jacobian=jac,
        predictor=predictor if one_step else None,
    )
    x, y = correct_servo_residuals(got.x, got.y, got.u, got.v, target, got.jacobian)
    result = identify_self_calibration(x, y, np.array(got.theta))
    truth = np.array([TRUTH.gamma, TRUTH.length, TRUTH.tau])
    return {
        "poses": len(got),
        "failed": len(got.failed),
        "frames": rig.frames,
        "frames_per_pose": got.frames_per_pose,
        "moves": rig.moves,
        "bench_s": rig.t,
        "error_over_sigma": {
            n: float((v - t) / s)
            for n, v, t, s in zip(result.names, result.values, truth, result.std_dev, strict=True)
        },
    }


def show(name: str, design, preset) -> dict:
    ratio = sigma_ratio(design, preset)
    print(
        f"{name}: {len(design)} points, {design.frames} frame(s) each ({design.notes[0]}), "
        f"{design.bench_s:.1f} bench s (preset {len(preset)} points, {preset.bench_s:.1f} s)"
    )
    for n in design.names:
        k = UNITS[n]
        print(f"  {n:6s} sigma {design.sigma[n] * k:9.4g} {LABELS[n]:4s}  preset "
              f"{preset.sigma[n] * k:9.4g}  ratio {ratio[n]:.3f}")  # fmt: skip
    return {
        "points": len(design),
        "frames_per_measurement": design.frames,
        "shape": design.notes[0],
        "predicted_sigma": design.sigma,
        "preset_sigma": preset.sigma,
        "sigma_ratio": ratio,
        "bench_s": design.bench_s,
        "preset_bench_s": preset.bench_s,
        "preset_points": len(preset),
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick",
        action="store_true",
        help="a 12-pose self design on a 10° grid, classical candidates on a 9 x 7 grid",
    )
    args = parser.parse_args(argv)
    print(f"noise: {DESIGN_NOISE}; timing: {TIMING}")
    out: dict = {"quick": args.quick}
    self_preset = paper_self_calibration_design(TRUTH, CAMERA, timing=TIMING)
    if args.quick:
        self_size = {"n_points": 12, "step": math.radians(10.0)}
        cla_grid = {"grid": (9, 7), "theta_levels_options": (3,)}
    else:
        self_size, cla_grid = {"target_sigma": self_preset.sigma}, {}
    self_design = design_self_calibration(TRUTH, CAMERA, limits=LIMITS, timing=TIMING, **self_size)
    out["self"] = show("self-calibration at the preset's sigma", self_design, self_preset)

    nominal = KinematicParameters(gamma=0.0, length=80e-6, tau=TRUTH.tau + 0.1)
    nominal_camera = CameraParameters(CAMERA.scale, CAMERA.zeta, CAMERA.u0 + 5.0, CAMERA.v0 - 3.0)
    runs = {
        "iterative_servo": run_servo(self_design, TRUTH, CAMERA, one_step=False),
        "one_step_last_calibration": run_servo(self_design, TRUTH, CAMERA, one_step=True),
        "one_step_nominal_prior": run_servo(self_design, nominal, nominal_camera, one_step=True),
    }
    for name, r in runs.items():
        eos = ", ".join(f"{n} {v:+.2f}" for n, v in r["error_over_sigma"].items())
        print(
            f"  simulated rig, {name}: {r['poses']} poses, {r['frames_per_pose']:.3f} "
            f"frames/pose, {r['moves']} moves, {r['bench_s']:.1f} bench s; error/sigma {eos}"
        )
    out["self"]["simulated"] = runs

    cla_preset = paper_classical_design(TRUTH, CAMERA, timing=TIMING)
    cla_design = design_classical(
        TRUTH, CAMERA, target_sigma=cla_preset.sigma, limits=LIMITS, timing=TIMING, **cla_grid
    )
    out["classical"] = show("classical at the preset's sigma", cla_design, cla_preset)
    s = math.hypot(DESIGN_NOISE.centroid_sigma_px, DESIGN_NOISE.joint_sigma_m / CAMERA.scale)
    bound_n = (s * CAMERA.scale / cla_preset.sigma["length"]) ** 2
    print(f"  L bound: sigma_L >= s lambda / sqrt(N) at every design (s = {s:.3f} px per axis): "
          f"the preset's sigma_L needs N >= {bound_n:.0f} settled points")  # fmt: skip
    out["classical"]["length_bound_points"] = bound_n
    for budget in (60.0, 30.0):
        d = design_classical(
            TRUTH, CAMERA, max_bench_s=budget, limits=LIMITS, timing=TIMING, **cla_grid
        )
        out["classical"][f"within_{budget:.0f}_s"] = show(
            f"classical, most precise within {budget:.0f} bench s", d, cla_preset
        )
    try:
        design_classical(
            TRUTH, CAMERA, target_sigma=cla_preset.sigma, max_bench_s=60.0, limits=LIMITS,
            timing=TIMING, **cla_grid,
        )  # fmt: skip
        refused = None
    except DesignError as exc:
        refused = str(exc)
        print(f"  refused: {refused}")
    out["classical"]["preset_sigma_within_60_s"] = refused

    one = runs["one_step_last_calibration"]
    targets = {
        "self_bench_s_le_30": bool(one["bench_s"] <= 30.0 and self_design.bench_s <= 30.0),
        "self_sigma_ratio_le_1": all(r <= 1.0 + 1e-9 for r in out["self"]["sigma_ratio"].values()),
        "self_frames_per_pose_le_2": bool(one["frames_per_pose"] <= 2.0),
        "classical_bench_s_le_60_with_sigma_ratio_le_1": refused is None,
    }
    out["targets"] = targets
    print("targets: " + ", ".join(f"{k} {'met' if v else 'NOT met'}" for k, v in targets.items()))
    print(json.dumps(out, default=float))


if __name__ == "__main__":
    main()

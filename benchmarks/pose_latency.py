"""Benchmark: where a pose's time goes on the simulated graph, sequential vs pipelined.

Starts the simulated graph (sim_stage, sim_camera, vision_node, calibration_node),
calibrates the scale (1 repetition), then runs the same classical sequence of
`--measurements` points with calibration_node's `pipeline` off and on. Per run it
prints the bench seconds (node clock, first goal to last frame used) per
measurement and the node's latency log (`RosRig.latency`: goal to settled, settled
to result, settled to frame, frame to camera_info, frame to centroid, idle before
the next goal; means and maxima over the run, simulated ms), and BenchTiming's
prediction of the same poses with `move_overhead_s` = 0, so the per-move latency the
model misses is (bench_s - predicted) / moves.

    python benchmarks/pose_latency.py [--time-scale 1.0] [--measurements 60] [--quick]

The last line is one JSON object: per mode `bench_s`, `measurements`, `moves`,
`per_measurement_s`, `latency` (name -> [mean_s, max_s, n]) and `overhead_per_move_s`.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
from pathlib import Path

import numpy as np
from xyt_core.design.bench_time import BenchTiming
from xyt_core.records.dataset import read_dataset

LATENCY = re.compile(r"(\w[\w ]*?) (\d+) ms \(max (\d+), n=(\d+)\)")


def _latency(log: str, sequence: str) -> tuple[int, dict[str, list[float]]]:
    """(moves, name -> [mean s, max s, n]) of the last `sequence` run in the node's log."""
    lines = [ln for ln in log.splitlines() if f"{sequence}: " in ln and "bench s" in ln]
    if not lines:
        return 0, {}
    line = lines[-1]
    moves = int(re.search(rf"{sequence}: (\d+) moves", line).group(1))
    spans = line.split("); ", 1)[1] if "); " in line else ""
    return moves, {
        m.group(1).strip(): [int(m.group(2)) * 1e-3, int(m.group(3)) * 1e-3, int(m.group(4))]
        for m in LATENCY.finditer(spans)
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--measurements", type=int, default=60)
    parser.add_argument("--workdir", type=Path, default=None)
    parser.add_argument("--quick", action="store_true", help="6 measurements per mode")
    args = parser.parse_args(argv)
    if args.quick:
        args.measurements = 6

    from xyt_calibration.self_calib import CalibrationClient, GoalFailed
    from xyt_calibration.sim_graph import SimGraph, graph_node
    from xyt_common.requests import parameter_client, set_parameter
    from xyt_common.ros_domain import claim_domain_id

    work = args.workdir or Path(tempfile.mkdtemp(prefix="xyt-pose-latency-"))
    params = {
        "calibration_node": {
            "store_dir": str(work / "calibration"),
            "data_dir": str(work / "sessions"),
            "report_dir": str(work / "reports"),
            "record_sessions": False,
        }
    }
    claim_domain_id()
    out: dict[str, dict] = {}
    graph = SimGraph(time_scale=args.time_scale, params=params, log_dir=work / "logs")
    with graph_node(graph, "pose_latency", sim_time=False) as node:
        client = CalibrationClient(node)
        setter = parameter_client(node, "calibration_node")
        refused = {"classical": {"squares": 5, "measurements": 1}, "scale": {"width": -1.0}}
        for kind, fields in refused.items():  # a fresh client's first goal response can be
            for _ in range(6):  # lost: round-trip a goal the node refuses first
                try:
                    client.run(kind, client.goal(kind, **fields), None, 20.0)
                    break
                except GoalFailed:
                    continue
        status, result = client.run(
            "scale", client.goal("scale", repetitions=1, apply=True), None, 600.0
        )
        print(f"scale: {result.message}")
        for mode, on in (("sequential", False), ("pipelined", True)):
            if not set_parameter(setter, "pipeline", on):
                raise RuntimeError(f"calibration_node refused pipeline={on}")
            status, result = client.run(
                "classical",
                client.goal("classical", measurements=args.measurements, seed=1),
                None,
                1200.0,
            )
            data = read_dataset(result.dataset_path)
            log = (work / "logs" / "calibration_node.log").read_text(errors="replace")
            moves, latency = _latency(log, "classical")
            predicted = BenchTiming().sequence_s(data.x, data.y, data.theta)
            n = len(data)
            entry = {
                "bench_s": result.bench_s,
                "measurements": n,
                "moves": moves,
                "per_measurement_s": result.bench_s / n,
                "predicted_bench_s_no_overhead": predicted,
                "overhead_per_move_s": (result.bench_s - predicted) / moves if moves else None,
                "latency": latency,
                "stamp_spacing_s": float(np.median(np.diff(data.stamp))),
            }
            out[mode] = entry
            print(
                f"{mode}: {n} measurements, {moves} moves, {result.bench_s:.2f} bench s "
                f"({result.bench_s / n * 1e3:.0f} ms each; BenchTiming without overhead "
                f"{predicted:.2f} s: {entry['overhead_per_move_s'] * 1e3:.0f} ms per move more)"
            )
            for name, (mean, peak, count) in latency.items():
                print(f"  {name}: {mean * 1e3:.0f} ms (max {peak * 1e3:.0f}, n={count})")
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Every benchmark's short mode runs and prints its JSON line with every key, typed.

Each script under `benchmarks/` is registered in `BENCHMARKS` with the arguments of its
short mode (`--quick`, or `--smoke` where `--quick` is itself a figure of record) and
the keys its last stdout line must hold, with their types: a benchmark that breaks, or
drops or renames a key, fails here; a new script that is not registered fails
`test_every_benchmark_is_registered`. The figures themselves are not checked (they are
timing- and machine-dependent, and the short modes are too small for them): full runs
stay manual.

The module runs all short modes as processes, in two lanes (the graphs one at a time,
the light ones beside them), longest first, from the first test that needs one
(`runner`); each test then waits for its own.
The simulated graphs' short modes run at 4x real time (`--time-scale 4`, where a
script's default is 1x: what they test is the code path, not the figures).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BENCHMARKS_DIR = ROOT / "benchmarks"
#: Two lanes: the graph lane runs the short modes that start a simulated graph or node
#: processes one at a time, the light lane the others beside it. Two graphs at once on two
#: cores only slow each other: calibration_sim's and accuracy's short modes took 137 s
#: and 104 s alone, 335 s and 221 s side by side (a graph that cannot keep up counts its
#: latencies in simulated seconds and renders frames for them: a higher time scale buys
#: no wall time either, 8x took as long as 4x)
#: [s] longest one short mode may take on a loaded machine
TIMEOUT = 600.0

NUMBER = (int, float)
OPTIONAL_NUMBER = (int, float, type(None))


@dataclass(frozen=True)
class Row:
    """A benchmark's short mode: arguments and keys → types."""

    args: tuple[str, ...]
    keys: dict[str, type | tuple[type, ...]]
    #: [s] about how long it takes (idle, alone): the longest start first
    seconds: float = 10.0
    #: starts a simulated graph or node processes (the graph lane), else the light lane
    graph: bool = True


BENCHMARKS: dict[str, Row] = {
    "accuracy": Row(
        ("--smoke",),
        {
            "error_budget": str,
            "budget_seed": int,
            "plain": dict,
            "bench_s": NUMBER,
            "self_vs_classical_sigma": dict,
            "compensated": dict,
            "predicted_over_measured": dict,
            "drift": dict,
            "steps": dict,
            "truth": dict,
        },
        seconds=104.0,
    ),
    "bags": Row(
        ("--quick",),
        {
            "record_mb_s": NUMBER,
            "record_frames": int,
            "record_dropped": int,
            "record_lost_in_transport": int,
            "record_received": int,
            "record_offered": int,
            "record_fps": NUMBER,
            "writer_mb_s": NUMBER,
            "loss_free_fps": NUMBER,
            "rate_sweep": dict,
            "live_session": dict,
            "replay_timing_error_ms": NUMBER,
            "replay_timing_error_p95_ms": NUMBER,
            "replay_messages": int,
            "reidentify_s": NUMBER,
            "reidentify_measurements": int,
            "reidentify_error": dict,
        },
        seconds=23.0,
    ),
    "calibration_sim": Row(
        ("--smoke", "--time-scale", "4"),
        {
            "time_scale": NUMBER,
            "frame_rate_hz": NUMBER,
            "quick": bool,
            "scale": dict,
            "self": dict,
            "classical": dict,
            "validation": dict,
            "self_no_prior": dict,
            "targets": dict,
            "commission": dict,
        },
        seconds=137.0,
    ),
    "camera": Row(
        ("--quick",),
        {
            "genicam_fps": dict,
            "genicam_latency_ms": dict,
            "stamp_error_us": dict,
            "reconnect_s": NUMBER,
            "self_bench_s": dict,
        },
        seconds=4.0,
        graph=False,
    ),
    "design": Row(
        ("--quick",),
        {"quick": bool, "self": dict, "classical": dict, "targets": dict},
        graph=False,
    ),
    "driver": Row(
        ("--quick",),
        {
            "joint_state_hz": NUMBER,
            "joint_state_max_gap_ms": NUMBER,
            "move_latency_ms": NUMBER,
            "move_latency_from_send_ms": NUMBER,
            "move_latency_from_send_p95_ms": NUMBER,
            "move_latency_to_stamp_ms": NUMBER,
            "cancel_stop_ms": NUMBER,
            "cancel_stop_command_ms": NUMBER,
            "reconnect_s": NUMBER,
            "silent_controller_stall_s": NUMBER,
            "faults": dict,
            "node_alive": bool,
        },
        seconds=12.0,
    ),
    "extended_model": Row(
        ("--quick",),
        {"budget": str, "seeds": dict, "quick": bool, "targets_met": dict},
        graph=False,
    ),
    "identification": Row(
        ("--quick",),
        {"self": dict, "classical": dict},
        graph=False,
    ),
    "pose_latency": Row(
        ("--quick", "--time-scale", "4"),
        {"sequential": dict, "pipelined": dict},
        seconds=23.0,
    ),
    "robustness": Row(
        ("--quick",),
        {
            "bad_requests": int,
            "answered": int,
            "refused": int,
            "node_deaths": int,
            "hangs": int,
            "written_outside_roots": int,
            "problems": list,
            "kill9": dict,
            "identify_100k": dict,
            "burst": dict,
            "second_instance": str,
            "links_escaped": int,
            "race_escapes": int,
            "race_tries": int,
            "yaml_bomb_s": NUMBER,
        },
        seconds=58.0,
    ),
    "self_compensation": Row(
        ("--quick",),
        {"full": bool, "quick": bool, "results": dict},
        graph=False,
    ),
    "vision": Row(
        ("--quick",),
        {
            "rms_px": NUMBER,
            "bias_px": NUMBER,
            "binary_rms_px": NUMBER,
            "fps": NUMBER,
            "latency_ms": OPTIONAL_NUMBER,
            "moments_rms_px": NUMBER,
            "render_fps": NUMBER,
            "frames": int,
        },
        seconds=7.0,
        graph=False,
    ),
}


def _own_domain_env() -> dict[str, str]:
    """This process's environment without its ROS domain claim: each benchmark claims a
    domain of its own (`claim_domain_id`), so that graphs running side by side never
    see each other's goals (two sim_stage on one domain answered each other's moves)."""
    env = {
        k: v for k, v in os.environ.items() if k not in ("ROS_DOMAIN_ID", "XYT_DOMAIN_CLAIMED_BY")
    }
    env["PYTHONUNBUFFERED"] = "1"
    return env


@dataclass
class Run:
    """One short mode's process and what it gave."""

    name: str
    done: threading.Event = field(default_factory=threading.Event)
    returncode: int | None = None
    stdout: str = ""
    stderr: str = ""
    seconds: float = 0.0


class Runner:
    """Runs the selected short modes in two lanes (graph, light), longest first in each."""

    def __init__(self, names: list[str]) -> None:
        self.runs = {n: Run(n) for n in names}
        order = sorted(names, key=lambda n: -BENCHMARKS[n].seconds)
        lanes = [
            [n for n in order if BENCHMARKS[n].graph],
            [n for n in order if not BENCHMARKS[n].graph],
        ]
        self._threads = [
            threading.Thread(target=self._work, args=(lane,), daemon=True) for lane in lanes if lane
        ]
        for t in self._threads:
            t.start()

    def _work(self, lane: list[str]) -> None:
        for name in lane:
            run = self.runs[name]
            script = BENCHMARKS_DIR / f"{run.name}.py"
            start = time.monotonic()
            try:
                proc = subprocess.run(
                    [sys.executable, str(script), *BENCHMARKS[run.name].args],
                    capture_output=True,
                    text=True,
                    timeout=TIMEOUT,
                    cwd=ROOT,
                    env=_own_domain_env(),
                    check=False,
                )
                run.returncode, run.stdout, run.stderr = proc.returncode, proc.stdout, proc.stderr
            except subprocess.TimeoutExpired as exc:
                run.stdout = exc.stdout if isinstance(exc.stdout, str) else ""
                run.stderr = f"timed out after {TIMEOUT:.0f} s"
            except Exception as exc:  # noqa: BLE001 - a worker that dies must not hang its test
                run.returncode, run.stderr = -1, f"the runner failed: {exc!r}"
            finally:
                run.seconds = time.monotonic() - start
                run.done.set()

    def result(self, name: str) -> Run:
        run = self.runs[name]
        if not run.done.wait(len(self.runs) * TIMEOUT):
            pytest.fail(f"{name}: no result")
        return run


@pytest.fixture(scope="module")
def runner(request: pytest.FixtureRequest) -> Runner:
    """The short modes of the benchmarks this session selected, started together."""
    selected = [
        item.callspec.params["name"]
        for item in request.session.items
        if item.module is request.module and hasattr(item, "callspec")
    ]
    return Runner(sorted(set(selected)))


def test_every_benchmark_is_registered():
    scripts = {p.stem for p in BENCHMARKS_DIR.glob("*.py")}
    assert scripts - set(BENCHMARKS) == set(), (
        "benchmarks without a row in BENCHMARKS (short-mode arguments and JSON keys)"
    )
    assert set(BENCHMARKS) - scripts == set(), "rows of BENCHMARKS without a script"


def _params() -> list:
    return [
        # every short mode is a process (the ROS-free ones too), started by the module's
        # runner while other tests of the module run: all carry the `ros` marker
        pytest.param(name, marks=[pytest.mark.ros], id=name)
        for name in sorted(BENCHMARKS)
    ]


@pytest.mark.slow
@pytest.mark.timeout(len(BENCHMARKS) * TIMEOUT)  # it waits for the runs queued before it
@pytest.mark.parametrize("name", _params())
def test_short_mode_prints_every_key(runner, name):
    run = runner.result(name)
    row = BENCHMARKS[name]
    tail = f"\n--- stdout ---\n{run.stdout[-3000:]}\n--- stderr ---\n{run.stderr[-3000:]}"
    assert run.returncode == 0, f"{name} {' '.join(row.args)}: exit {run.returncode}{tail}"
    lines = run.stdout.strip().splitlines()
    assert lines, f"{name}: no output{tail}"
    try:
        out = json.loads(lines[-1])
    except json.JSONDecodeError as exc:
        pytest.fail(f"{name}: the last line is not one JSON object ({exc}){tail}")
    assert isinstance(out, dict), f"{name}: the last line is not one JSON object{tail}"
    missing = sorted(set(row.keys) - set(out))
    assert not missing, f"{name}: keys missing from the JSON line: {missing}{tail}"
    wrong = {
        key: type(out[key]).__name__
        for key, kind in row.keys.items()
        if not isinstance(out[key], kind) or (kind is NUMBER and isinstance(out[key], bool))
    }
    assert not wrong, f"{name}: keys of the wrong type: {wrong}"
    print(f"{name} {' '.join(row.args)}: {run.seconds:.1f} s")

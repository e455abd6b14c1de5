"""self_calib: argument parsing (plain), and `self_calib --sim` end to end (processes)."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("xyt_interfaces", reason="needs the built workspace (scripts/setup.sh)")

from xyt_calibration.self_calib import (  # noqa: E402
    GoalFailed,
    ProgressBar,
    build_goal,
    describe_result,
    parse,
)
from xyt_core.records.dataset import read_dataset  # noqa: E402


class _FakeClient:
    def goal(self, kind, **fields):
        return (kind, fields)


def test_default_subcommand_is_self_and_goals_are_si():
    args = parse(["--sim", "--poses", "12", "--step-deg", "30", "--target", "500", "380"])
    assert args.command == "self" and args.sim
    kind, fields = build_goal(_FakeClient(), args)
    assert kind == "self" and fields["poses"] == 12
    assert fields["theta_step"] == pytest.approx(math.radians(30))
    assert (fields["target_u"], fields["target_v"]) == (500.0, 380.0) and fields["use_target"]
    assert fields["apply"] is True
    kind, fields = build_goal(_FakeClient(), parse(["scale", "--width", "250", "--no-apply"]))
    assert kind == "scale" and fields["width"] == pytest.approx(250e-6) and not fields["apply"]
    kind, fields = build_goal(_FakeClient(), parse(["move", "robot", "200", "150"]))
    assert (fields["a"], fields["b"]) == pytest.approx((200e-6, 150e-6))
    kind, fields = build_goal(_FakeClient(), parse(["move", "image", "500", "350"]))
    assert (fields["a"], fields["b"]) == (500.0, 350.0)
    assert parse(["validate", "--model", "self"]).command == "validate"


def test_reanchor_goal_is_si_and_its_result_reads_in_micrometres():
    kind, fields = build_goal(
        _FakeClient(),
        parse(
            [
                "reanchor",
                "--poses",
                "6",
                "--start-deg",
                "30",
                "--target-sigma-um",
                "0.2",
                "--no-apply",
            ]
        ),  # fmt: skip
    )
    assert kind == "reanchor" and fields["poses"] == 6 and not fields["apply"]
    assert fields["theta_start"] == pytest.approx(math.radians(30))
    assert fields["target_sigma"] == pytest.approx(0.2e-6) and "use_target" not in fields
    from xyt_interfaces.action import MoveToolTip, Reanchor

    result = Reanchor.Result(
        poses=4, bench_s=6.9, tip_shift_m=1.52e-6, tip_shift_sigma_m=0.097e-6,
        tool_drift_m=0.46e-6, tool_drift_sigma_m=0.05e-6, image_drift_px=0.8,
        image_drift_sigma_px=0.02, residual_rms_px=0.1,
    )  # fmt: skip
    text = "\n".join(describe_result("reanchor", result))
    assert "4 poses, 6.9 s" in text and "shifted 1.520 ± 0.097 µm" in text
    move = MoveToolTip.Result(robot_covariance=[4e-14, 0.0, 0.0, 9e-14], drift_compensated=True)
    text = "\n".join(describe_result("move", move))
    assert "predicted sigma x 0.200 µm, y 0.300 µm, drift compensated" in text


def test_resume_reaches_the_self_and_classical_goals():
    _, fields = build_goal(_FakeClient(), parse(["--poses", "12", "--resume", "a/run-self.csv"]))
    assert fields["resume_dataset"] == "a/run-self.csv" and fields["poses"] == 12
    _, fields = build_goal(_FakeClient(), parse(["classical", "--resume", "b.csv"]))
    assert fields["resume_dataset"] == "b.csv"
    assert build_goal(_FakeClient(), parse(["self"]))[1]["resume_dataset"] == ""


def test_design_options_become_goal_fields_and_the_result_shows_bench_time():
    args = parse(["--design", "optimal", "--target-sigma", "length=20e-9",
                  "--target-sigma", "gamma=1e-4", "--max-bench-s", "30"])  # fmt: skip
    kind, fields = build_goal(_FakeClient(), args)
    assert kind == "self" and fields["design"] == "optimal" and fields["poses"] == 0
    assert fields["target_sigma_names"] == ["length", "gamma"]
    assert fields["target_sigma_values"] == [20e-9, 1e-4] and fields["max_bench_s"] == 30.0
    kind, fields = build_goal(_FakeClient(), parse(["classical", "--design", "optimal"]))
    assert kind == "classical" and fields["design"] == "optimal" and fields["measurements"] == 0
    assert build_goal(_FakeClient(), parse([]))[1]["design"] == ""
    with pytest.raises(GoalFailed, match="NAME=VALUE"):
        build_goal(_FakeClient(), parse(["--target-sigma", "length"]))
    from xyt_interfaces.action import SelfCalibrate

    result = SelfCalibrate.Result(
        predicted_names=["gamma", "length", "tau"], predicted_sigma=[1e-4, 16e-9, 2e-4],
        predicted_bench_s=24.0, bench_s=25.5, frames=73, frames_per_pose=73 / 72,
    )  # fmt: skip
    text = "\n".join(describe_result("self", result))
    assert "length 16 nm" in text and "predicted 24.0 bench s" in text
    assert "bench time 25.5 s, 73 frames, 1.01 frames per pose" in text


def test_commission_goal_is_si_and_its_result_reads_as_steps_and_verdict():
    args = parse(["commission", "--poses", "24", "--step-deg", "15", "--max-bench-s", "40",
                  "--resume", "run-commission.json"])  # fmt: skip
    kind, fields = build_goal(_FakeClient(), args)
    assert kind == "commission" and fields["self_poses"] == 24
    assert fields["self_theta_step"] == pytest.approx(math.radians(15))
    assert fields["classical_max_bench_s"] == 40.0 and fields["classical_design"] == "optimal"
    assert fields["error_model"] == "extended" and fields["cycles"] == 30
    assert fields["resume"] == "run-commission.json" and not fields["skip_reference"]
    from xyt_calibration.commission_cli import describe_commission
    from xyt_interfaces.action import Commission

    result = Commission.Result(
        active_model="classical", ap_m=0.31e-6, rp_m=0.05e-6,
        predicted_sigma_m=[0.1e-6] * 5, measured_sigma_m=[0.12e-6] * 5,
        steps=["scale", "self"], step_status=["done", "done"], step_bench_s=[11.0, 30.5],
        step_reports=["r/scale", "r/self"], bench_s=41.5, record_path="s/c.json",
    )  # fmt: skip
    text = "\n".join(describe_commission(result))
    assert "self                done        30.5 bench s  r/self" in text
    assert "total" in text and "41.5 bench s" in text
    assert "the classical model is active, AP 0.310 µm, RP 0.050 µm" in text
    assert "predicted 0.100, 0.100" in text and "Record: s/c.json" in text


def test_error_budget_and_seed_reach_both_simulated_nodes(tmp_path, monkeypatch):
    from xyt_calibration.demo import DemoConfig
    from xyt_calibration.sim_graph import SimGraph

    args = parse(["--sim", "--error-budget", "bench", "--budget-seed", "3"])
    assert (args.error_budget, args.budget_seed) == ("bench", 3)
    assert (parse(["--sim"]).error_budget, parse(["--sim"]).budget_seed) == ("ideal", 0)
    assert (DemoConfig().error_budget, DemoConfig().budget_seed) == ("ideal", 0)
    graph = SimGraph(error_budget="bench", budget_seed=3, log_dir=tmp_path)
    for node in ("sim_stage", "sim_camera"):
        command = graph.command(node)
        assert "error_budget:=bench" in command and "budget_seed:=3" in command
    assert not any("error_budget" in a for a in graph.command("vision_node"))
    budget_file = tmp_path / "mine.yaml"
    budget_file.write_text("base: bench\n")
    monkeypatch.chdir(tmp_path)
    graph = SimGraph(error_budget="mine.yaml", log_dir=tmp_path)  # relative: made absolute
    assert f"error_budget:={budget_file}" in graph.command("sim_stage")
    assert "budget_seed:=0" in SimGraph(log_dir=tmp_path).command("sim_camera")


@pytest.mark.ros
def test_self_calib_sim_with_a_bad_budget_fails_naming_the_key(tmp_path):
    budget_file = tmp_path / "bad.yaml"
    budget_file.write_text("rotary:\n  runout_9_m: 1.0e-6\n")
    cmd = _self_calib("--sim", "--error-budget", str(budget_file), "--workdir", str(tmp_path))
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "rotary.runout_9_m" in done.stderr and "exited with code 2" in done.stderr


def test_progress_bar_writes_plain_lines_when_not_a_terminal(tmp_path):
    out = (tmp_path / "bar.txt").open("w")
    bar = ProgressBar("SelfCalibrate", stream=out)
    bar.update(0.0, "pose 0/72")
    bar.update(1.0, "pose 72/72")
    bar.close()
    out.close()
    text = (tmp_path / "bar.txt").read_text().splitlines()
    assert text[0].startswith("SelfCalibrate [") and "0.0%" in text[0]
    assert "100.0% pose 72/72" in text[-1]


def _self_calib(*args: str) -> list[str]:
    from xyt_testing.ros import executable_path

    return [sys.executable, str(executable_path("xyt_calibration", "self_calib")), *args]


@pytest.mark.ros
@pytest.mark.slow
def test_self_calib_sim_exits_0_with_a_report(tmp_path):
    cmd = _self_calib(
        "--sim",
        "--poses",
        "4",
        "--step-deg",
        "90",
        "--time-scale",
        "4",
        "--workdir",
        str(tmp_path),
        "--timeout",
        "400",
    )
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    lines = done.stdout.splitlines()
    report = Path(next(line for line in lines if line.startswith("Report: "))[8:])
    assert (report / "summary.md").is_file() and (report / "self-calibration.png").is_file()
    assert any(line.strip().startswith("L = ") and "µm" in line for line in lines)
    assert any(line.strip().startswith("τ = ") and "±" in line for line in lines)
    assert "SelfCalibrate [" in done.stderr  # the progress bar
    assert (tmp_path / "calibration" / "calibration.yaml").is_file()


@pytest.mark.ros
@pytest.mark.slow
def test_ctrl_c_cancels_cleanly_and_keeps_the_samples(tmp_path):
    cmd = _self_calib("--sim", "--poses", "72", "--time-scale", "4", "--workdir", str(tmp_path))
    log = (tmp_path / "out.txt").open("w")
    err = (tmp_path / "err.txt").open("w")

    # SIGINT as a terminal's Ctrl-C delivers it: a shell that started this suite in the
    # background (`cmd &` without job control) left SIGINT ignored, and a child inherits that.
    def default_sigint() -> None:
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    proc = subprocess.Popen(cmd, stdout=log, stderr=err, text=True, preexec_fn=default_sigint)
    try:
        deadline = time.monotonic() + 300
        while (
            max(
                map(int, re.findall(r"pose (\d+)/72", (tmp_path / "err.txt").read_text())),
                default=0,
            )
            < 3
        ):
            assert proc.poll() is None, (tmp_path / "err.txt").read_text()
            assert time.monotonic() < deadline, "no progress within 300 s"
            time.sleep(0.2)
        os.kill(proc.pid, signal.SIGINT)
        rc = proc.wait(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        log.close()
        err.close()
    out, errors = (tmp_path / "out.txt").read_text(), (tmp_path / "err.txt").read_text()
    assert rc == 130, out + errors
    assert "cancelled" in errors
    partial = Path(
        next(line for line in out.splitlines() if "Dataset (partial)" in line).split(": ", 1)[1]
    )
    data = read_dataset(partial)
    assert 3 <= len(data) < 72 and not data.truncated
    # Every process of the simulated graph is gone.
    left = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True)
    assert left.stdout.strip() == ""

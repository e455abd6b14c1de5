"""The commissioning's orchestration against the rig fakes (`xyt_testing.rigs`, no ROS):
step order, the choice of model, resume after an interruption inside the classical step."""

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from xyt_core.protocol.commissioning import (
    STEPS,
    CommissionRecord,
    CommissionRequest,
    StepRecord,
    choose,
    read_record,
    run_commissioning,
)
from xyt_core.protocol.rig import Cancelled, ProcedureError
from xyt_core.protocol.run_classical import ClassicalRequest
from xyt_core.protocol.run_scale import ScaleRequest
from xyt_core.protocol.run_self import SelfRequest
from xyt_core.protocol.session import CalibrationSession, IdentificationRunner, SessionSettings
from xyt_core.protocol.state import CalibrationState, Refused
from xyt_core.records.dataset import read_dataset
from xyt_core.records.store import CalibrationStore
from xyt_testing.rigs import CAMERA, TRUE, BenchClockedRig

RUNNER = IdentificationRunner()

#: small sizes: 24 poses at 15°, the classical paper trajectory of 120 points, 3 cycles
SMALL = CommissionRequest(
    scale=ScaleRequest(repetitions=2),
    self_request=SelfRequest(poses=24, theta_step=math.radians(15), seed=1),
    classical=ClassicalRequest(measurements=120, squares=5, seed=2),
    cycles=3,
    error_model="plain",
)


class Host:
    """A `CommissionHost` on BenchClockedRigs: a fresh rig (own seed) per session."""

    def __init__(self, tmp_path, unreferenced=()):
        self.state = CalibrationState(CalibrationStore(tmp_path / "store"))
        self.state.load()  # as calibration_node does at start: the store's active one
        self.settings = SessionSettings()
        self.sessions_dir = tmp_path / "sessions"
        self.reports_dir = tmp_path / "reports"
        self.sessions_dir.mkdir(exist_ok=True)
        self.reports_dir.mkdir(exist_ok=True)
        self.axes = tuple(unreferenced)
        self.referenced = []
        self.sequences = []  # the sessions opened, in order
        self.cancel = {}  # sequence -> cancel_after moves of its next rig
        self.rigs = []

    def unreferenced(self):
        return self.axes

    def reference(self, axes):
        self.referenced.append(axes)
        self.axes = ()
        return 12.5

    def session(self, sequence, settings, progress):
        rig = BenchClockedRig(seed=len(self.rigs) + 10)
        rig.cancel_after = self.cancel.pop(sequence, None)
        self.rigs.append(rig)
        self.sequences.append(sequence)
        return CalibrationSession(
            sequence, rig, self.state, RUNNER, sessions_dir=self.sessions_dir,
            reports_dir=self.reports_dir, settings=settings, progress=progress,
        )  # fmt: skip

    def resume_dataset(self, path):
        return read_dataset(path)

    def urdf_path(self):
        return str(self.state.store.urdf_path)


def _within(cal, truth, names, z=4.15):
    """Each parameter within the Bonferroni bound of a 1e-4 family rate (k = 3: 4.15 σ);
    a bias of a few σ (a wrong model, a mixed-up sample) still fails it."""
    for name in names:
        assert abs(getattr(cal, name) - getattr(truth, name)) < z * cal.sigma(name), name


def test_commissioning_runs_every_step_in_order_and_activates_the_better_model(tmp_path):
    host = Host(tmp_path, unreferenced=("theta",))
    events = []
    out = run_commissioning(host, SMALL, events.append)
    # every step in order, each bar from 0 to done, the ETA counting down
    started = [e.step for e in events if e.event is not None and e.event.stage == e.step]
    assert started == list(STEPS)
    assert [e.step for e in events if e.status == "done"] == list(STEPS)
    assert host.referenced == [("theta",)]
    assert host.sequences == ["scale", "self", "validate", "classical", "validate"]
    scale_etas = [e.eta_s for e in events if e.step == "scale" and e.status == "running"]
    assert scale_etas[0] > 5.0 and scale_etas[-1] < scale_etas[0]
    steps = out.record.steps
    assert all(steps[s].status == "done" for s in STEPS)
    # each step's result within the truth of the fakes
    self_cal = host.state.latest["self"]
    _within(self_cal, TRUE, ("gamma", "length", "tau"))
    classical = host.state.latest["classical"]
    _within(classical, TRUE, ("gamma", "length", "tau"))
    for name in ("zeta", "u0", "v0"):
        assert abs(getattr(classical, name) - getattr(CAMERA, name)) < 4.15 * classical.sigma(name)
    # the better validated model is active, with its figures in the verdict
    ap = {m: steps[f"validate-{m}"].ap_m for m in ("self", "classical")}
    best = min(ap, key=ap.get)
    assert out.verdict.model == best == host.state.active.method
    assert out.verdict.ap_m == ap[best] < 1e-6
    assert len(out.verdict.predicted_sigma_m) == len(out.verdict.measured_sigma_m) == 5
    # the measured σ per point is the attained positions' RMS about the target: the fakes'
    # 0.05 µm positioning and 0.05 px centroid noise, well under a micrometre
    assert all(0 < m < 1e-6 for m in out.verdict.measured_sigma_m)
    # bench seconds per step from the rig's clock, their sum the total
    for s in ("scale", "self", "validate-self", "classical", "validate-classical"):
        assert steps[s].bench_s > 0 and steps[s].predicted_bench_s > 0, s
    assert out.bench_s == pytest.approx(sum(steps[s].bench_s for s in STEPS))
    # one report linking each step's own report, ending with the verdict
    summary = (Path(out.report_path) / "summary.md").read_text()
    for s in ("scale", "self", "validate-self", "classical", "validate-classical"):
        assert Path(steps[s].report_path).name in summary
    assert summary.index("## Commissioning steps") < summary.index("## Verdict")
    assert f"Active: the {best} model" in summary
    assert (Path(out.report_path) / f"calibration-{best}.urdf").is_file()
    assert Path(out.urdf_path).is_file()


def test_an_interrupted_classical_step_resumes_from_its_samples(tmp_path):
    host = Host(tmp_path)
    host.cancel["classical"] = 60  # moves into the classical step's collection
    with pytest.raises(Cancelled):
        run_commissioning(host, SMALL)
    record_path = next(host.sessions_dir.glob("*-commission.json"))
    record = read_record(record_path, record_path.read_text())
    assert [record.steps[s].status for s in STEPS] == [
        "done", "done", "done", "done", "failed", "pending", "pending"
    ]  # fmt: skip
    partial = read_dataset(record.steps["classical"].partial_dataset)
    kept = int(np.sum(partial.sequence == "classical"))
    assert 0 < kept < 120
    # a node restarted meanwhile: a new state, the record and its calibrations on disk
    fresh = Host(tmp_path)
    out = run_commissioning(fresh, replace(SMALL, resume=record))
    assert fresh.sequences == ["classical", "validate"]  # the steps done are not run again
    steps = out.record.steps
    assert steps["classical"].resumed == kept
    data = read_dataset(steps["classical"].dataset_path)
    rows = data.select(data.sequence == "classical")
    places = list(zip(rows.pose.tolist(), rows.cycle.tolist(), strict=True))
    assert len(places) == len(set(places)) == 120  # no measurement taken twice
    # the kept rows are the interrupted run's, copied first
    assert np.array_equal(rows.u[:kept], partial.u[partial.sequence == "classical"])
    _within(fresh.state.latest["classical"], TRUE, ("gamma", "length", "tau"))
    assert out.verdict.model == fresh.state.active.method


def test_choice_of_model():
    record = CommissionRecord(Path("/nonexistent/c.json"))
    with pytest.raises(ProcedureError, match="neither model"):
        choose(record)
    record.steps["validate-self"] = StepRecord("done", ap_m=0.8e-6, rp_m=0.1e-6)
    assert choose(record).model == "self"  # the only one validated
    record.steps["validate-classical"] = StepRecord("done", ap_m=0.3e-6, rp_m=0.05e-6)
    verdict = choose(record)
    assert (verdict.model, verdict.ap_m) == ("classical", 0.3e-6)
    assert "self model AP 0.800 um" in verdict.other
    record.steps["validate-classical"].ap_m = 0.8e-6
    assert choose(record).model == "self"  # a tie keeps the self model


def test_a_malformed_record_is_refused():
    with pytest.raises(Refused, match="not a commissioning record"):
        read_record(Path("x.json"), "{not json")
    with pytest.raises(Refused, match="names the steps"):
        read_record(Path("x.json"), '{"version": 1, "steps": {"scale": {}}}')

"""Commissioning a new bench in one go, without ROS: every run in order, one record.

The steps (`STEPS`) compose the existing runs; none is a copy of one:

1. ``reference``: only the axes the driver reports unreferenced (the host's
   `CommissionHost.reference`);
2. ``scale``: ``run_scale`` (λ, ζ, the centroid σ), made active;
3. ``self``: ``run_self`` (the paper's 72 poses by default), made active;
4. ``validate-self``: ``run_validate`` of the self model (ISO 9283, 30 cycles). It comes
   before the classical calibration because it locates the self model's robot frame in
   the image (λ, ζ, u0, v0 beside γ, L, τ), the prior the classical design needs;
5. ``classical``: ``run_classical``, designed (``design`` "optimal", within a bench-time
   budget by default) with the extended error model, remembered, not yet active;
6. ``validate-classical``: ``run_validate`` of the classical model (through its extended
   model: the compensated accuracy beside the self model's plain one);
7. ``activate``: the model with the smaller validated AP becomes active (the store writes
   its URDF beside it, ``records.store``), and the verdict is written.

A `CommissionRecord` (JSON, in the sessions folder) is written after every step: what each
step gave (bench seconds, datasets, reports, validated AP / RP and σ per point, the
calibrations as YAML beside it). Resuming with it skips the steps done (their
calibrations are remembered again) and resumes an interrupted self or classical step
from its partial dataset (``resume``: `SelfRequest.resume`, `ClassicalRequest.resume`).
Progress goes out per step with the step's ETA from the bench-time model
(``commissioning_eta``). The report (``records.report.RunReport.add_commission``) links
each step's own report and ends with the verdict.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from xyt_core.model.iso9283 import ValidationSummary
from xyt_core.protocol.commissioning_eta import step_eta_s
from xyt_core.protocol.rig import BenchClock, ProcedureError
from xyt_core.protocol.run_classical import ClassicalRequest, run_classical
from xyt_core.protocol.run_common import DESIGN_OPTIMAL
from xyt_core.protocol.run_scale import ScaleRequest, run_scale
from xyt_core.protocol.run_self import SelfRequest, run_self
from xyt_core.protocol.run_validate import ValidateRequest, run_validate
from xyt_core.protocol.session import CalibrationSession, ProgressEvent, SessionSettings, utc_slug
from xyt_core.protocol.state import CalibrationState, Refused
from xyt_core.records.calibration import CalibrationFileError, read_calibration, write_calibration
from xyt_core.records.data_roots import atomic_write
from xyt_core.records.dataset import Dataset
from xyt_core.records.report import RunReport

__all__ = [
    "CLASSICAL_BENCH_S",
    "CommissionHost",
    "CommissionOutcome",
    "CommissionProgress",
    "CommissionRecord",
    "CommissionRequest",
    "STEPS",
    "StepRecord",
    "Verdict",
    "choose",
    "measured_sigmas",
    "new_record",
    "read_record",
    "run_commissioning",
]

STEPS = ("reference", "scale", "self", "validate-self", "classical", "validate-classical",
         "activate")  # fmt: skip
#: [s] the classical design's default bench-time budget: the whole commissioning of the
#: `bench` budget's simulator within 5 bench minutes (benchmarks/calibration_sim.py: 90 s
#: gave 314.5 s in all at time scale 1, the two 30-cycle validations 186 s of it)
CLASSICAL_BENCH_S = 70.0
RECORD_VERSION = 1
#: the largest commissioning record read back [bytes]
MAX_RECORD_BYTES = 1_000_000


@dataclass(frozen=True)
class CommissionRequest:
    """Per-step options (0 / "" = each run's default); `apply` of each is the protocol's."""

    scale: ScaleRequest = ScaleRequest()
    self_request: SelfRequest = SelfRequest()
    classical: ClassicalRequest = ClassicalRequest(
        design=DESIGN_OPTIMAL, max_bench_s=CLASSICAL_BENCH_S
    )
    cycles: int = 30  # ISO 9283 cycles of each validation
    error_model: str = "extended"  # of the classical calibration and the validations
    reference: bool = True  # reference the axes the driver reports unreferenced
    resume: CommissionRecord | None = None  # an interrupted commissioning to go on with


@dataclass
class StepRecord:
    """What one step gave (JSON in the record)."""

    status: str = "pending"  # pending, running, done, failed
    bench_s: float = math.nan  # [s] the rig's clock, first move to last frame
    predicted_bench_s: float = math.nan  # [s] the bench-time model's, before it ran
    dataset_path: str = ""
    report_path: str = ""
    message: str = ""
    calibration_path: str = ""  # the step's calibration (YAML beside the record)
    partial_dataset: str = ""  # an interrupted self / classical step's samples
    resumed: int = 0  # samples taken from an interrupted run's dataset
    ap_m: float = math.nan  # validations: largest AP [m]
    rp_m: float = math.nan  # largest RP [m]
    predicted_sigma_m: list[float] = field(default_factory=list)  # per test point [m]
    measured_sigma_m: list[float] = field(default_factory=list)  # per test point [m]
    compensated: str = ""  # how a validated model was compensated ("" = plain)


@dataclass
class CommissionRecord:
    """The commissioning's record: each step's `StepRecord`, where it is on disk."""

    path: Path
    steps: dict[str, StepRecord] = field(default_factory=lambda: {s: StepRecord() for s in STEPS})
    report_path: str = ""
    active_model: str = ""

    @property
    def folder(self) -> Path:
        """Where the step calibrations go (beside the record)."""
        return self.path.with_suffix("")

    def save(self) -> None:
        """Write the record atomically (after every step)."""
        data = {"version": RECORD_VERSION, "report_path": self.report_path,
                "active_model": self.active_model,
                "steps": {k: asdict(v) for k, v in self.steps.items()}}  # fmt: skip
        self.path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(self.path, json.dumps(data, indent=1, allow_nan=True).encode("utf-8"))

    @classmethod
    def from_text(cls, path: Path, text: str) -> CommissionRecord:
        """A record read back (ValueError with the reason if it is not one)."""
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise ValueError(f"not a commissioning record (JSON: {exc.msg})") from None
        if not isinstance(data, dict) or data.get("version") != RECORD_VERSION:
            raise ValueError(f"not a commissioning record of version {RECORD_VERSION}")
        steps = data.get("steps")
        if not isinstance(steps, dict) or set(steps) != set(STEPS):
            raise ValueError(f"a commissioning record names the steps {', '.join(STEPS)}")
        names = set(StepRecord.__dataclass_fields__)
        try:
            parsed = {k: StepRecord(**{n: v for n, v in steps[k].items() if n in names})
                      for k in STEPS}  # fmt: skip
        except (TypeError, AttributeError) as exc:
            raise ValueError(f"a step of the record is malformed: {exc}") from None
        return cls(Path(path), parsed, str(data.get("report_path", "")),
                   str(data.get("active_model", "")))  # fmt: skip


@dataclass(frozen=True)
class CommissionProgress:
    """Progress of one step, with the bench-time model's ETA [s] of what remains."""

    step: str
    index: int  # of the step in STEPS
    fraction: float  # [0..1] of the step
    eta_s: float  # [s] the step's remaining bench time (NaN: unknown)
    total_eta_s: float  # [s] this step's remainder and the later steps'
    status: str = "running"  # running, done, skipped (done before: resumed)
    event: ProgressEvent | None = None  # the run's own progress event


@dataclass(frozen=True)
class Verdict:
    """Which model is active and how it validated."""

    model: str
    ap_m: float
    rp_m: float
    predicted_sigma_m: tuple[float, ...]  # per test point [m]
    measured_sigma_m: tuple[float, ...]  # per test point [m]
    other: str  # the other model's figures, one line

    def text(self) -> str:
        """One line for a message or a log."""
        pred = ", ".join(f"{v * 1e6:.3f}" for v in self.predicted_sigma_m)
        meas = ", ".join(f"{v * 1e6:.3f}" for v in self.measured_sigma_m)
        return (
            f"active: {self.model} model, AP {self.ap_m * 1e6:.3f} um, RP {self.rp_m * 1e6:.3f} "
            f"um; sigma per point predicted [{pred}] um, measured [{meas}] um; {self.other}"
        )


@dataclass
class CommissionOutcome:
    record: CommissionRecord
    verdict: Verdict
    calibration: Any  # the active Calibration
    report_path: str
    urdf_path: str
    message: str

    @property
    def bench_s(self) -> float:
        """[s] the bench seconds of every step run (NaN where a step had no clock: 0)."""
        return float(sum(s.bench_s for s in self.record.steps.values() if math.isfinite(s.bench_s)))


class CommissionHost(Protocol):
    """What the commissioning needs from its host (calibration_node, or a test's fakes)."""

    settings: SessionSettings  #: the node's settings (error_model is the request's)
    state: CalibrationState  #: the calibration state every session runs against
    sessions_dir: Path  #: where datasets and the record go
    reports_dir: Path  #: where reports go

    def unreferenced(self) -> tuple[str, ...]:
        """The axes the driver reports not referenced (empty: every one is)."""
        ...

    def reference(self, axes: tuple[str, ...]) -> float:
        """Reference `axes` (ProcedureError if it fails); bench seconds it took (NaN: unknown)."""
        ...

    def session(
        self, sequence: str, settings: SessionSettings, progress: Callable[[ProgressEvent], None]
    ) -> CalibrationSession:
        """A session of one run on a fresh rig."""
        ...

    def resume_dataset(self, path: str) -> Dataset:
        """An interrupted step's dataset, read where the host allows (Refused if not)."""
        ...

    def urdf_path(self) -> str:
        """Where the active calibration's URDF is."""
        ...


def run_commissioning(
    host: CommissionHost,
    req: CommissionRequest,
    progress: Callable[[CommissionProgress], None] = lambda _p: None,
) -> CommissionOutcome:
    """Every step of `STEPS` not done yet, in order; see the module docstring.

    A step that fails leaves the record saying so (and where its samples are); its
    ProcedureError goes on to the caller, whose message names the record to resume with.
    """
    if req.error_model not in ("plain", "extended"):
        raise Refused(f"error_model must be 'plain' or 'extended', got {req.error_model[:20]!r}")
    if req.cycles and req.cycles < 2:
        raise Refused(f"ISO 9283 repeatability needs at least 2 cycles, got {req.cycles}")
    settings = replace(host.settings, error_model=req.error_model)
    record = req.resume or new_record(host.sessions_dir)
    _remember_done(host, record)
    etas = {s: step_eta_s(s, req, settings, host.state) for s in STEPS}
    for index, step in enumerate(STEPS):
        rec = record.steps[step]
        later = sum(v for s, v in etas.items() if STEPS.index(s) > index and math.isfinite(v))
        if rec.status == "done":
            progress(CommissionProgress(step, index, 1.0, 0.0, later, "skipped"))
            continue
        eta = etas[step] if step != "reference" or req.reference else 0.0
        rec.predicted_bench_s = eta

        def on_event(e: ProgressEvent, step: str = step, index: int = index, eta: float = eta,
                     later: float = later) -> None:  # fmt: skip
            left = eta * (1.0 - e.fraction) if math.isfinite(eta) else math.nan
            total = (left if math.isfinite(left) else 0.0) + later
            progress(CommissionProgress(step, index, e.fraction, left, total, event=e))

        on_event(ProgressEvent(step, 0.0))
        rec.status = "running"
        record.save()
        try:
            _STEP_RUNS[step](host, req, settings, record, rec, on_event)
        except (ProcedureError, Refused) as exc:
            rec.status, rec.message = "failed", str(exc)
            record.save()
            raise
        rec.status = "done"
        record.save()
        progress(CommissionProgress(step, index, 1.0, 0.0, later, "done"))
    return _finish(host, record)


# -- the steps ----------------------------------------------------------------------------------


def _reference(host: CommissionHost, req: CommissionRequest, _s: SessionSettings,
               _record: CommissionRecord, rec: StepRecord, on_event: Any) -> None:  # fmt: skip
    axes = host.unreferenced() if req.reference else ()
    if not req.reference:
        rec.message = "not asked (reference false)"
        return
    if not axes:
        rec.message, rec.bench_s = "not needed: the driver reports every axis referenced", 0.0
        return
    rec.bench_s = float(host.reference(axes))
    rec.message = f"referenced {', '.join(axes)}"
    on_event(ProgressEvent("referenced", 1.0))


def _bench_of(session: CalibrationSession) -> float:
    rig = session.rig
    return float(rig.bench_span_s()) if isinstance(rig, BenchClock) else math.nan


def _scale(host: CommissionHost, req: CommissionRequest, s: SessionSettings,
           record: CommissionRecord, rec: StepRecord, on_event: Any) -> None:  # fmt: skip
    session = host.session("scale", s, on_event)
    out = session.run(run_scale, replace(req.scale, apply=True))
    rec.bench_s = _bench_of(session)
    rec.dataset_path, rec.report_path, rec.message = out.dataset_path, out.report_path, out.message
    active, _ = host.state.snapshot()  # λ, its σ and ζ, as made active
    if active is not None:
        rec.calibration_path = str(write_calibration(record.folder / "scale.yaml", active))


def _calibrated(host: CommissionHost, sequence: str, request: Any, run: Any, s: SessionSettings,
                record: CommissionRecord, rec: StepRecord, on_event: Any) -> None:  # fmt: skip
    """A self or classical step, resumed from its partial dataset if it was interrupted."""
    if rec.partial_dataset:
        request = replace(request, resume=host.resume_dataset(rec.partial_dataset))
    session = host.session(sequence, s, on_event)
    try:
        out = session.run(run, request)
    except ProcedureError:
        kept = session.partial
        # the next resume starts from these samples, unless the collection was complete (a
        # failed identification: a resume would find nothing left to collect) and runs anew
        if session.collected is not None:
            rec.partial_dataset = ""
        elif kept is not None and kept.collected > 0:  # (none opened: the earlier one stays)
            rec.partial_dataset = kept.dataset_path
        raise
    rec.bench_s = out.bench.bench_s
    rec.resumed = out.resumed
    rec.dataset_path, rec.report_path, rec.message = out.dataset_path, out.report_path, out.message
    rec.calibration_path = _keep_latest(host, record, sequence)


def _keep_latest(host: CommissionHost, record: CommissionRecord, method: str) -> str:
    """The state's latest `method` calibration as YAML beside the record (for a resume)."""
    state = host.state
    with state.lock:
        cal = state.latest.get(method)
    if cal is None:
        return ""
    return str(write_calibration(record.folder / f"{method}.yaml", cal))


def _self(host: CommissionHost, req: CommissionRequest, s: SessionSettings,
          record: CommissionRecord, rec: StepRecord, on_event: Any) -> None:  # fmt: skip
    request = replace(req.self_request, apply=True)
    _calibrated(host, "self", request, run_self, s, record, rec, on_event)


def _classical(host: CommissionHost, req: CommissionRequest, s: SessionSettings,
               record: CommissionRecord, rec: StepRecord, on_event: Any) -> None:  # fmt: skip
    request = replace(req.classical, apply=False)
    _calibrated(host, "classical", request, run_classical, s, record, rec, on_event)


def measured_sigmas(summary: ValidationSummary) -> tuple[float, ...]:
    """Per test point, the radial RMS error of the attained positions about the target [m]:
    what the predicted σ of the tool tip (and the centroid's noise) is to be compared with."""
    out = []
    for p in summary.iso.points:
        d = np.asarray(p.attained, float) - np.asarray(p.commanded, float)
        out.append(summary.to_m(float(np.sqrt(np.mean(np.sum(d * d, axis=1))))))
    return tuple(out)


def _validate(model: str) -> Any:
    def step(host: CommissionHost, req: CommissionRequest, s: SessionSettings,
             record: CommissionRecord, rec: StepRecord, on_event: Any) -> None:  # fmt: skip
        session = host.session("validate", s, on_event)
        out = session.run(run_validate, ValidateRequest(model=model, cycles=req.cycles))
        summary = out.summary
        rec.bench_s = _bench_of(session)
        rec.dataset_path, rec.report_path, rec.message = (
            out.dataset_path, out.report_path, out.message
        )  # fmt: skip
        rec.ap_m, rec.rp_m = summary.ap_max_m, summary.rp_max_m
        rec.predicted_sigma_m = [float(v) for v in summary.predicted_sigma_m]
        rec.measured_sigma_m = list(measured_sigmas(summary))
        rec.compensated = summary.compensated
        if model == "self":  # the located frame: the classical design's prior
            rec.calibration_path = _keep_latest(host, record, "self")

    return step


def _activate(host: CommissionHost, _req: CommissionRequest, _s: SessionSettings,
              record: CommissionRecord, rec: StepRecord, _on_event: Any) -> None:  # fmt: skip
    verdict = choose(record)
    state = host.state
    with state.lock:
        cal = state.latest.get(verdict.model)
    if cal is None:
        raise ProcedureError(f"the {verdict.model} calibration is no longer known: resume again")
    rec.calibration_path = state.activate(cal)
    record.active_model = verdict.model
    rec.bench_s, rec.message = 0.0, verdict.text()


_STEP_RUNS: dict[str, Callable[..., None]] = {
    "reference": _reference, "scale": _scale, "self": _self,
    "validate-self": _validate("self"), "classical": _classical,
    "validate-classical": _validate("classical"), "activate": _activate,
}  # fmt: skip


def choose(record: CommissionRecord) -> Verdict:
    """The model with the smaller validated AP (the self model on a tie); its figures."""
    v = {m: record.steps[f"validate-{m}"] for m in ("self", "classical")}
    valid = [m for m in v if math.isfinite(v[m].ap_m)]
    if not valid:
        raise ProcedureError("neither model was validated: nothing to choose from")
    model = min(valid, key=lambda m: (v[m].ap_m, m != "self"))
    other = "classical" if model == "self" else "self"
    o = v[other]
    note = (
        f"{other} model AP {o.ap_m * 1e6:.3f} um, RP {o.rp_m * 1e6:.3f} um"
        if math.isfinite(o.ap_m) else f"{other} model not validated"
    )  # fmt: skip
    w = v[model]
    return Verdict(model, w.ap_m, w.rp_m, tuple(w.predicted_sigma_m), tuple(w.measured_sigma_m),
                   note)  # fmt: skip


def _remember_done(host: CommissionHost, record: CommissionRecord) -> None:
    """A resumed record's calibrations remembered again (a restarted node lost them)."""
    state = host.state
    for step in ("self", "validate-self", "classical"):
        rec = record.steps[step]
        if rec.status != "done" or not rec.calibration_path:
            continue
        try:
            state.remember(read_calibration(rec.calibration_path))
        except CalibrationFileError as exc:
            raise Refused(f"cannot resume: the {step} step's calibration: {exc}") from exc


def _finish(host: CommissionHost, record: CommissionRecord) -> CommissionOutcome:
    verdict = choose(record)
    state = host.state
    cal, _ = state.snapshot()
    report = RunReport(host.reports_dir, "commission", limits=state.known_limits())
    report.add_commission(STEPS, record.steps, verdict, str(record.path))
    if cal is not None:
        report.add_calibration(cal)
    path = report.write_summary()
    record.report_path = str(report.path)
    record.save()
    total = sum(s.bench_s for s in record.steps.values() if math.isfinite(s.bench_s))
    message = f"commissioned in {total:.1f} bench s; {verdict.text()}; report {path}"
    return CommissionOutcome(record, verdict, cal, str(report.path), host.urdf_path(), message)


def new_record(sessions_dir: Path) -> CommissionRecord:
    """A fresh record, every step pending (written once the first step starts)."""
    return CommissionRecord(Path(sessions_dir) / f"{utc_slug()}-commission.json")


def read_record(path: Path, text: str) -> CommissionRecord:
    """`CommissionRecord.from_text` with its error a refusal (before anything moves)."""
    try:
        return CommissionRecord.from_text(path, text)
    except ValueError as exc:
        raise Refused(f"cannot resume: {exc}") from exc

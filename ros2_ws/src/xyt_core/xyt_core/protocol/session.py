"""One calibration sequence run, without ROS: dataset, recording, identification, report.

`calibration_node` is a thin adapter over this module: an action goal becomes a
request of one of the runs (``xyt_core.protocol.run_*``), which runs on a
`CalibrationSession` against a `rig.Rig`; the session's progress events become the
action's feedback and its outcome the result. The session

* opens the run's dataset CSV (every sample is on disk as it is collected) and
  mirrors its header into the session bag through a `Recording` (the node passes
  its bag recorder; this module knows nothing of ROS);
* runs the identification (differential evolution, `xyt_core.identification.solver`) in a
  worker thread with the run's cancel check and a time limit;
* makes a result active through `CalibrationState.activate` (the store, then the
  node's publications through a callback);
* keeps the partial result when the run fails or is cancelled: what was collected
  stays in the dataset, and the failure says how much and where (`Partial`).

The node's own bookkeeping is typed here (`CalibrationState`, `CalibrationNotes`);
the keys a calibration's ``extra`` holds in the YAML and the bags are unchanged.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from xyt_core.design.bench_time import MOVE_OVERHEAD_S, BenchTiming
from xyt_core.identification.search import IdentificationCancelled
from xyt_core.model.kinematics import CameraParameters, JointLimits
from xyt_core.model.uncertainty import Repeatability
from xyt_core.protocol.rig import Cancelled, ProcedureError, Recorder, Rig, UnidirectionalRig
from xyt_core.protocol.state import CalibrationState
from xyt_core.records.calibration import Calibration
from xyt_core.records.dataset import DatasetError, DatasetWriter
from xyt_core.records.report import RunReport

__all__ = [
    "CalibrationSession",
    "IdentificationRunner",
    "Partial",
    "ProgressEvent",
    "Recording",
    "SessionEvents",
    "SessionSettings",
    "utc_slug",
]


def utc_slug() -> str:
    """A UTC timestamp for file names, to the centisecond (``20250101T120000.12Z``)."""
    return datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")[:-4] + "Z"


# -- identification in a worker ---------------------------------------------------------------


class IdentificationRunner:
    """Runs identifications in worker threads: cancellable, with a time limit, with progress."""

    def __init__(self, workers: int = 2) -> None:
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="identify")

    def run(
        self,
        fn: Callable[..., Any],
        *args: Any,
        cancelled: Callable[[], bool] = lambda: False,
        timeout: float = 600.0,
        progress: Callable[[int, float], None] | None = None,
        **kwargs: Any,
    ) -> Any:
        """`fn(*args, callback=..., **kwargs)`; its callback(generation, cost, params) gets
        `progress(generation, cost)` and stops the DE once `cancelled()` or after `timeout` s.

        Cancelled when cancelled, ProcedureError on the time limit or unusable data.
        """
        stop = threading.Event()
        deadline = time.monotonic() + timeout

        def callback(generation: int, cost: float, _params: np.ndarray) -> bool:
            if progress is not None:
                progress(generation, cost)
            if cancelled():  # at once, not at the next poll: the DE may be nearly done
                stop.set()
            return stop.is_set()

        future = self._pool.submit(fn, *args, callback=callback, **kwargs)
        while True:
            try:
                return future.result(timeout=0.1)
            except TimeoutError:
                pass
            except IdentificationCancelled as exc:
                if cancelled():
                    raise Cancelled("cancelled during identification") from exc
                raise ProcedureError(f"identification stopped after {timeout:g} s") from exc
            except DatasetError as exc:
                raise ProcedureError(f"identification impossible: {exc}") from exc
            if cancelled() or time.monotonic() > deadline:
                stop.set()

    def shutdown(self) -> None:
        """Stop taking work (a running identification ends with the process)."""
        self._pool.shutdown(wait=False, cancel_futures=True)


# -- one run --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SessionSettings:
    """The node parameters a run uses (SI; see calibration_node's parameter schema)."""

    identify_timeout: float = 600.0
    servo_tolerance: float = 0.3
    servo_reseat: bool = True
    servo_one_step: bool = True  # without a model: predict from the circle fitted on line
    servo_gain: float = 1.0
    servo_max_step: float = 100e-6
    servo_max_iterations: int = 25
    servo_probe_step: float = 20e-6
    max_failed_fraction: float = 0.1
    approach_margin: float = 5e-6
    move_overhead: float = MOVE_OVERHEAD_S  # [s] per-move latency of the bench-time model
    workspace_x: float = 300e-6
    workspace_y: float = 210e-6
    scale_width: float = 300e-6
    scale_height: float = 200e-6
    probe_dx: float = 100e-6
    validation_approach: float = 30e-6
    classical_centre_x: float = 300e-6
    classical_centre_y: float = 210e-6
    error_model: str = "plain"  # "plain" or "extended" (identification.extended_model)
    repeatability_linear: float = Repeatability.linear_m  # [m] 1σ end-of-move scatter of X, Y
    repeatability_rotary: float = Repeatability.rotary_rad  # [rad] of Θ
    validation_drift: bool = False  # a classical Validate feeds the drift model
    noise_frames: int = 10  # frames at rest measuring a validation's centroid σ (0: assume)
    centroid_sigma: float = 0.1  # [px] the centroid σ assumed when noise_frames is 0

    @classmethod
    def from_parameters(cls, values: Mapping[str, Any]) -> SessionSettings:
        """The settings among `values` (a node's parameters; others are ignored)."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in values.items() if k in names})

    def timing(self) -> BenchTiming:
        """The designs' bench-time model: this bench's approach margin and move latency."""
        return BenchTiming(
            approach_margin_m=self.approach_margin, move_overhead_s=self.move_overhead
        )


@dataclass
class ProgressEvent:
    """Progress of a run: `stage` ("design", "collect", "servo", "identify", "validate")..."""

    stage: str
    fraction: float  # [0..1] of the whole run
    measurements: int = 0  # samples recorded so far
    pose: int = 0
    servo_iterations: int = 0
    servo_error: float = math.nan  # [px]
    point: int = 0
    cycle: int = 0
    cost: float = math.nan  # current identification cost
    predicted: tuple[tuple[str, float], ...] = ()  # (stage "design") parameter, sigma [SI, px]


class Recording(Protocol):
    """A session recording (the node's rosbag2 recorder): takes the dataset's header."""

    def set_metadata(self, key: str, value: Any) -> None:
        """Store `key = value` with the recording."""
        ...


class SessionEvents:
    """What a run tells its host besides progress (publications, markers); no-ops here."""

    def sample(self, sequence: str, sample: dict[str, Any]) -> None:
        """A sample was recorded (it is in the dataset already)."""

    def self_started(self, gamma: float) -> None:
        """A self-calibration starts; `gamma` [rad] is the known one (0 if unknown)."""

    def self_fitted(self, fixed_point_m: tuple[float, float], length: float, gamma: float) -> None:
        """The self-calibration's fixed point [m], radius L [m] and gamma [rad]."""

    def validated(self, points: Any, frame: str, camera: CameraParameters) -> None:
        """The ISO 9283 points (`iso9283.PointResult`) of a validation in `frame`."""


@dataclass(frozen=True)
class Partial:
    """What a failed or cancelled run kept: `collected` samples (or poses) in the dataset."""

    collected: int
    dataset_path: str
    reason: str
    cancelled: bool


class CalibrationSession:
    """One sequence run on `rig`: see the module docstring."""

    def __init__(
        self,
        sequence: str,
        rig: Rig,
        state: CalibrationState,
        identifier: IdentificationRunner,
        *,
        sessions_dir: Path,
        reports_dir: Path,
        settings: SessionSettings | None = None,
        limits: Callable[[], JointLimits | None] = lambda: None,
        recording: Recording | None = None,
        events: SessionEvents | None = None,
        progress: Callable[[ProgressEvent], None] | None = None,
    ) -> None:
        self.sequence = sequence
        self.rig = rig
        self.state = state
        self.identifier = identifier
        self.sessions_dir = Path(sessions_dir)
        self.reports_dir = Path(reports_dir)
        self.settings = settings or SessionSettings()
        self.limits = limits
        self.recording = recording
        self.events = events or SessionEvents()
        self._progress = progress
        self.writer: DatasetWriter | None = None
        self.recorder: Recorder | None = None
        self.collected: int | None = None  # set once the collection is complete
        self.partial: Partial | None = None

    # -- the dataset ------------------------------------------------------------------------

    def open_dataset(self, metadata: Mapping[str, Any]) -> Recorder:
        """The run's dataset CSV (header: `metadata`, lambda if known) and its recorder."""
        path = self.sessions_dir / f"{utc_slug()}-{self.sequence}.csv"
        scale = self.state.scale()
        self.writer = writer = DatasetWriter(
            path,
            sequence=self.sequence,
            scale_m_per_px=scale if math.isfinite(scale) else None,
            metadata={k: str(v) for k, v in metadata.items()},
        )
        if self.recording is not None:  # the bag says what the CSV header says
            mirrored = dict(metadata)
            if math.isfinite(scale):
                mirrored["scale_m_per_px"] = repr(scale)
            for key, value in mirrored.items():
                self.recording.set_metadata(f"{self.sequence}.{key}", value)
        sequence, events = self.sequence, self.events

        def sink(sample: dict[str, Any]) -> None:
            writer.append(
                **{k: sample[k] for k in ("pose", "cycle", "x", "y", "theta", "u", "v")},
                servo_error=sample["servo_error"],
                stamp=sample["stamp"],
            )
            events.sample(sequence, sample)

        self.recorder = Recorder(sequence, sink)
        return self.recorder

    @property
    def dataset_path(self) -> str:
        """The dataset's path ('' before it is opened)."""
        return str(self.writer.path) if self.writer is not None else ""

    @property
    def measurements(self) -> int:
        """Samples recorded so far."""
        return self.recorder.count if self.recorder is not None else 0

    def close_dataset(self) -> None:
        """Flush and close the dataset (every row is on disk already)."""
        if self.writer is not None:
            self.writer.close()

    # -- the run's parts --------------------------------------------------------------------

    def unidirectional(self) -> UnidirectionalRig:
        """The rig with every move ending +X, +Y (settings.approach_margin)."""
        return UnidirectionalRig(self.rig, self.settings.approach_margin)

    def progress(self, event: ProgressEvent) -> None:
        """Report progress to the host."""
        if self._progress is not None:
            self._progress(event)

    def report(self, name: str) -> RunReport:
        """A report folder for this run."""
        return RunReport(self.reports_dir, name, limits=self.state.known_limits())

    def identify(
        self,
        fn: Callable[..., Any],
        *args: Any,
        progress: Callable[[int, float], None] | None = None,
        **kwargs: Any,
    ) -> Any:
        """An identification in the worker, stopped by the rig's cancel or the time limit."""
        return self.identifier.run(
            fn,
            *args,
            cancelled=self.rig.cancelled,
            timeout=self.settings.identify_timeout,
            progress=progress,
            **kwargs,
        )

    def activate(self, cal: Calibration) -> str:
        """Make `cal` active (stored); its path."""
        return self.state.activate(cal)

    # -- the run ----------------------------------------------------------------------------

    def run(self, procedure: Callable[[CalibrationSession, Any], Any], request: Any) -> Any:
        """`procedure(self, request)`: its outcome; a ProcedureError keeps the partial result.

        On failure or cancel `self.partial` says what was kept and the error's message
        gains it ("... (N samples kept in PATH)", "cancelled: N samples kept in PATH").
        """
        try:
            return procedure(self, request)
        except ProcedureError as exc:
            self._keep_partial(exc)
            raise
        finally:
            self.close_dataset()

    def _keep_partial(self, exc: ProcedureError) -> None:
        if self.writer is None:
            return  # refused before anything was collected
        count = self.collected if self.collected is not None else self.measurements
        cancelled = isinstance(exc, Cancelled)
        if cancelled:
            reason = f"cancelled: {count} samples kept in {self.writer.path}"
        else:
            reason = f"{exc} ({count} samples kept in {self.writer.path})"
        self.partial = Partial(count, str(self.writer.path), reason, cancelled)
        exc.args = (reason,)

"""One calibration sequence run, without ROS: dataset, recording, identification, report.

`calibration_node` is a thin adapter over this module: an action goal becomes a
request of `xyt_core.session_runs`, which runs on a `CalibrationSession` against a
`procedures.Rig`; the session's progress events become the action's feedback and
its outcome the result. The session

* opens the run's dataset CSV (every sample is on disk as it is collected) and
  mirrors its header into the session bag through a `Recording` (the node passes
  its bag recorder; this module knows nothing of ROS);
* runs the identification (differential evolution, `xyt_core.identification`) in a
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
from collections.abc import Callable, Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass, fields
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from xyt_core.bench_time import MOVE_OVERHEAD_S, BenchTiming
from xyt_core.calibration_store import Calibration, CalibrationStore
from xyt_core.dataset import DatasetError, DatasetWriter
from xyt_core.drift import DriftError, DriftFit, DriftModel, apply_offset
from xyt_core.identification import IdentificationCancelled
from xyt_core.kinematics import CameraParameters, JointLimits, KinematicParameters
from xyt_core.procedures import (
    Cancelled,
    ProcedureError,
    Recorder,
    Rig,
    UnidirectionalRig,
)
from xyt_core.report import RunReport
from xyt_core.servo import image_jacobian

__all__ = [
    "CalibrationNotes",
    "CalibrationSession",
    "CalibrationState",
    "IdentificationRunner",
    "Partial",
    "ProgressEvent",
    "Recording",
    "Refused",
    "SessionEvents",
    "SessionSettings",
    "utc_slug",
]

#: the calibration methods a model can be validated or re-identified with
MODEL_METHODS = ("self", "classical")


class Refused(Exception):  # noqa: N818 - the request is refused, not an error of the node
    """A request the session does not run; the message is the reason."""


def utc_slug() -> str:
    """A UTC timestamp for file names, to the centisecond (``20250101T120000.12Z``)."""
    return datetime.now(UTC).strftime("%Y%m%dT%H%M%S.%fZ")[:-4] + "Z"


def kinematics_of(cal: Calibration) -> KinematicParameters:
    """The DH parameters (gamma, L, tau) of a calibration (eq. 1)."""
    return KinematicParameters(cal.gamma, cal.length, cal.tau)


def camera_of(cal: Calibration) -> CameraParameters:
    """The image relation (lambda, zeta, u0, v0) of a calibration (eq. 8)."""
    return CameraParameters(cal.scale, cal.zeta, cal.u0, cal.v0)


# -- typed views of what the runs keep in a calibration's extra -------------------------------


@dataclass(frozen=True)
class CalibrationNotes:
    """What the runs read back from a calibration's ``extra`` (the YAML keys stay as they are).

    ``x_axis_zeta`` [rad]: the X stage's direction in the image, from a scale path or the
    servo's Jacobian; ``fixed_point_m`` [m]: the self-calibration's fixed point in the
    robot frame; ``frame_located``: how the self model's robot frame was found in the image.
    """

    x_axis_zeta: float | None = None
    fixed_point_m: tuple[float, float] | None = None
    frame_located: str = ""

    @classmethod
    def of(cls, cal: Calibration | None) -> CalibrationNotes:
        """The notes of `cal` (unknown or non-finite values are None)."""
        if cal is None:
            return cls()
        extra = cal.extra
        zeta = _finite_float(extra.get("x_axis_zeta"))
        fixed = extra.get("fixed_point_m")
        point = None
        if isinstance(fixed, (list, tuple)) and len(fixed) == 2:
            values = [_finite_float(c) for c in fixed]
            if all(v is not None for v in values):
                point = (float(values[0]), float(values[1]))  # type: ignore[arg-type]
        return cls(zeta, point, str(extra.get("frame_located", "") or ""))

    def extra(self) -> dict[str, Any]:
        """The known notes as ``extra`` entries (YAML keys)."""
        out: dict[str, Any] = {}
        if self.x_axis_zeta is not None:
            out["x_axis_zeta"] = float(self.x_axis_zeta)
        if self.fixed_point_m is not None:
            out["fixed_point_m"] = [float(v) for v in self.fixed_point_m]
        if self.frame_located:
            out["frame_located"] = self.frame_located
        return out


def _same_parameters(a: Calibration, b: Calibration) -> bool:
    """Same method and parameters (a re-anchor only adds to the drift model)."""
    same = a.method == b.method and a.identified_at == b.identified_at
    return same and all(
        (x == y) or (math.isnan(x) and math.isnan(y))
        for x, y in zip(a.parameters.values(), b.parameters.values(), strict=True)
    )


def _calibration_sigma(cal: Calibration | None) -> tuple[float, float, float, float]:
    """The calibration's own σ in DRIFT_COMPONENTS units (tool offset from σ_L and L σ_τ;
    σ_u0, σ_v0), defaults where not identified."""
    default = DriftModel().calibration_sigma
    if cal is None:
        return default

    def sigma(name: str) -> float:
        s = cal.sigma(name)
        return float(s) if s is not None and math.isfinite(s) else math.nan

    tool = math.hypot(sigma("length"), cal.length * sigma("tau"))
    values = (tool, tool, sigma("u0"), sigma("v0"))
    pairs = zip(values, default, strict=True)
    return tuple(v if math.isfinite(v) and v > 0 else d for v, d in pairs)  # type: ignore


def _finite_float(value: Any) -> float | None:
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


# -- the node's calibration state -------------------------------------------------------------


class CalibrationState:
    """The active calibration (stored), the latest of each method, the scale path's Jacobian.

    Thread-safe. `on_change(cal, path)` runs after a calibration became active (the node
    publishes it); `known_limits()` gives the driver's soft limits stored with it, if known;
    `conditions()` the time [s, the node's clock] and bench temperature [K, NaN if none]
    now, for the drift model (`drift_estimate`, `compensated`).
    """

    def __init__(
        self,
        store: CalibrationStore,
        on_change: Callable[[Calibration, str], None] = lambda _c, _p: None,
        known_limits: Callable[[], JointLimits | None] = lambda: None,
        conditions: Callable[[], tuple[float, float]] = lambda: (time.time(), math.nan),
    ) -> None:
        self.store = store
        self.on_change = on_change
        self.known_limits = known_limits
        self.conditions = conditions
        #: (t [s], T [K]) when the active calibration became active: the drift model's
        #: reference when a first re-anchor creates it (see `drift_model`)
        self.active_since: tuple[float, float] = (math.nan, math.nan)
        self.lock = threading.RLock()
        self.active: Calibration | None = None
        self.active_path = ""
        self.latest: dict[str, Calibration] = {}
        self.scale_jacobian: np.ndarray | None = None  # [px/m] from the last scale path
        self.scale_sigma: tuple[float, float] | None = None  # (λ, its σ) [m/px], last scale path
        self.centroid_sigma = math.nan  # [px] of one centroid, measured by the last scale path
        #: σ [rad] of ζ from scale_jacobian (``procedures.zeta_sigma_from_increments``), NaN
        #: when unknown (a servo's Jacobian)
        self.scale_zeta_sigma: float = math.nan
        self.busy: str | None = None  # the sequence running, if any
        self._busy_lock = threading.Lock()
        #: (calibration, drift history key, its fitted drift model): `_drift_fit`
        self._drift_cache: tuple[Calibration, tuple[Any, ...], DriftFit | None] | None = None

    def load(self) -> Calibration | None:
        """Make the store's calibration active (CalibrationFileError if it is not physical)."""
        cal = self.store.load()
        if cal is not None:
            with self.lock:
                self.active, self.active_path = cal, str(self.store.active_path)
                self.active_since = self.now()
                if cal.method in MODEL_METHODS:
                    self.latest[cal.method] = cal
        return cal

    def now(self) -> tuple[float, float]:
        """(t [s], T [K]) now from `conditions` (NaN where unknown)."""
        try:
            t, temp = self.conditions()
            return float(t), float(temp)
        except Exception:  # noqa: BLE001 - unknown conditions leave the drift model uncompensated
            return math.nan, math.nan

    def snapshot(self) -> tuple[Calibration | None, str]:
        """The active calibration and where it is stored."""
        with self.lock:
            return self.active, self.active_path

    def activate(self, cal: Calibration, path: str | None = None) -> str:
        """Make `cal` active: stored atomically (history kept) unless `path` says where it is."""
        with self.lock:
            if path is None:
                path = str(self.store.save(cal, self.known_limits()))
            previous = self.active
            self.active, self.active_path = cal, path
            if not (previous is not None and _same_parameters(previous, cal)):
                self.active_since = self.now()  # a re-anchor keeps the calibration's time
            if cal.method in MODEL_METHODS:
                self.latest[cal.method] = cal
        self.on_change(cal, path)
        return path

    # -- drift (xyt_core.drift) ---------------------------------------------------------------

    def drift_model(self, cal: Calibration | None = None) -> DriftModel:
        """The drift model of `cal` (default: the active calibration); a new one, referred to
        the time and temperature at which the calibration became active, if it has none.

        Decision: the node knows no temperature of a calibration's measurements, so a
        calibration's reference conditions are those when it became active here (for one
        identified and applied in this node: the end of its run; for one loaded from a file:
        the load, i.e. the drift since it was made is attributed to the time after loading)."""
        with self.lock:
            cal = cal if cal is not None else self.active
            t_ref, temp_ref = self.active_since
        if cal is not None and cal.drift_model:
            return DriftModel.from_dict(cal.drift_model)
        sigma = _calibration_sigma(cal)
        return DriftModel(t_ref if math.isfinite(t_ref) else 0.0, temp_ref, sigma)

    def drift_estimate(
        self, t_s: float | None = None, temperature_k: float | None = None
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """The active calibration's drift δ (DRIFT_COMPONENTS: d_x, d_y [m], δu0, δv0 [px])
        and its 4×4 covariance at t, T (default: now); None without re-anchors or when the
        model needs a temperature that is unknown."""
        with self.lock:
            cal = self.active
        if cal is None or not cal.drift_model:
            return None
        fit = self._drift_fit(cal)
        if fit is None or not fit.observations:
            return None
        now_t, now_temp = self.now()
        t = now_t if t_s is None else float(t_s)
        temp = now_temp if temperature_k is None else float(temperature_k)
        try:
            return fit.predict(t, temp)
        except DriftError:
            return None

    def _drift_fit(self, cal: Calibration) -> DriftFit | None:
        """`cal`'s drift model fitted (None: malformed), cached on the calibration object,
        its drift_model dict and the history's length and last time: a new calibration, a
        re-anchor (a new calibration object) or a history changed in place refits it."""
        doc = cal.drift_model
        history = doc.get("observations") if isinstance(doc, dict) else None
        ok = isinstance(history, list) and history and isinstance(history[-1], dict)
        key = (id(doc), len(history) if isinstance(history, list) else -1,
               repr(history[-1].get("t_s")) if ok else None)  # fmt: skip
        with self.lock:
            cached = self._drift_cache
            if cached is not None and cached[0] is cal and cached[1] == key:
                return cached[2]
        try:
            fit: DriftFit | None = DriftModel.from_dict(doc).fit()
        except DriftError:
            fit = None
        with self.lock:
            self._drift_cache = (cal, key, fit)  # holds cal: its id is not reused meanwhile
        return fit

    def compensated(self, cal: Calibration | None = None) -> tuple[Calibration | None, bool]:
        """`cal` (default: the active one) with the drift model's current estimate applied
        to L, τ, u0, v0 (`drift.apply_offset`), and whether it was; a calibration that is not
        the active one, or has no estimate, is returned as is."""
        with self.lock:
            active = self.active
        cal = active if cal is None else cal
        if cal is None or cal is not active or not cal.has_kinematics:
            return cal, False
        compensated, cov = self.compensated_with_covariance(cal)
        return compensated, cov is not None

    def compensated_with_covariance(
        self, cal: Calibration | None = None
    ) -> tuple[Calibration | None, np.ndarray | None]:
        """`compensated`, with the drift estimate's 4×4 covariance (None: not compensated)
        for the predicted covariances (``uncertainty.predict_tool_tip``'s drift_cov).

        An extended model's base L, τ, u0, v0 move with the same offset (the re-anchor
        estimated it against that model's predictions)."""
        with self.lock:
            active = self.active
        cal = active if cal is None else cal
        if cal is None or cal is not active or not cal.has_kinematics:
            return cal, None
        estimate = self.drift_estimate()
        if estimate is None:
            return cal, None
        values = apply_offset(cal.parameters, estimate[0])
        changes: dict[str, Any] = {k: values[k] for k in ("length", "tau", "u0", "v0")}
        if cal.extended_model is not None:
            from xyt_core.extended_model import BASE_NAMES

            model = cal.extended()
            base = dict(zip(BASE_NAMES, model.base, strict=True))
            moved = apply_offset({**base, "scale": model.scale}, estimate[0])
            changes["extended_model"] = model.with_base(
                **{k: moved[k] for k in ("length", "tau", "u0", "v0")}
            ).to_dict()
        return cal.with_updates(**changes), estimate[1]

    def remember(self, cal: Calibration) -> None:
        """The latest result of its method (validated by default), not made active."""
        with self.lock:
            self.latest[cal.method] = cal

    def scale(self) -> float:
        """lambda [m/px] of the active calibration, NaN if none."""
        with self.lock:
            cal = self.active
        return cal.scale if cal is not None and math.isfinite(cal.scale) else math.nan

    def servo_jacobian(self) -> np.ndarray | None:
        """Image Jacobian for the servo: scale path, else lambda and zeta known, else None."""
        with self.lock:
            if self.scale_jacobian is not None:
                return self.scale_jacobian
            cal = self.active
        if cal is None or not math.isfinite(cal.scale):
            return None
        zeta = cal.zeta if math.isfinite(cal.zeta) else CalibrationNotes.of(cal).x_axis_zeta
        if zeta is None:
            return None
        gamma = cal.gamma if math.isfinite(cal.gamma) else 0.0
        return image_jacobian(cal.scale, float(zeta), gamma)

    def model(self, name: str) -> Calibration:
        """The calibration to validate: `name` ('self', 'classical') or the active one ('')."""
        with self.lock:
            if not name:
                if self.active is None or self.active.method not in MODEL_METHODS:
                    raise Refused("no active self or classical calibration to validate")
                return self.active
            if name not in MODEL_METHODS:
                raise Refused(f"model must be 'self', 'classical' or empty, got {name!r}")
            cal = self.latest.get(name)
            if cal is None and self.active is not None and self.active.method == name:
                cal = self.active
        if cal is None:
            raise Refused(f"no {name} calibration: run it or load one first")
        return cal

    @contextmanager
    def running(self, label: str) -> Iterator[None]:
        """One sequence at a time: Refused("<other> is running") while another runs."""
        with self._busy_lock:
            busy = self.busy
            if busy is None:
                self.busy = label
        if busy is not None:
            raise Refused(f"{busy} is running")
        try:
            yield
        finally:
            with self._busy_lock:
                self.busy = None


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
    error_model: str = "plain"  # "plain" or "extended" (issue 11: extended_model)
    repeatability_linear: float = 0.1e-6  # [m] 1σ end-of-move scatter of X, Y
    repeatability_rotary: float = 2e-6  # [rad] of Θ
    validation_drift: bool = False  # a classical Validate feeds the drift model (issue 11)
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

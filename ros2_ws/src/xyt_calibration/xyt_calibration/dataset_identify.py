"""Identification of a recorded dataset (CSV) or session bag, without ROS messages.

Used by calibration_node's ``identify`` service (quick: at most `MAX_SERVICE_ROWS`
rows) and its ``identify_dataset`` action (any size, with progress and cancel).
"""

from __future__ import annotations

import math
import stat
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from xyt_core.identification.solver import identify_classical, identify_self_calibration
from xyt_core.model.uncertainty import Repeatability
from xyt_core.protocol.rig import Cancelled, ProcedureError
from xyt_core.protocol.run_classical import classical_model_for
from xyt_core.protocol.run_common import dataset_centroid_sigma, summary_line
from xyt_core.protocol.servo import servoed_joints
from xyt_core.protocol.session import IdentificationRunner
from xyt_core.protocol.state import MODEL_METHODS, CalibrationState, NotDetermined
from xyt_core.records.calibration import Calibration
from xyt_core.records.calibration_checks import CalibrationError
from xyt_core.records.data_roots import DataPathError, DataRoots
from xyt_core.records.dataset import DatasetError, read_dataset, rows_for_method
from xyt_core.records.text import bounded, bounded_path

#: largest session bag `Identify` reads (all its files together) [bytes]
MAX_BAG_BYTES = 1 << 30
#: largest dataset (rows of the method) the Identify *service* identifies: its differential
#: evolution takes about 1 s on a loaded 2-core machine (1081 rows: 0.1 s, 200 000: 3.7 s);
#: a larger one is refused, naming the identify_dataset action (docs/conventions.md)
MAX_SERVICE_ROWS = 50_000
#: identifications (Identify calls and IdentifyDataset goals together) in progress at once:
#: the runner's two workers and two waiting; the next is refused "busy: ..." at once, and
#: the node's other four executor threads keep answering kinematics and the rest
IDENTIFICATIONS_AT_ONCE = 4


@dataclass(frozen=True)
class IdentifyRequest:
    """The fields of Identify.Request / IdentifyDataset.Goal."""

    method: str
    dataset_path: str
    scale: float = 0.0  # [m/px] 0 = the dataset's or the active calibration's
    seed: int = 0
    apply: bool = False


@dataclass
class IdentifyOutcome:
    """The fields of Identify.Response / IdentifyDataset.Result."""

    success: bool
    message: str
    calibration: Calibration | None = None
    notes: list[str] = field(default_factory=list)


def bag_path(path: Path) -> Path:
    """A session bag inside the roots: a folder of regular files or one file, bounded."""
    shown = bounded_path(path)
    files = list(path.iterdir()) if path.is_dir() else [path]  # hidden files too
    total = 0
    for f in files:
        info = f.lstat()
        if not stat.S_ISREG(info.st_mode):
            raise ProcedureError(f"{shown}: {bounded_path(f.name, 40)} is not a regular file")
        total += info.st_size
    if total > MAX_BAG_BYTES:
        raise ProcedureError(
            f"{shown}: {total} bytes is larger than the limit of {MAX_BAG_BYTES} bytes "
            "(MAX_BAG_BYTES) for a bag"
        )
    return path


def _check(req: IdentifyRequest, roots: DataRoots) -> Path:
    if req.method not in MODEL_METHODS:
        raise ProcedureError(
            f"method must be 'self' or 'classical', got {bounded(repr(req.method), 40)}"
        )
    if not (math.isfinite(req.scale) and req.scale >= 0):
        raise ProcedureError(
            f"scale must be > 0 m/px (or 0: the dataset's or the active one), got {req.scale!r}"
        )
    if not req.dataset_path:
        raise ProcedureError("dataset_path is empty")
    path = roots.resolve(req.dataset_path, root="sessions")
    if not path.exists():
        raise ProcedureError(f"dataset not found: {bounded_path(req.dataset_path)}")
    return path


def _too_many(rows: int, max_rows: int | None) -> None:
    if max_rows is not None and rows > max_rows:
        raise ProcedureError(
            f"{rows} rows is more than the Identify service's limit of {max_rows} "
            "(MAX_SERVICE_ROWS): use the /xyt_calibration/identify_dataset action"
        )


def _identify(
    req: IdentifyRequest,
    roots: DataRoots,
    path: Path,
    state: CalibrationState,
    run: Callable[..., Any],
    max_rows: int | None,
) -> tuple[Any, float, list[str], list[np.ndarray], dict[str, str]]:
    """(identification, lambda or 0, notes, measurements identified: x, y, theta, u, v, the
    dataset's header metadata) of the dataset or bag at `path`."""
    notes: list[str] = []
    if path.is_dir() or path.suffix in (".mcap", ".db3"):
        from xyt_bags.bag_dataset import read_session, reidentify_from_bag

        session = read_session(bag_path(path))
        if session.recovery is not None:  # a killed session's bag, read up to its end
            notes.append(f"recovered bag: {bounded(session.recovery.summary(), 120)}")
        _too_many(len(session.dataset.x), max_rows)
        ident = run(
            lambda callback=None, **kw: reidentify_from_bag(
                path, req.seed, method=req.method, session=session, callback=callback, **kw
            ),
            **({"scale": req.scale} if req.scale > 0 else {}),
        )
        scale = req.scale or session.dataset.scale_m_per_px or 0.0
        used = _identified(session.dataset, req.method)  # reidentify_from_bag's rows
        return ident, scale, notes, used, dict(session.dataset.metadata)
    data, notes = rows_for_method(read_dataset(path, roots, "sessions"), req.method)
    _too_many(len(data.x), max_rows)
    scale = req.scale or data.scale_m_per_px or state.scale()
    if req.method == "self":
        xs, ys, _ = servoed_joints(data.x, data.y, data.u, data.v, data.metadata)
        ident = run(identify_self_calibration, xs, ys, data.theta, seed=req.seed)
        return ident, scale, notes, _arrays(data), dict(data.metadata)
    if not scale or not math.isfinite(scale):
        raise ProcedureError("lambda unknown: give scale or a dataset that has it")
    ident = run(identify_classical, data.x, data.y, data.theta, data.u, data.v, scale,
                seed=req.seed)  # fmt: skip
    return ident, scale, notes, _arrays(data), dict(data.metadata)


def _arrays(data: Any) -> list[np.ndarray]:
    return [np.asarray(getattr(data, n), float) for n in ("x", "y", "theta", "u", "v")]


def _identified(dataset: Any, method: str) -> list[np.ndarray]:
    """The rows a bag's identification used (``rows_for_method``: the method's sequence,
    classical with a centroid) as arrays."""
    return _arrays(rows_for_method(dataset, method)[0])


def identify_dataset(
    req: IdentifyRequest,
    roots: DataRoots,
    state: CalibrationState,
    runner: IdentificationRunner,
    *,
    timeout: float,
    cancelled: Callable[[], bool] = lambda: False,
    progress: Callable[[int, float], None] | None = None,
    max_rows: int | None = None,
    error_model: str = "plain",
    repeatability: Repeatability | None = None,
) -> IdentifyOutcome:
    """Identify `req`'s dataset; a refusal is an outcome naming the reason; Cancelled on cancel.

    Every value is checked (finite, L > 0, lambda > 0, ...) before anything is stored or
    applied; a result the data do not determine is reported, never made active. A classical
    identification is finished as ClassicalCalibrate's (``run_classical.classical_model_for``):
    λ's σ in the covariance (7 names) when known, with `error_model` "extended" the
    extended model selected on the same measurements, and the model error when the dataset
    records its centroid σ (`repeatability`: the node's, for it).
    """

    def run(fn: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
        return runner.run(
            fn, *args, cancelled=cancelled, timeout=timeout, progress=progress, **kwargs
        )

    try:
        return _identify_checked(req, roots, state, run, max_rows, error_model, repeatability)
    except Cancelled:
        raise
    except (ProcedureError, DatasetError, DataPathError, CalibrationError, ValueError,
            OSError) as exc:  # fmt: skip
        return IdentifyOutcome(False, bounded(f"refused: {exc}"))
    except Exception as exc:  # noqa: BLE001 - a bag's own errors (BagError, ...)
        return IdentifyOutcome(False, bounded(f"refused: {type(exc).__name__}: {exc}"))


def _identify_checked(
    req: IdentifyRequest,
    roots: DataRoots,
    state: CalibrationState,
    run: Callable[..., Any],
    max_rows: int | None,
    error_model: str,
    repeatability: Repeatability | None,
) -> IdentifyOutcome:
    path = _check(req, roots)
    ident, scale, notes, arrays, metadata = _identify(req, roots, path, state, run, max_rows)
    cal = Calibration.from_identification(ident, scale=scale or math.nan, dataset_path=str(path))
    if req.method == "classical":
        # the model error from the centroid σ the live run measured (none: an older dataset)
        sigma = dataset_centroid_sigma(metadata)
        cal, _model = classical_model_for(state, error_model, cal, arrays, sigma, repeatability)
        notes.append(_model_note(cal, error_model))
    state.remember(cal)
    if req.apply:
        try:
            state.activate(cal)
        except NotDetermined as exc:  # the one activation gate (`state.activation_refusal`)
            return IdentifyOutcome(False, bounded(str(exc)), cal)
    message = (
        summary_line(cal)
        + f" from {cal.measurement_count} measurements; {cal.identifiability}"
        + "".join(f"; {n}" for n in notes)
    )
    return IdentifyOutcome(True, message, cal, notes)


def _model_note(cal: Calibration, error_model: str) -> str:
    """What the classical model carries besides γ, L, τ, ζ, u0, v0 (for the message)."""
    note = (
        "lambda's sigma included"
        if "scale" in cal.parameter_names
        else ("lambda's sigma unknown (run CalibrateScale or load a calibration with it)")
    )
    if error_model != "extended":
        return note
    ext = cal.extended()
    if ext is not None:
        return f"{note}; extended model, terms {list(ext.terms)}"
    return f"{note}; extended model {cal.extra.get('extended_model_note', 'not identified')}"

"""The node's calibration state, without ROS: the active calibration and what it implies.

`CalibrationState` holds the active calibration (stored in a `CalibrationStore`), the
latest of each method, the scale path's Jacobian and the drift model, thread-safe;
`CalibrationNotes` are the typed views of what the runs keep in a calibration's
``extra``. A `CalibrationSession` runs against one.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from xyt_core.model.kinematics import CameraParameters, JointLimits, KinematicParameters
from xyt_core.protocol.drift import DriftError, DriftFit, DriftModel, apply_offset
from xyt_core.protocol.servo import image_jacobian
from xyt_core.records.calibration import Calibration
from xyt_core.records.store import CalibrationStore

__all__ = [
    "CalibrationNotes",
    "CalibrationState",
    "NotDetermined",
    "Refused",
    "activation_refusal",
]

#: the calibration methods a model can be validated or re-identified with
MODEL_METHODS = ("self", "classical")


class Refused(Exception):  # noqa: N818 - the request is refused, not an error of the node
    """A request the session does not run; the message is the reason."""


class NotDetermined(Refused):
    """A calibration its data did not determine: never made active (`activation_refusal`)."""


def activation_refusal(cal: Calibration) -> str:
    """Why `cal` must not become active, or '': the one activation gate.

    Every path that makes a calibration active goes through `CalibrationState.activate` or
    `load` and so through this check: Identify / IdentifyDataset, SelfCalibrate,
    ClassicalCalibrate with apply, LoadCalibration, the stored calibration at start. A
    calibration is refused when its identification found it not identifiable (the
    ``identifiable`` flag an identification records, else a verdict other than "ok")."""
    flag = cal.extra.get("identifiable") if isinstance(cal.extra, dict) else None
    verdict = cal.identifiability or ""
    if (
        flag is False
        or verdict.startswith("not identifiable")
        or (flag is None and verdict not in ("", "ok"))
    ):
        return f"refused to apply: {verdict or 'not identifiable'}"
    return ""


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
        #: (calibration, its fitted drift model): `_drift_fit`
        self._drift_cache: tuple[Calibration, DriftFit | None] | None = None

    def load(self) -> Calibration | None:
        """Make the store's calibration active (CalibrationFileError if it is not physical,
        NotDetermined if its data did not determine it)."""
        cal = self.store.load()
        if cal is not None and activation_refusal(cal):
            raise NotDetermined(activation_refusal(cal))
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
        """Make `cal` active: stored atomically (history kept) unless `path` says where it is.

        NotDetermined (nothing stored, nothing changed) if `activation_refusal` refuses it."""
        problem = activation_refusal(cal)
        if problem:
            raise NotDetermined(problem)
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

    # -- drift (xyt_core.protocol.drift)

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
        model = cal.drift() if cal is not None else None
        if model is not None:
            return model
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
        fit = self._drift_fit(cal) if cal is not None else None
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
        """`cal`'s drift model fitted (None: it cannot be fitted), cached on the calibration
        object: the record and its typed drift model are immutable, so a new calibration or
        a re-anchor (a new calibration object) refits it, and nothing else can."""
        with self.lock:
            cached = self._drift_cache
            if cached is not None and cached[0] is cal:
                return cached[1]
        model = cal.drift()
        try:
            fit: DriftFit | None = model.fit() if model is not None else None
        except DriftError:
            fit = None
        with self.lock:
            self._drift_cache = (cal, fit)  # holds cal: its id is not reused meanwhile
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
        model = cal.extended()
        if model is not None:
            from xyt_core.identification.extended_basis import BASE_NAMES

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

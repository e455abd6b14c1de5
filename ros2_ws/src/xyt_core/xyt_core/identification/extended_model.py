"""An extended error model beyond the paper's γ, L, τ (ζ, u0, v0), identified from classical data.

The plain model (eqs. 1 and 8) is w = (1/λ) R p(q; γ, L, τ) + w0. The extended model adds
named terms, each linear in its coefficients (SI; px for image terms):

robot-frame terms, a tool tip displacement Δp(q) [m] added to p (``ROBOT_TERMS``):

* ``rotary_1``: once-per-revolution error motion of the rotary axis (run-out, wobble ×
  tip height, the encoder error's tangential part) that does *not* rotate with the
  table, Δp = (c cos Θ + d sin Θ, d cos Θ − c sin Θ). The co-rotating part of the
  once-per-rev harmonic is a change of L and τ and is absorbed by them;
* ``rotary_2``: twice per revolution, Δp = (a cos 2Θ + b sin 2Θ, c cos 2Θ + d sin 2Θ).
  The rotary encoder's angular error δΘ(Θ) moves the tip tangentially by L δΘ: its
  harmonics k give tip harmonics k ± 1, so at order ≤ 2 it is part of these two terms
  (and of L, τ, w0), not separable from run-out at one L; at L = 87 µm it is ~9 nm;
* ``x_axis_2``, ``x_axis_3``, ``y_axis_2``, ``y_axis_3``: the linear guides' errors (pitch,
  roll through the Abbe offsets, straightness) as polynomials u^k of the normalised
  travel u = (X − x_ref) / h, in both tip coordinates (degrees 0 and 1 are w0, ζ, γ);
* ``axis_scale``: the axes' scale relative to λ (lead error, screw expansion, λ's own
  error): Δp = (s_x (X − x_ref), s_y (Y − y_ref)), dimensionless;

image terms, a displacement Δw [px] of the image point w_l = (1/λ) R p + w0 about the
image centre c, d = w_l − c, ρ = |d| / r_ref (``IMAGE_TERMS``):

* ``lens_k1``: radial distortion Δw = k1 ρ² d;
* ``scale_gradient``: scale non-uniformity Δw = d (g_u d_u + g_v d_v) / r_ref.

Identification (``select_model``, ``fit_extended``): jointly with the six plain parameters
(λ given), by Gauss–Newton from the plain estimate; the model is linear in the extended
coefficients. Model selection is forward selection by cross-validation on held-out
measurements: folds are groups of Θ values (held-out Θ, the hard case for the rotary
terms) when the data hold at least 4 distinct Θ, else random folds; a candidate enters
when it lowers the held-out mean squared error in the folds by at least ``Z_MIN``
standard errors of the per-fold improvement *and* lowers the BIC on all data; when no
single term does, every pair of the remaining terms is tried the same way (terms that
act together, such as the rotary harmonics over a dozen Θ values, can each fail alone).
Each term's report says kept or dropped with those numbers. The selection uses the model
linearised at the plain estimate (exact in the coefficients); the final fit iterates to
convergence.

What data identify what: classical data (image positions over an X-Y area at several Θ)
identify every term, the rotary ones only with enough distinct Θ (the paper's 5 squares
give exactly as many Θ-offsets as ``rotary_1`` + ``rotary_2`` + L, τ, w0 have
unknowns: no redundancy, CV drops them; ``classical_extended_trajectory`` uses 12).
Self-calibration data (one fixed image point, Θ on a circle) see the rotary terms
(the tip must stay put, so every harmonic except the co-rotating once-per-rev one is
visible) but no image term (one image point) and the axis terms only over the 2L circle.

``ResidualLUT`` is the alternative for what no smooth term captures: the held-out
residuals binned on a grid in image space (or joint X, Y), bilinearly interpolated,
kept only when it lowers the held-out error.

The result is data (``ExtendedModel``): named terms with values and σ, the base
parameters of the joint fit, the covariance, a model version; ``to_dict`` / ``from_dict``
for the calibration YAML (``xyt_core.records.calibration``). No ROS import.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xyt_core.identification.extended_basis import (
    BASE_NAMES,
    MODEL_VERSION,
    ROBOT_TERMS,
    TERM_COEFFICIENTS,
    TERM_UNITS,
    ExtendedModelError,
    ModelReference,
    _check_terms,
    _model_points,
    _n_coef,
    _num,
    _opt,
    _plain,
    _split,
    robot_basis,
)
from xyt_core.identification.extended_fit import (
    ClassicalData,
    TermReport,
    _Fit,
    _gauss_newton,
    _jacobian,
    _param_names,
)
from xyt_core.identification.extended_lut import ResidualLUT
from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    image_to_robot,
    joints_for_tool_tip,
    tool_tip_parameter_jacobian,
)

__all__ = [
    "fit_extended",
    "ExtendedModel",
    "classical_extended_trajectory",
]


# --- the model as data ---------------------------------------------------------------------


@dataclass(frozen=True)
class ExtendedModel:
    """An identified extended model (module docstring): data, serialisable.

    base: (γ, L, τ, ζ, u0, v0) of the joint fit (SI, px); scale: λ [m/px] it was fit
    with; terms: kept term names; coefficients: their values in TERM_COEFFICIENTS order;
    covariance / std_dev: of (base, coefficients); reports: per candidate term.
    """

    base: tuple[float, ...]
    scale: float
    reference: ModelReference
    terms: tuple[str, ...]
    coefficients: tuple[float, ...]
    covariance: tuple[tuple[float, ...], ...]
    std_dev: tuple[float, ...]
    residual_rms_px: float = math.nan
    reports: tuple[TermReport, ...] = ()
    selection: dict[str, Any] = field(default_factory=dict)
    lut: ResidualLUT | None = None
    version: str = MODEL_VERSION

    def __post_init__(self) -> None:
        if self.version != MODEL_VERSION:
            raise ExtendedModelError(f"version must be {MODEL_VERSION!r}, got {self.version!r}")
        _check_terms(self.terms)
        p = 6 + _n_coef(self.terms)
        if len(self.base) != 6 or len(self.coefficients) != p - 6:
            raise ExtendedModelError(
                f"base needs 6 values and coefficients {p - 6} for terms {list(self.terms)}"
            )
        cov = np.asarray(self.covariance, float)
        if cov.shape != (p, p) or len(self.std_dev) != p:
            raise ExtendedModelError(f"covariance must be {p} x {p} and std_dev {p} values")
        values = np.concatenate([self.base, self.coefficients, cov.ravel(), self.std_dev])
        if not np.all(np.isfinite(values)):
            raise ExtendedModelError("base, coefficients, covariance and std_dev must be finite")
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ExtendedModelError("scale must be > 0 m/px")

    # -- views ------------------------------------------------------------------------------

    @property
    def names(self) -> list[str]:
        """Parameter names of covariance/std_dev: base names then 'term.coefficient'."""
        return _param_names(self.terms)

    def term(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """(values, σ) of one kept term's coefficients."""
        if name not in self.terms:
            raise KeyError(f"term {name!r} was not kept (kept: {list(self.terms)})")
        k = 6 + _n_coef(self.terms[: self.terms.index(name)])
        n = len(TERM_COEFFICIENTS[name])
        return (
            np.asarray(self.coefficients[k - 6 : k - 6 + n]),
            np.asarray(self.std_dev[k : k + n]),
        )

    @property
    def kinematics(self) -> KinematicParameters:
        return KinematicParameters(*self.base[:3])

    @property
    def camera(self) -> CameraParameters:
        return CameraParameters(self.scale, *self.base[3:])

    def with_base(self, **changes: float) -> ExtendedModel:
        """A copy with some base parameters changed (a re-anchor: length, tau, u0, v0)."""
        base = dict(zip(BASE_NAMES, self.base, strict=True))
        for k, v in changes.items():
            if k not in base:
                raise ExtendedModelError(f"unknown base parameter {k!r}")
            base[k] = float(v)
        return ExtendedModel(**{**self.__dict__, "base": tuple(base[n] for n in BASE_NAMES)})

    # -- forward and inverse kinematics --------------------------------------------------------

    def _coef(self) -> dict[str, np.ndarray]:
        return _split(self.terms, np.asarray(self.coefficients))

    def tool_tip(self, x: Any, y: Any, theta: Any) -> np.ndarray:
        """Corrected forward kinematics: tool tip (..., 2) [m] in the robot frame."""
        x, y, theta = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta))
        )
        p, _ = _model_points(
            np.asarray(self.base), self._coef(), self.scale, self.reference, x, y, theta
        )
        return p

    def image_point(self, x: Any, y: Any, theta: Any, use_lut: bool = True) -> np.ndarray:
        """Corrected forward kinematics to the image (eq. 8 + image terms + LUT), (N, 2) px."""
        x, y, theta = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta))
        )
        _, w = _model_points(
            np.asarray(self.base), self._coef(), self.scale, self.reference, x, y, theta
        )
        if use_lut and self.lut is not None:
            a0, a1 = (w[:, 0], w[:, 1]) if self.lut.space == "image" else (x, y)
            w = w + self.lut(a0, a1)
        return w

    def joints_for_tool_tip(
        self, p: Any, theta: Any, tol_m: float = 1e-12, iterations: int = 20
    ) -> tuple[np.ndarray, np.ndarray]:
        """Inverse kinematics through the robot-frame terms: (X, Y) with tool_tip = p (Newton)."""
        p = np.atleast_2d(np.asarray(p, float))
        theta = np.broadcast_to(np.asarray(theta, float), p.shape[:1])
        kin = self.kinematics
        x, y = (np.atleast_1d(a) for a in joints_for_tool_tip(p, theta, kin))
        g = float(kin.gamma)
        inv = np.linalg.inv(np.array([[1.0, math.sin(g)], [0.0, math.cos(g)]]))
        for _ in range(iterations):
            e = p - self.tool_tip(x, y, theta)
            step = e @ inv.T
            x, y = x + step[:, 0], y + step[:, 1]
            if np.max(np.abs(e)) < tol_m:
                break
        return x, y

    def joints_for_image_point(
        self, w: Any, theta: Any, tol_px: float = 1e-9, iterations: int = 20
    ) -> tuple[np.ndarray, np.ndarray]:
        """Inverse kinematics to an image point (image terms and LUT inverted iteratively)."""
        w = np.atleast_2d(np.asarray(w, float))
        theta = np.broadcast_to(np.asarray(theta, float), w.shape[:1])
        target = image_to_robot(w, self.camera)
        x, y = self.joints_for_tool_tip(target, theta)
        for _ in range(iterations):
            e = w - self.image_point(x, y, theta)
            if np.max(np.abs(e)) < tol_px:
                break
            target = target + image_to_robot(e, CameraParameters(self.scale, self.base[3], 0, 0))
            x, y = self.joints_for_tool_tip(target, theta)
        return x, y

    # -- predicted uncertainty ----------------------------------------------------------------

    def image_jacobian(self, x: Any, y: Any, theta: Any) -> np.ndarray:
        """d w / d(base, coefficients) at joints, (N, 2, p)."""
        x, y, theta = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta))
        )
        data = ClassicalData(x, y, theta, np.zeros_like(x), np.zeros_like(x), self.scale)
        jac = _jacobian(
            np.asarray(self.base), self.terms, np.asarray(self.coefficients), data, self.reference
        )
        return jac.reshape(x.size, 2, -1)

    def tool_tip_jacobian(self, x: Any, y: Any, theta: Any) -> np.ndarray:
        """d p / d(base, coefficients) at joints, (N, 2, p) [m per unit]; image columns 0."""
        x, y, theta = np.broadcast_arrays(
            *(np.atleast_1d(np.asarray(a, float)) for a in (x, y, theta))
        )
        jac = np.zeros((x.size, 2, 6 + _n_coef(self.terms)))
        jac[:, :, :3] = tool_tip_parameter_jacobian(x, y, theta, self.kinematics)
        k = 6
        for t in self.terms:
            n = len(TERM_COEFFICIENTS[t])
            if t in ROBOT_TERMS:
                jac[:, :, k : k + n] = robot_basis(t, x, y, theta, self.reference)
            k += n
        return jac

    def covariance_matrix(self) -> np.ndarray:
        return np.asarray(self.covariance, float)

    # -- plain data ---------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """The YAML section (SI units; px for image quantities)."""
        std = dict(zip(self.names, self.std_dev, strict=True))
        coef = self._coef()
        terms = {}
        for t in self.terms:
            terms[t] = {
                "unit": TERM_UNITS[t],
                "values": {c: float(v) for c, v in zip(TERM_COEFFICIENTS[t], coef[t], strict=True)},
                "std_dev": {c: float(std[f"{t}.{c}"]) for c in TERM_COEFFICIENTS[t]},
            }
        return {
            "version": self.version,
            "base": dict(zip(BASE_NAMES, self.base, strict=True)),
            "scale_m_per_px": self.scale,
            "reference": dict(self.reference.__dict__),
            "terms": terms,
            "parameter_names": self.names,
            "covariance": [list(row) for row in self.covariance],
            "residual_rms_px": _num(self.residual_rms_px),
            "selection": _plain(self.selection),
            "reports": [
                {
                    "name": r.name,
                    "kept": r.kept,
                    "reason": r.reason,
                    "cv_rms_px": _num(r.cv_rms_px),
                    "cv_rms_without_px": _num(r.cv_rms_without_px),
                    "z": _num(r.z),
                    "delta_bic": _num(r.delta_bic),
                }
                for r in self.reports
            ],
            "lut": self.lut.to_dict() if self.lut is not None else None,
        }

    @staticmethod
    def from_dict(doc: Any) -> ExtendedModel:
        """Parse the YAML section; ExtendedModelError names what is wrong."""
        if not isinstance(doc, Mapping):
            raise ExtendedModelError("extended_model must be a mapping")
        version = doc.get("version")
        if version != MODEL_VERSION:
            raise ExtendedModelError(f"extended_model.version must be {MODEL_VERSION!r}")
        try:
            base = tuple(float(doc["base"][n]) for n in BASE_NAMES)
            scale = float(doc["scale_m_per_px"])
            ref = ModelReference(**{k: float(v) for k, v in dict(doc["reference"]).items()})
            terms_doc = doc.get("terms") or {}
            terms = _check_terms(list(terms_doc))
            coef = [float(terms_doc[t]["values"][c]) for t in terms for c in TERM_COEFFICIENTS[t]]
            names = _param_names(terms)
            if list(doc.get("parameter_names", [])) != names:
                raise ExtendedModelError("extended_model.parameter_names do not match the terms")
            cov = tuple(tuple(float(v) for v in row) for row in doc["covariance"])
            reports = tuple(
                TermReport(
                    str(r["name"]),
                    bool(r["kept"]),
                    str(r["reason"]),
                    _opt(r.get("cv_rms_px")),
                    _opt(r.get("cv_rms_without_px")),
                    _opt(r.get("z")),
                    _opt(r.get("delta_bic")),
                )
                for r in doc.get("reports") or []
            )
        except ExtendedModelError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise ExtendedModelError(
                f"extended_model is malformed ({type(exc).__name__}: {exc})"[:200]
            ) from None
        c = np.asarray(cov, float)
        if c.shape != (len(names), len(names)):
            raise ExtendedModelError(
                f"extended_model.covariance must be {len(names)} x {len(names)}"
            )
        lut = ResidualLUT.from_dict(doc["lut"]) if doc.get("lut") is not None else None
        selection = doc.get("selection") or {}
        if not isinstance(selection, Mapping):
            raise ExtendedModelError("extended_model.selection must be a mapping")
        return ExtendedModel(
            base=base,
            scale=scale,
            reference=ref,
            terms=terms,
            coefficients=tuple(coef),
            covariance=cov,
            std_dev=tuple(float(math.sqrt(max(v, 0.0))) for v in np.diag(c)),
            residual_rms_px=_opt(doc.get("residual_rms_px")),
            reports=reports,
            selection=dict(selection),
            lut=lut,
        )


# --- an extra sequence for the extended model ----------------------------------------------


def classical_extended_trajectory(
    thetas: int = 12,
    points_per_side: int = 5,
    side: float = 300e-6,
    centre: tuple[float, float] = (300e-6, 210e-6),
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joints (x, y, theta) of a classical sequence for the extended model: a grid of
    points_per_side² points over a side × side square (joint space, m) at each of
    `thetas` equally spaced Θ values. Θ-diversity is what separates the rotary harmonics
    from L, τ and w0 (the paper's 5 squares cannot); the grid spans X, Y for the axis and
    image terms. 12 × 25 = 300 measurements; its bench time is BenchTiming.sequence_s.
    """
    if thetas < 1 or points_per_side < 2:
        raise ValueError("need thetas >= 1 and points_per_side >= 2")
    g = np.linspace(-0.5, 0.5, points_per_side) * side
    gx, gy = np.meshgrid(g + centre[0], g + centre[1], indexing="ij")
    xs, ys, ts = [], [], []
    for k in range(thetas):
        xs.append(gx.ravel())
        ys.append(gy.ravel())
        ts.append(np.full(gx.size, 2 * math.pi * k / thetas))
    return np.concatenate(xs), np.concatenate(ys), np.concatenate(ts)


def _model(
    data: ClassicalData,
    terms: tuple[str, ...],
    fit: _Fit,
    ref: ModelReference,
    reports: tuple[TermReport, ...],
    selection: dict[str, Any],
) -> ExtendedModel:
    std = np.sqrt(np.diag(fit.covariance))
    return ExtendedModel(
        base=tuple(float(v) for v in fit.base),
        scale=float(data.scale),
        reference=ref,
        terms=terms,
        coefficients=tuple(float(v) for v in fit.coef),
        covariance=tuple(tuple(float(v) for v in row) for row in fit.covariance),
        std_dev=tuple(float(v) for v in std),
        residual_rms_px=math.sqrt(float((fit.residuals**2).sum()) / len(data)),
        reports=reports,
        selection=selection,
    )


def fit_extended(
    data: ClassicalData,
    terms: Sequence[str],
    base0: Sequence[float],
    reference: ModelReference | None = None,
) -> ExtendedModel:
    """Fit the plain parameters (γ, L, τ, ζ, u0, v0) jointly with the given terms (no selection).

    base0: the plain estimate to start from (identification.identify_classical values).
    Raises IdentifiabilityError when the data cannot determine the terms.
    """
    terms = _check_terms(terms)
    ref = reference or ModelReference.from_joints(data.x, data.y)
    fit = _gauss_newton(data, terms, np.asarray(base0, float), ref)
    reports = tuple(TermReport(t, True, "requested", math.nan, math.nan, math.nan) for t in terms)
    return _model(data, terms, fit, ref, reports, {})

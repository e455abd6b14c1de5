"""The extended error model's selection of terms by cross-validation (no ROS import).

Terms enter one at a time (or as a pair when no single one passes) while they lower
the cross-validated residual by enough (``Z_MIN``); then a residual look-up table is
tried. `select_for_classical` is what a classical calibration runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from xyt_core.identification.extended_basis import (
    DEFAULT_TERMS,
    EXTENDED_SQUARES,
    MIN_EXTENDED_THETAS,
    TERM_COEFFICIENTS,
    Z_MIN,
    ExtendedModelError,
    IdentifiabilityError,
    ModelReference,
    _check_terms,
    _model_points,
    _n_coef,
)
from xyt_core.identification.extended_fit import (
    ClassicalData,
    TermReport,
    _gauss_newton,
    _jacobian,
    _null_space_check,
    _param_names,
)
from xyt_core.identification.extended_lut import ResidualLUT
from xyt_core.identification.extended_model import ExtendedModel, _model

__all__ = [
    "distinct_thetas",
    "select_for_classical",
    "select_model",
]


def distinct_thetas(theta: np.ndarray) -> int:
    """How many distinct Θ values (to 1 µrad) a dataset holds."""
    return int(np.unique(np.round(np.mod(np.asarray(theta, float), 2 * math.pi), 6)).size)


def select_for_classical(
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
    base: Sequence[float],
) -> tuple[ExtendedModel | None, str]:
    """`select_model` on a classical dataset (x, y [m], theta [rad], u, v [px], λ [m/px])
    about its plain parameters `base` (BASE_NAMES), or (None, why not) when the data cannot
    support one: fewer than MIN_EXTENDED_THETAS distinct Θ, or select_model's refusal.
    The one home of this guard for the calibration node and the ``identify`` CLI."""
    n_theta = distinct_thetas(np.asarray(theta, float))
    if n_theta < MIN_EXTENDED_THETAS:
        # The paper's squares: as many Θ offsets as the rotary harmonics, L, τ and w0 have
        # unknowns; a term fit there takes up the rotary errors and misplaces other points.
        return None, (
            f"not identified: {n_theta} distinct Theta values cannot separate the rotary "
            f"harmonics from L, tau, w0 and the other terms (needs >= {MIN_EXTENDED_THETAS}: "
            f"ClassicalCalibrate squares, default {EXTENDED_SQUARES} with error_model extended)"
        )
    try:
        data = ClassicalData(*(np.asarray(a, float) for a in (x, y, theta, u, v)), scale)
        return select_model(data, list(base)), ""
    except ExtendedModelError as exc:  # e.g. too few measurements: the plain model stays
        return None, f"not identified: {exc}"


def _folds(data: ClassicalData, k: int, seed: int) -> tuple[np.ndarray, str]:
    theta = np.round(np.mod(data.theta, 2 * math.pi), 6)
    values, inverse = np.unique(theta, return_inverse=True)
    if values.size >= 4:
        k = min(k, values.size)
        return inverse % k, f"{k} folds by Theta value ({values.size} values)"
    rng = np.random.default_rng(seed)
    return rng.permutation(len(data)) % k, f"{k} random folds"


def _linear_cv(
    jac: np.ndarray, r0: np.ndarray, cols: np.ndarray, fold_rows: np.ndarray, k: int
) -> np.ndarray:
    """Held-out MSE per fold [px²] of the linearised fit using the given columns."""
    out = np.empty(k)
    a = jac[:, cols]
    norms = np.linalg.norm(a, axis=0)
    a = a / norms
    for f in range(k):
        test = fold_rows == f
        step = np.linalg.lstsq(a[~test], r0[~test], rcond=None)[0]
        e = r0[test] - a[test] @ step
        out[f] = float(e @ e) / max(test.sum(), 1) * 2.0
    return out


def select_model(
    data: ClassicalData,
    base0: Sequence[float],
    candidates: Sequence[str] = DEFAULT_TERMS,
    *,
    folds: int = 12,
    seed: int = 0,
    z_min: float = Z_MIN,
    lut: str | None = "image",
    reference: ModelReference | None = None,
    pairs: bool = True,
) -> ExtendedModel:
    """Forward selection of the extended terms by held-out cross-validation (module docstring).

    base0: the plain estimate (γ, L, τ, ζ, u0, v0). lut: "image", "joint" or None, the
    residual look-up table tried after the terms (kept when it lowers the held-out error).
    pairs: try pairs of terms when no single term passes (False: the greedy step alone).
    """
    candidates = _check_terms(candidates)
    ref = reference or ModelReference.from_joints(data.x, data.y)
    base0 = np.asarray(base0, float)
    group, fold_text = _folds(data, folds, seed)
    k = int(group.max()) + 1
    fold_rows = np.repeat(group, 2)
    w0 = _model_points(base0, {}, data.scale, ref, data.x, data.y, data.theta)[1]
    r0 = (data.measured - w0).ravel()
    jac = _jacobian(base0, candidates, np.zeros(_n_coef(candidates)), data, ref)
    n_rows = jac.shape[0]
    col_of: dict[str, np.ndarray] = {}
    j = 6
    for t in candidates:
        n = len(TERM_COEFFICIENTS[t])
        col_of[t] = np.arange(j, j + n)
        j += n

    def rss(cols: np.ndarray) -> float:
        a = jac[:, cols]
        step = np.linalg.lstsq(a / np.linalg.norm(a, axis=0), r0, rcond=None)[0]
        e = r0 - (a / np.linalg.norm(a, axis=0)) @ step
        return float(e @ e)

    def bic(cols: np.ndarray) -> float:
        return n_rows * math.log(rss(cols) / n_rows) + cols.size * math.log(n_rows)

    selected: list[str] = []
    cols = np.arange(6)
    current = _linear_cv(jac, r0, cols, fold_rows, k)
    plain_cv = math.sqrt(current.mean())
    reports: dict[str, TermReport] = {}
    remaining = list(candidates)

    def trial(names: tuple[str, ...]) -> tuple[float, tuple[str, ...], np.ndarray, float, float]:
        """(held-out MSE, names, per-fold MSE, z, ΔBIC) of adding `names` to the kept terms."""
        trial_cols = np.concatenate([cols, *(col_of[t] for t in names)])
        _null_space_check(jac[:, trial_cols], _param_names(selected + list(names)), n_rows)
        mse = _linear_cv(jac, r0, trial_cols, fold_rows, k)
        d = current - mse
        se = float(d.std(ddof=1)) / math.sqrt(k) if k > 1 else math.inf
        z = float(d.mean()) / se if se > 0 else (math.inf if d.mean() > 0 else 0.0)
        return float(mse.mean()), names, mse, z, bic(trial_cols) - bic(cols)

    def passes(a: tuple[float, tuple[str, ...], np.ndarray, float, float]) -> bool:
        return a[3] >= z_min and a[4] < 0

    while remaining:
        trials = []
        unusable: list[str] = []
        for t in remaining:
            try:
                trials.append(trial((t,)))
            except IdentifiabilityError as exc:
                reports[t] = TermReport(
                    t, False, f"dropped: {exc}", math.nan, math.sqrt(current.mean()), math.nan
                )
                unusable.append(t)
        remaining = [t for t in remaining if t not in unusable]
        if not trials:
            break
        trials.sort(key=lambda a: a[0])
        passing = [a for a in trials if passes(a)]
        if not passing and pairs:
            # Look one step further: two terms that act together (the rotary harmonics,
            # whose Θ-offsets alias each other over a few Θ values) can each fail alone.
            pair_trials = []
            for i, a in enumerate(remaining):
                for b in remaining[i + 1 :]:
                    try:
                        pair_trials.append(trial((a, b)))
                    except IdentifiabilityError:
                        continue
            passing = sorted((a for a in pair_trials if passes(a)), key=lambda a: a[0])
        if passing:
            best_mse, best, best_fold, best_z, best_dbic = passing[0]
            together = f" (as the pair {' + '.join(best)}: neither passed alone)"
            for name in best:
                selected.append(name)
                reports[name] = TermReport(
                    name,
                    True,
                    f"kept: held-out RMS {math.sqrt(current.mean()):.4g} -> "
                    f"{math.sqrt(best_mse):.4g} px (z = {best_z:.3g} >= {z_min:g}), "
                    f"delta BIC {best_dbic:.4g}" + (together if len(best) > 1 else ""),
                    math.sqrt(best_mse),
                    math.sqrt(current.mean()),
                    best_z,
                    best_dbic,
                )
                remaining.remove(name)
            cols = np.concatenate([cols, *(col_of[t] for t in best)])
            current = best_fold
            continue
        for mse_mean, (t,), _mse, z, dbic in trials:
            why = []
            if z < z_min:
                why.append(f"held-out gain z = {z:.3g} < {z_min:g}")
            if not dbic < 0:
                why.append(f"delta BIC {dbic:.4g} >= 0")
            if not why:
                why.append("another term was better")
            reports[t] = TermReport(
                t,
                False,
                f"dropped: held-out RMS {math.sqrt(current.mean()):.4g} -> "
                f"{math.sqrt(mse_mean):.4g} px; " + ", ".join(why),
                math.sqrt(mse_mean),
                math.sqrt(current.mean()),
                z,
                dbic,
            )
        break
    fit = _gauss_newton(data, tuple(t for t in candidates if t in selected), base0, ref)
    terms = tuple(t for t in candidates if t in selected)
    selection = {
        "folds": fold_text,
        "z_min": z_min,
        "cv_rms_plain_px": plain_cv,
        "cv_rms_px": math.sqrt(current.mean()),
        "n_measurements": len(data),
    }
    model = _model(data, terms, fit, ref, tuple(reports[t] for t in candidates), selection)
    if lut is not None:
        model = _try_lut(model, data, group, k, lut)
    return model


def _lut_axes(model: ExtendedModel, space: str, data: ClassicalData) -> tuple[np.ndarray, ...]:
    if space == "image":
        w = model.image_point(data.x, data.y, data.theta, use_lut=False)
        return w[:, 0], w[:, 1]
    if space == "joint":
        return data.x, data.y
    raise ExtendedModelError(f"lut space must be 'image' or 'joint', got {space!r}")


def _try_lut(
    model: ExtendedModel, data: ClassicalData, group: np.ndarray, k: int, space: str
) -> ExtendedModel:
    res = data.measured - model.image_point(data.x, data.y, data.theta, use_lut=False)
    a0, a1 = _lut_axes(model, space, data)
    with_lut, without = 0.0, 0.0
    for f in range(k):
        test = group == f
        lut = ResidualLUT.build(space, a0[~test], a1[~test], res[~test])
        e = res[test] - lut(a0[test], a1[test])
        with_lut += float((e * e).sum())
        without += float((res[test] ** 2).sum())
    cv_with = math.sqrt(with_lut / len(data))
    cv_without = math.sqrt(without / len(data))
    selection = dict(model.selection)
    selection["lut"] = {
        "space": space,
        "cv_rms_px": cv_with,
        "cv_rms_without_px": cv_without,
        "kept": cv_with < 0.95 * cv_without,
    }
    lut = None
    if cv_with < 0.95 * cv_without:
        full = ResidualLUT.build(space, a0, a1, res)
        lut = ResidualLUT(full.space, full.axis0, full.axis1, full.values, cv_with, cv_without)
    return ExtendedModel(**{**model.__dict__, "lut": lut, "selection": selection})

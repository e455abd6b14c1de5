"""The search of an identification: differential evolution, then a local polish (no ROS import).

Differential evolution (the paper's method) over the search bounds, then a
least-squares polish in scaled coordinates from its best candidate.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.optimize import differential_evolution, minimize

__all__ = [
    "IdentificationCancelled",
]

ProgressCallback = Callable[[int, float, np.ndarray], bool]


class IdentificationCancelled(RuntimeError):  # noqa: N818 - the name says what happened
    """The progress callback asked to stop; no result was produced."""


# --- DE driver --------------------------------------------------------------------


@dataclass
class _DeOutcome:
    x: np.ndarray
    fun: float
    nit: int


def _run_de(
    objective: Callable[[np.ndarray], np.ndarray],
    de_bounds: list[tuple[float, float]],
    *,
    seed: int | None,
    callback: ProgressCallback | None,
    expand: Callable[[np.ndarray], np.ndarray],
    popsize: int,
    maxiter: int,
    tol: float,
    mutation: float | tuple[float, float],
    recombination: float,
) -> _DeOutcome:
    generation = 0
    stopped = False

    def on_generation(intermediate_result: Any) -> bool:
        nonlocal generation, stopped
        generation += 1
        if callback is None:
            return False
        if callback(generation, float(intermediate_result.fun), expand(intermediate_result.x)):
            stopped = True
        return stopped

    res = differential_evolution(
        objective,
        de_bounds,
        strategy="rand1bin",
        maxiter=maxiter,
        popsize=popsize,
        tol=tol,
        atol=0.0,
        mutation=mutation,
        recombination=recombination,
        rng=seed,
        callback=on_generation,
        polish=False,
        init="latinhypercube",
        updating="deferred",
        vectorized=True,
    )
    if stopped:
        raise IdentificationCancelled(
            f"identification stopped by the callback at DE generation {generation}"
        )
    return _DeOutcome(np.asarray(res.x, dtype=float), float(res.fun), int(res.nit))


def _scaled_minimize(
    fun_grad: Callable[[np.ndarray], tuple[float, np.ndarray]],
    x0: np.ndarray,
    typical: np.ndarray,
    bounds: list[tuple[float, float]],
) -> np.ndarray:
    """L-BFGS-B on z = (x − x0) / typical with the cost normalised by its start value."""
    f0 = max(fun_grad(x0)[0], 1e-300)

    def fz(z: np.ndarray) -> tuple[float, np.ndarray]:
        f, g = fun_grad(x0 + z * typical)
        return f / f0, g * typical / f0

    zb = [
        ((lo - x) / t if math.isfinite(lo) else None, (hi - x) / t if math.isfinite(hi) else None)
        for (lo, hi), x, t in zip(bounds, x0, typical, strict=True)
    ]
    res = minimize(
        fz,
        np.zeros_like(x0),
        jac=True,
        method="L-BFGS-B",
        bounds=zb,
        options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 2000},
    )
    z = res.x if res.fun <= 1.0 else np.zeros_like(x0)
    return x0 + z * typical


def _de_options(popsize: int, maxiter: int, tol: float) -> None:
    if popsize < 1 or maxiter < 1 or not tol > 0:
        raise ValueError(f"need popsize >= 1, maxiter >= 1, tol > 0; got {popsize, maxiter, tol}")

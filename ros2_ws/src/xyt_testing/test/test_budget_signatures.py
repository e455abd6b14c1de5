"""Bench error terms leave their documented signature in the identification's residuals.

Each error term of docs/error_budget.md, through the code under test: synthetic
classical measurements from the simulated bench's physics (xyt_sim, the truth) with one
error term set alone, the plain model identified by xyt_core, and the residuals it
leaves compared with what the term predicts (docs/error_budget.md). Noise-free, so the
signature is the whole residual.
"""

from __future__ import annotations

import numpy as np
from xyt_core.identification.costs import classical_image_points, classical_residuals
from xyt_core.identification.solver import identify_classical
from xyt_core.protocol.synthetic import classical_trajectory
from xyt_sim.budget import zero_budget
from xyt_sim.errors import realise
from xyt_sim.optics import lens_displacement
from xyt_testing.sim_bench import CAMERA, SimBench

CENTRE_PX = np.array([511.5, 383.5])


def _alone(**terms: float) -> SimBench:
    """A bench with every term off but `terms` ('group.term' keys), no noise at all."""
    budget = zero_budget().with_terms(terms)
    return SimBench(realise(budget, seed=1), centroid_sigma_px=0.0)


def _classical_residuals(sim: SimBench) -> tuple[np.ndarray, np.ndarray]:
    """(measured image points (N, 2), residuals computed − measured (N, 2)) of the plain model."""
    x, y, theta = classical_trajectory()
    xr, yr, tr, u, v = sim.measure(x, y, theta)
    result = identify_classical(xr, yr, tr, u, v, CAMERA.scale_m_per_px, seed=3)
    res = classical_residuals(result.values, xr, yr, tr, u, v, CAMERA.scale_m_per_px)
    return np.stack([u, v], -1), res.reshape(-1, 2)


def test_lens_distortion_leaves_its_unabsorbed_radial_pattern_in_the_classical_residuals():
    k1 = 2.0e-3
    sim = _alone(**{"camera.distortion_k1": k1})
    x, y, theta = classical_trajectory()
    xr, yr, tr, u, v = sim.measure(x, y, theta)
    result = identify_classical(xr, yr, tr, u, v, CAMERA.scale_m_per_px, seed=3)
    lam = CAMERA.scale_m_per_px
    res = classical_residuals(result.values, xr, yr, tr, u, v, lam).reshape(-1, 2)
    # the signature: the lens's radial displacement (k1 ρ²(w − c), xyt_sim's truth) less
    # the part the plain model absorbs (its Jacobian's column space: offset, rotation, ...)
    w = np.stack([u, v], -1)
    shift = lens_displacement(w, sim.camera, sim.errors).reshape(-1)
    jac = np.stack(
        [
            (
                classical_image_points(result.values + h * np.eye(6)[i], xr, yr, tr, lam)
                - classical_image_points(result.values - h * np.eye(6)[i], xr, yr, tr, lam)
            ).reshape(-1)
            / (2 * h)
            for i, h in enumerate((1e-7, 1e-10, 1e-7, 1e-7, 1e-4, 1e-4))
        ],
        -1,
    )
    unabsorbed = shift - jac @ np.linalg.lstsq(jac, shift, rcond=None)[0]
    predicted = -unabsorbed.reshape(-1, 2)  # residual = computed − measured
    assert np.sqrt(np.mean(res**2)) > 0.01  # px: a visible signature
    assert np.sqrt(np.mean((res - predicted) ** 2)) < 0.1 * np.sqrt(np.mean(res**2))
    # and what is left grows with the radius as the cubic does
    rho = np.hypot(*(w - CENTRE_PX).T)
    outer, inner = rho > np.quantile(rho, 0.8), rho < np.quantile(rho, 0.2)
    assert np.mean(np.abs(shift.reshape(-1, 2)[outer])) > 2 * np.mean(
        np.abs(shift.reshape(-1, 2)[inner])
    )


def test_with_every_term_off_the_residuals_vanish():
    _, res = _classical_residuals(_alone())
    assert np.max(np.abs(res)) < 1e-3  # px: the chain and the model agree, no noise


def test_a_guide_pitch_error_is_seen_by_the_residuals_and_the_ideal_bench_is_not():
    # a pure, noise-free Abbe error through the tool's height above the X guide
    sim = _alone(**{"linear.pitch_rad": 150e-6})
    _, res = _classical_residuals(sim)
    assert np.sqrt(np.mean(res**2)) > 1e-3  # px: the plain model cannot absorb it all

"""Cost functions of the two calibration methods (paper eqs. 2 and 3).

Parameter vectors follow ``SELF_PARAMETER_NAMES`` (γ, L, τ) and
``CLASSICAL_PARAMETER_NAMES`` (γ, L, τ, ζ, u0, v0), in SI units and pixels.
Every cost accepts one vector of shape ``(n_params,)`` (returns a float) or a
whole differential-evolution population of shape ``(n_params, S)`` (returns an
array of shape ``(S,)``), which is how ``scipy.optimize.differential_evolution``
calls a function with ``vectorized=True``.

Two forms of each cost:

* the paper's sum of norms: ``self_calibration_cost`` (eq. 2) sums |P_c^i − P_c^j|
  over the N(N−1)/2 pairs of poses (the point is planar: N(N−1)/2 2-vectors; the
  paper's count 3N(N−1)/2 is for 3-D points), ``classical_cost`` (eq. 3) sums
  |w_c^n − w_r^n| over the N measurements, in pixels;
* a least-squares form, whose minimiser is the maximum-likelihood estimate for
  Gaussian noise: since Σ_{i<j} |a_i − a_j|² = N Σ_i |a_i − ā|², the self-calibration
  residual is the deviation of each computed point from their mean (equivalently,
  the fixed point is a nuisance parameter), O(N) instead of O(N²). For the
  classical cost the image offset w0 = (u0, v0) enters linearly, and
  ``classical_offset`` gives its least-squares value for the other parameters.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.distance import cdist

from xyt_core.model.kinematics import (
    CameraParameters,
    KinematicParameters,
    image_rotation,
    robot_to_image,
    tool_tip_parameter_jacobian,
    tool_tip_position,
)

SELF_PARAMETER_NAMES = ("gamma", "length", "tau")
CLASSICAL_PARAMETER_NAMES = ("gamma", "length", "tau", "zeta", "u0", "v0")

# Pairwise differences are computed in blocks of at most this many.
_PAIR_CHUNK = 2_000_000


def _fields(params: np.ndarray, n: int) -> tuple[list[np.ndarray], bool]:
    """Split (n,) or (n, S) parameters into fields broadcastable against (N,) joints."""
    params = np.asarray(params, dtype=float)
    if params.shape[:1] != (n,) or params.ndim > 2:
        raise ValueError(f"parameters must have shape ({n},) or ({n}, S), got {params.shape}")
    if params.ndim == 1:
        return [params[k] for k in range(n)], False
    return [params[k][:, None] for k in range(n)], True


def self_calibration_points(
    params: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray
) -> np.ndarray:
    """Computed tool tip P_c^n for each pose, (N, 2) or (S, N, 2) for a population, metres."""
    (gamma, length, tau), _ = _fields(params, 3)
    return tool_tip_position(x, y, theta, KinematicParameters(gamma, length, tau))


def _pairwise_norm_sum(points: np.ndarray) -> np.ndarray:
    """Σ_{i<j} |p_i − p_j| over the last-but-one axis of (..., N, 2) points.

    Exact; memory O(N + _PAIR_CHUNK) whatever N (time O(N²)): small sets take all
    pairs at once, larger ones are summed in blocks of rows.
    """
    n = points.shape[-2]
    px = np.ascontiguousarray(points[..., 0].reshape((-1, n)))
    py = np.ascontiguousarray(points[..., 1].reshape((-1, n)))
    total = np.zeros(px.shape[0])
    n_pairs = n * (n - 1) // 2
    if n_pairs <= _PAIR_CHUNK:
        i, j = np.triu_indices(n, 1)
        step = max(1, _PAIR_CHUNK // max(1, i.size))
        for start in range(0, px.shape[0], step):
            dx = px[start : start + step, i] - px[start : start + step, j]
            dy = py[start : start + step, i] - py[start : start + step, j]
            total[start : start + step] = np.sqrt(dx * dx + dy * dy).sum(axis=-1)
        return total.reshape(points.shape[:-2])
    rows = max(1, _PAIR_CHUNK // n)
    for m in range(px.shape[0]):
        pts = np.stack([px[m], py[m]], axis=-1)
        acc = 0.0
        for s in range(0, n, rows):
            block = cdist(pts[s : s + rows], pts[s:])  # (B, N − s); within-block part symmetric
            b = block.shape[0]
            acc += float(block[:, b:].sum()) + 0.5 * float(block[:, :b].sum())
        total[m] = acc
    return total.reshape(points.shape[:-2])


#: Directions of the projection formula in ``pairwise_norm_sum_projected``.
PROJECTION_DIRECTIONS = 256


def pairwise_norm_sum_projected(
    points: np.ndarray, directions: int = PROJECTION_DIRECTIONS
) -> float:
    """Σ_{i<j} |p_i − p_j| of (N, 2) points in O(K N log N) time and O(N) memory.

    Uses |d| = ½ ∫_0^π |d · e(φ)| dφ (Cauchy–Crofton) with the K-point midpoint rule;
    for each direction the 1-D sum over pairs is exact from the sorted projections,
    Σ_{i<j} |a_i − a_j| = Σ_k (2k − N + 1) a_(k). For every pair the rule's ratio to
    |d| lies in [x cot x, x csc x], x = π/(2K), so the relative error of the sum is at
    most x²/3 (1.3e-5 for K = 256).
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ValueError(f"points must have shape (N, 2), got {pts.shape}")
    if directions < 1:
        raise ValueError(f"directions must be >= 1, got {directions}")
    n = pts.shape[0]
    pts = pts - pts.mean(axis=0)
    weights = 2.0 * np.arange(n) - (n - 1)
    phi = (np.arange(directions) + 0.5) * (np.pi / directions)
    total = 0.0
    batch = max(1, 4_000_000 // max(1, n))
    for start in range(0, directions, batch):
        ph = phi[start : start + batch]
        proj = np.sort(np.outer(np.cos(ph), pts[:, 0]) + np.outer(np.sin(ph), pts[:, 1]), axis=1)
        total += float((proj @ weights).sum())
    return 0.5 * (np.pi / directions) * total


def self_calibration_cost(
    params: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray
) -> float | np.ndarray:
    """E_sel = Σ_{i<j} |P_c^i − P_c^j| [m] (eq. 2), over the N(N−1)/2 pairs of poses."""
    cost = _pairwise_norm_sum(self_calibration_points(params, x, y, theta))
    return float(cost) if cost.ndim == 0 else cost


def _pair_weights(points: np.ndarray) -> tuple[float, np.ndarray]:
    """Σ_{i<j} |p_i − p_j| and, per point n, Σ_j unit(p_n − p_j), in blocks of rows."""
    n = points.shape[0]
    if n * (n - 1) // 2 <= _PAIR_CHUNK:
        i, j = np.triu_indices(n, 1)
        d = points[i] - points[j]
        norms = np.hypot(d[:, 0], d[:, 1])
        unit = d / np.maximum(norms, 1e-300)[:, None]
        weight = np.zeros_like(points)
        np.add.at(weight, i, unit)
        np.add.at(weight, j, -unit)
        return float(norms.sum()), weight
    rows = max(1, _PAIR_CHUNK // n)
    total = 0.0
    weight = np.zeros_like(points)
    for s in range(0, n, rows):
        d = points[s : s + rows, None, :] - points[None, :, :]  # (B, N, 2), all j
        norms = np.hypot(d[..., 0], d[..., 1])
        weight[s : s + rows] = (d / np.maximum(norms, 1e-300)[..., None]).sum(axis=1)
        total += 0.5 * float(norms.sum())
    return total, weight


def self_calibration_cost_gradient(
    params: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray
) -> tuple[float, np.ndarray]:
    """E_sel (eq. 2) and its gradient with respect to (γ, L, τ), for one parameter vector."""
    points = self_calibration_points(params, x, y, theta)
    jac = tool_tip_parameter_jacobian(x, y, theta, KinematicParameters(*np.asarray(params)))
    # Σ_pairs unit_ijᵀ (J_i − J_j) = Σ_n (Σ_{pairs with i=n} unit − Σ_{pairs with j=n} unit)ᵀ J_n
    cost, weight = _pair_weights(points)
    grad = np.einsum("nk,nkp->p", weight, jac)
    return cost, grad


def self_calibration_residuals(
    params: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    fixed_point: np.ndarray | None = None,
) -> np.ndarray:
    """Least-squares residuals P_c^n − c, flattened to (2N,) or (S, 2N), metres.

    c is the fixed point (robot frame); None uses the mean of the computed points,
    its least-squares value for these parameters.
    """
    points = self_calibration_points(params, x, y, theta)
    centre = points.mean(axis=-2, keepdims=True) if fixed_point is None else fixed_point
    r = points - centre
    return r.reshape(r.shape[:-2] + (-1,))


def self_calibration_lsq_cost(
    params: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray
) -> float | np.ndarray:
    """Σ_n |P_c^n − P̄_c|² [m²] = (1/N) Σ_{i<j} |P_c^i − P_c^j|², the least-squares form of eq. 2."""
    points = self_calibration_points(params, x, y, theta)
    d = points - points.mean(axis=-2, keepdims=True)
    cost = np.einsum("...nk,...nk->...", d, d)
    return float(cost) if cost.ndim == 0 else cost


# --- classical calibration (eq. 3) ---------------------------------------------


def classical_image_points(
    params: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray, scale: float
) -> np.ndarray:
    """Computed image positions w_c^n (eqs. 1 and 8), (N, 2) or (S, N, 2), px."""
    (gamma, length, tau, zeta, u0, v0), _ = _fields(params, 6)
    p = tool_tip_position(x, y, theta, KinematicParameters(gamma, length, tau))
    return robot_to_image(p, CameraParameters(scale, zeta, u0, v0))


def _measured(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([np.asarray(u, dtype=float), np.asarray(v, dtype=float)], axis=-1)


def classical_cost(
    params: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
) -> float | np.ndarray:
    """E_cla = Σ_n |w_c^n − w_r^n| [px] (eq. 3): computed vs measured image positions."""
    d = classical_image_points(params, x, y, theta, scale) - _measured(u, v)
    cost = np.hypot(d[..., 0], d[..., 1]).sum(axis=-1)
    return float(cost) if cost.ndim == 0 else cost


def classical_residuals(
    params: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
) -> np.ndarray:
    """Least-squares residuals w_c^n − w_r^n, flattened to (2N,) or (S, 2N), px."""
    d = classical_image_points(params, x, y, theta, scale) - _measured(u, v)
    return d.reshape(d.shape[:-2] + (-1,))


def classical_lsq_cost(
    params: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
) -> float | np.ndarray:
    """Σ_n |w_c^n − w_r^n|² [px²], the least-squares form of eq. 3."""
    d = classical_image_points(params, x, y, theta, scale) - _measured(u, v)
    cost = np.einsum("...nk,...nk->...", d, d)
    return float(cost) if cost.ndim == 0 else cost


def _image_without_offset(
    params4: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray, scale: float
) -> np.ndarray:
    (gamma, length, tau, zeta), _ = _fields(params4, 4)
    p = tool_tip_position(x, y, theta, KinematicParameters(gamma, length, tau))
    return robot_to_image(p, CameraParameters(scale, zeta, 0.0, 0.0))


def classical_offset(
    params4: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
) -> np.ndarray:
    """Least-squares w0 = (u0, v0) [px] for (γ, L, τ, ζ): mean of w_r − R p / λ; (2,) or (S, 2)."""
    return (_measured(u, v) - _image_without_offset(params4, x, y, theta, scale)).mean(axis=-2)


def classical_profiled_lsq_cost(
    params4: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
) -> float | np.ndarray:
    """min over w0 of Σ_n |w_c^n − w_r^n|² [px²], as a function of (γ, L, τ, ζ) only."""
    d = _measured(u, v) - _image_without_offset(params4, x, y, theta, scale)
    d = d - d.mean(axis=-2, keepdims=True)
    cost = np.einsum("...nk,...nk->...", d, d)
    return float(cost) if cost.ndim == 0 else cost


def classical_profiled_cost(
    params4: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
) -> float | np.ndarray:
    """E_cla (eq. 3) [px] at (γ, L, τ, ζ) with w0 set to its least-squares value."""
    d = _measured(u, v) - _image_without_offset(params4, x, y, theta, scale)
    d = d - d.mean(axis=-2, keepdims=True)
    cost = np.hypot(d[..., 0], d[..., 1]).sum(axis=-1)
    return float(cost) if cost.ndim == 0 else cost


def classical_jacobian(
    params: np.ndarray, x: np.ndarray, y: np.ndarray, theta: np.ndarray, scale: float
) -> np.ndarray:
    """d w_c^n / d(γ, L, τ, ζ, u0, v0), shape (N, 2, 6), for one parameter vector."""
    gamma, length, tau, zeta, _, _ = (float(p) for p in np.asarray(params, dtype=float))
    kin = KinematicParameters(gamma, length, tau)
    p = tool_tip_position(x, y, theta, kin)
    jp = tool_tip_parameter_jacobian(x, y, theta, kin)
    rot = image_rotation(zeta)
    c, s = np.cos(zeta), np.sin(zeta)
    d_rot = np.array([[s, -c], [-c, -s]])
    n = p.shape[0]
    jac = np.zeros((n, 2, 6))
    jac[:, :, :3] = np.einsum("ij,njp->nip", rot, jp) / scale
    jac[:, :, 3] = p @ d_rot.T / scale
    jac[:, 0, 4] = 1.0
    jac[:, 1, 5] = 1.0
    return jac


def classical_cost_gradient(
    params: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    theta: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    scale: float,
) -> tuple[float, np.ndarray]:
    """E_cla (eq. 3) and its gradient with respect to (γ, L, τ, ζ, u0, v0), one vector."""
    d = classical_image_points(params, x, y, theta, scale) - _measured(u, v)
    norms = np.hypot(d[:, 0], d[:, 1])
    unit = d / np.maximum(norms, 1e-300)[:, None]
    grad = np.einsum("nk,nkp->p", unit, classical_jacobian(params, x, y, theta, scale))
    return float(norms.sum()), grad


# --- precomputed forms for differential evolution ------------------------------------
#
# For fixed parameters the model is linear in four per-measurement features
# F_n = (X_n, Y_n, cos Θ_n, sin Θ_n): with a = L cos(τ − γ), b = L sin(τ − γ),
#   x_R = X + sin γ · Y + a cos Θ − b sin Θ,   y_R = cos γ · Y + a sin Θ + b cos Θ
# (cos(Θ − γ + τ) = cos Θ cos(τ − γ) − sin Θ sin(τ − γ)). A least-squares cost whose
# offset (fixed point, or w0) is profiled out is then a quadratic form in the
# coefficients with the Gram matrix of the centred features: exact, and O(1) per
# candidate instead of O(N) trigonometry.


def _features(x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> np.ndarray:
    theta = np.asarray(theta, dtype=float)
    return np.stack([np.asarray(x, float), np.asarray(y, float), np.cos(theta), np.sin(theta)])


def _population(params: np.ndarray, n: int) -> tuple[np.ndarray, bool]:
    params = np.asarray(params, dtype=float)
    if params.shape[:1] != (n,) or params.ndim > 2:
        raise ValueError(f"parameters must have shape ({n},) or ({n}, S), got {params.shape}")
    return (params[:, None], True) if params.ndim == 1 else (params, False)


class SelfCalibrationCosts:
    """Eq. 2 and its least-squares form for fixed poses, vectorised over a population."""

    def __init__(self, x: np.ndarray, y: np.ndarray, theta: np.ndarray) -> None:
        self.features = _features(x, y, theta)
        centred = self.features - self.features.mean(axis=1, keepdims=True)
        self.gram = centred @ centred.T

    @staticmethod
    def coefficients(params: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S, 4) coefficients of F_n in x_R and in y_R for a (3, S) population."""
        gamma, length, tau = params
        a, b = length * np.cos(tau - gamma), length * np.sin(tau - gamma)
        alpha = np.stack([np.ones_like(gamma), np.sin(gamma), a, -b], axis=-1)
        beta = np.stack([np.zeros_like(gamma), np.cos(gamma), b, a], axis=-1)
        return alpha, beta

    def points(self, params: np.ndarray) -> np.ndarray:
        """Computed points P_c^n, (N, 2) or (S, N, 2) [m]."""
        pop, single = _population(params, 3)
        alpha, beta = self.coefficients(pop)
        pts = np.stack([alpha @ self.features, beta @ self.features], axis=-1)
        return pts[0] if single else pts

    def lsq_cost(self, params: np.ndarray) -> float | np.ndarray:
        """Σ_n |P_c^n − P̄_c|² [m²] (see self_calibration_lsq_cost), from the Gram matrix."""
        pop, single = _population(params, 3)
        alpha, beta = self.coefficients(pop)
        g = self.gram
        cost = np.einsum("si,ij,sj->s", alpha, g, alpha) + np.einsum("si,ij,sj->s", beta, g, beta)
        return float(cost[0]) if single else cost

    def paper_cost(self, params: np.ndarray) -> float | np.ndarray:
        """E_sel (eq. 2) [m]."""
        cost = _pairwise_norm_sum(self.points(params))
        return float(cost) if cost.ndim == 0 else cost


class ClassicalCosts:
    """Eq. 3 and its least-squares form with w0 profiled, vectorised over a population.

    Population vectors are (γ, L, τ, ζ); w0 = (u0, v0) is the least-squares offset,
    clipped to [w0_lower, w0_upper].
    """

    def __init__(
        self,
        x: np.ndarray,
        y: np.ndarray,
        theta: np.ndarray,
        u: np.ndarray,
        v: np.ndarray,
        scale: float,
        w0_lower: tuple[float, float] = (-np.inf, -np.inf),
        w0_upper: tuple[float, float] = (np.inf, np.inf),
    ) -> None:
        self.features = _features(x, y, theta)
        self.measured = np.stack([np.asarray(u, float), np.asarray(v, float)])  # (2, N)
        self.n = self.features.shape[1]
        self.inv_scale = 1.0 / float(scale)
        self.feature_mean = self.features.mean(axis=1)
        self.measured_mean = self.measured.mean(axis=1)
        fc = self.features - self.feature_mean[:, None]
        mc = self.measured - self.measured_mean[:, None]
        self.gram = fc @ fc.T
        self.cross = fc @ mc.T  # (4, 2)
        self.square = (mc * mc).sum(axis=1)  # (2,)
        self.w0_lower = np.asarray(w0_lower, dtype=float)
        self.w0_upper = np.asarray(w0_upper, dtype=float)

    def coefficients(self, params4: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(S, 4) coefficients of F_n in u and in v (w0 excluded) for a (4, S) population."""
        gamma, length, tau, zeta = params4
        a, b = length * np.cos(tau - gamma), length * np.sin(tau - gamma)
        c, s = np.cos(zeta), np.sin(zeta)
        k = self.inv_scale
        alpha = k * np.stack([-c, -np.sin(zeta + gamma), -(c * a + s * b), c * b - s * a], -1)
        beta = k * np.stack([-s, np.cos(zeta + gamma), c * b - s * a, c * a + s * b], -1)
        return alpha, beta

    def _offset(self, alpha: np.ndarray, beta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        best = self.measured_mean - np.stack(
            [alpha @ self.feature_mean, beta @ self.feature_mean], -1
        )
        return best, np.clip(best, self.w0_lower, self.w0_upper)

    def offset(self, params4: np.ndarray) -> np.ndarray:
        """w0 = (u0, v0) [px] used for these parameters, (2,) or (S, 2)."""
        pop, single = _population(params4, 4)
        w0 = self._offset(*self.coefficients(pop))[1]
        return w0[0] if single else w0

    def full(self, params4: np.ndarray) -> np.ndarray:
        """(γ, L, τ, ζ, u0, v0) with the offset filled in, (6,) or (6, S)."""
        pop, single = _population(params4, 4)
        w0 = self._offset(*self.coefficients(pop))[1]
        out = np.concatenate([pop, w0.T])
        return out[:, 0] if single else out

    def lsq_cost(self, params4: np.ndarray) -> float | np.ndarray:
        """Σ_n |w_c^n − w_r^n|² [px²] with w0 profiled (and clipped), from the Gram matrix."""
        pop, single = _population(params4, 4)
        alpha, beta = self.coefficients(pop)
        g, h = self.gram, self.cross
        cost = (
            self.square.sum()
            - 2.0 * (alpha @ h[:, 0] + beta @ h[:, 1])
            + np.einsum("si,ij,sj->s", alpha, g, alpha)
            + np.einsum("si,ij,sj->s", beta, g, beta)
        )
        best, used = self._offset(alpha, beta)
        cost = cost + self.n * ((best - used) ** 2).sum(axis=-1)
        return float(cost[0]) if single else cost

    def paper_cost(self, params4: np.ndarray) -> float | np.ndarray:
        """E_cla (eq. 3) [px] with w0 at its (clipped) least-squares value."""
        pop, single = _population(params4, 4)
        alpha, beta = self.coefficients(pop)
        w0 = self._offset(alpha, beta)[1]
        eu = self.measured[0] - alpha @ self.features - w0[:, :1]
        ev = self.measured[1] - beta @ self.features - w0[:, 1:]
        cost = np.sqrt(eu * eu + ev * ev).sum(axis=-1)
        return float(cost[0]) if single else cost

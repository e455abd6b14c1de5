"""The plots of a run's report (matplotlib's Agg backend; no ROS import).

The self-calibration circle in joint space with the fitted model and residuals, the
classical residuals in the image, the ISO 9283 result per test point like the paper's
Figs. 11-12, and the drift history. `RunReport` (``xyt_core.records.report``) has
them as methods; each writes a PNG into the report folder and lists it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import matplotlib

from xyt_core.model.iso9283 import ValidationSummary
from xyt_core.model.paper import IMAGE_HEIGHT_PX, IMAGE_WIDTH_PX
from xyt_core.model.parameters import format_parameter

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from xyt_core.identification.costs import classical_residuals, self_calibration_residuals  # noqa: E402
from xyt_core.model.kinematics import (
    KinematicParameters,
    joints_for_tool_tip,
    tool_tip_position,
)
from xyt_core.records.calibration import Calibration  # noqa: E402

__all__ = ["ReportPlots"]


class ReportPlots:
    """The plot methods of `RunReport`: they write into ``self.path`` and list each file
    with ``self._note_file``."""

    path: Path

    def _note_file(self, name: str) -> None:
        raise NotImplementedError

    # -- plots ----------------------------------------------------------------------------

    def plot_self_calibration(
        self, calibration: Calibration, x: np.ndarray, y: np.ndarray, theta: np.ndarray
    ) -> Path:
        """Joint-space circle of the servoed poses with the fitted model, and the residuals."""
        x, y, theta = (np.asarray(a, dtype=float) for a in (x, y, theta))
        vec = np.array([calibration.gamma, calibration.length, calibration.tau])
        params = KinematicParameters(*vec)
        points = tool_tip_position(x, y, theta, params)
        centre = points.mean(axis=0)
        res = self_calibration_residuals(vec, x, y, theta).reshape(-1, 2)
        dense = np.linspace(theta.min(), theta.max(), 400)
        fx, fy = joints_for_tool_tip(centre, dense, params)

        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5.2), layout="constrained")
        sc = ax1.scatter(x * 1e6, y * 1e6, c=np.degrees(theta), cmap="viridis", s=22, zorder=3)
        ax1.plot(fx * 1e6, fy * 1e6, "r-", lw=1.2, label="fitted model (IK of the fixed point)")
        ax1.set_xlabel("X joint [µm]")
        ax1.set_ylabel("Y joint [µm]")
        ax1.set_aspect("equal", adjustable="datalim")
        ax1.grid(alpha=0.3)
        ax1.legend(loc="upper right", fontsize=9)
        fig.colorbar(sc, ax=ax1, label="Θ [deg]")
        ax1.set_title(
            f"Self-calibration poses (N = {x.size})\n"
            + ", ".join(
                format_parameter(n, getattr(calibration, n), calibration.sigma(n))
                for n in ("gamma", "length", "tau")
            ),
            fontsize=10,
        )
        deg = np.degrees(theta)
        ax2.plot(deg, res[:, 0] * 1e6, "o-", ms=3, lw=0.8, label="x_R − c_x")
        ax2.plot(deg, res[:, 1] * 1e6, "s-", ms=3, lw=0.8, label="y_R − c_y")
        rms = math.sqrt(float(np.mean(np.sum(res**2, axis=1))))
        ax2.axhline(0.0, color="k", lw=0.6)
        ax2.set_xlabel("Θ [deg]")
        ax2.set_ylabel("residual, robot frame [µm]")
        ax2.set_title(f"Computed tool tip − fixed point (RMS {rms * 1e6:.3f} µm)", fontsize=10)
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=9)
        return self._save(fig, "self-calibration.png")

    def plot_classical(
        self,
        calibration: Calibration,
        x: np.ndarray,
        y: np.ndarray,
        theta: np.ndarray,
        u: np.ndarray,
        v: np.ndarray,
    ) -> Path:
        """Classical residuals (measured − model) as a quiver in the image, and per sample."""
        x, y, theta, u, v = (np.asarray(a, dtype=float) for a in (x, y, theta, u, v))
        vec = np.array(
            [
                calibration.gamma,
                calibration.length,
                calibration.tau,
                calibration.zeta,
                calibration.u0,
                calibration.v0,
            ]
        )
        # classical_residuals gives computed − measured; show measured − model.
        d = -classical_residuals(vec, x, y, theta, u, v, calibration.scale).reshape(-1, 2)
        norm = np.hypot(d[:, 0], d[:, 1])
        rms = math.sqrt(float(np.mean(norm**2)))
        fig, (ax1, ax2) = plt.subplots(
            1, 2, figsize=(13, 5.4), layout="constrained", gridspec_kw={"width_ratios": [1.35, 1]}
        )
        exaggeration = 50.0 / max(float(np.percentile(norm, 95)), 1e-6)
        q = ax1.quiver(
            u,
            v,
            d[:, 0],
            d[:, 1],
            norm,
            angles="xy",
            scale_units="xy",
            scale=1.0 / exaggeration,
            cmap="plasma",
            width=0.002,
        )
        ax1.plot(u, v, ".", color="0.6", ms=1.5, zorder=0)
        ax1.set_xlim(0, IMAGE_WIDTH_PX)
        ax1.set_ylim(IMAGE_HEIGHT_PX, 0)  # image rows grow downwards
        ax1.set_aspect("equal")
        ax1.set_xlabel("u [px]")
        ax1.set_ylabel("v [px]")
        ax1.set_title(
            f"Residuals measured − model in the image (arrows ×{exaggeration:.0f})", fontsize=10
        )
        fig.colorbar(q, ax=ax1, label="|residual| [px]", shrink=0.8)
        ax2.plot(d[:, 0], ".", ms=2, label="u residual")
        ax2.plot(d[:, 1], ".", ms=2, label="v residual")
        ax2.axhline(0.0, color="k", lw=0.6)
        ax2.set_xlabel("measurement")
        ax2.set_ylabel("residual [px]")
        ax2.set_title(
            f"N = {x.size}, RMS {rms:.3f} px = {rms * calibration.scale * 1e6:.3f} µm", fontsize=10
        )
        ax2.grid(alpha=0.3)
        ax2.legend(fontsize=9, markerscale=4)
        return self._save(fig, "classical-residuals.png")

    def plot_validation(self, result: ValidationSummary) -> Path:
        """One panel per test point: attained positions, barycentre, AP and RP (Figs. 11-12)."""
        robot = result.frame == "robot"
        factor, unit = (1e6, "µm") if robot else (1.0, "px")
        points = result.iso.points
        n = len(points)
        fig, axes = plt.subplots(1, n, figsize=(3.3 * n, 4.3), layout="constrained", squeeze=False)
        half = 1.15 * max(
            max(p.rp + p.ap for p in points) * factor,
            max(float(np.abs(p.attained - p.commanded).max()) for p in points) * factor,
            1e-9,
        )  # one scale for every panel, so the points compare at a glance
        handles = []
        for i, (ax, p) in enumerate(zip(axes[0], points, strict=True)):
            t = np.asarray(p.commanded) * factor
            att = np.asarray(p.attained, dtype=float) * factor - t
            bary = np.asarray(p.barycentre) * factor - t
            rp = p.rp * factor
            handles = [
                ax.plot(att[:, 0], att[:, 1], "b.", ms=4, label="attained")[0],
                ax.plot(0, 0, "ks", ms=8, mfc="none", mew=1.5, label="commanded")[0],
                ax.plot(*bary, "ro", ms=7, mfc="none", mew=1.5, label="barycentre")[0],
                ax.add_patch(
                    Circle(tuple(bary), rp, fill=False, color="r", lw=1.2, label="RP circle")
                ),
                ax.plot([0, bary[0]], [0, bary[1]], "g-", lw=1.5, label="AP")[0],
            ]
            ax.set_xlim(-half, half)
            ax.set_ylim(-half, half)
            ax.set_aspect("equal")
            if not robot:
                ax.invert_yaxis()  # image rows grow downwards
            ax.grid(alpha=0.3)
            ax.set_title(
                f"P{i + 1} ({t[0]:.0f}, {t[1]:.0f}) {unit}\n"
                f"AP {result.to_m(p.ap) * 1e6:.2f} µm, RP {result.to_m(p.rp) * 1e6:.2f} µm",
                fontsize=9,
            )
            ax.set_xlabel(f"Δ{'x' if robot else 'u'} [{unit}]")
            if i == 0:
                ax.set_ylabel(f"Δ{'y' if robot else 'v'} [{unit}]")
        fig.legend(handles=handles, loc="outside lower center", ncol=5, fontsize=9)
        fig.suptitle(
            f"ISO 9283 pose accuracy and repeatability, {result.model} model "
            f"({result.frame} frame, {points[0].cycles} cycles)",
            fontsize=11,
        )
        return self._save(fig, f"iso9283-{result.model}.png")

    def plot_drift(self, model: Any) -> Path:
        """The drift history: tool offset [µm] and image offset [px] against time (and
        temperature when known), each re-anchor with its 1σ bar."""
        obs = model.observations
        t = np.array([o.t_s - model.t_ref_s for o in obs])
        off = np.array([o.offset for o in obs], dtype=float).reshape(-1, 4)
        sig = np.sqrt(np.array([[o.covariance[i][i] for i in range(4)] for o in obs]))
        sig = sig.reshape(-1, 4)
        fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.8), layout="constrained")
        for i, (name, factor, ax) in enumerate((("d_x", 1e6, ax1), ("d_y", 1e6, ax1),
                                                ("δu0", 1.0, ax2), ("δv0", 1.0, ax2))):  # fmt: skip
            ax.errorbar(t, off[:, i] * factor, sig[:, i] * factor, fmt="o-", ms=4, capsize=3,
                        label=name)  # fmt: skip
        for ax, unit, title in ((ax1, "µm", "tool offset (L, τ)"), (ax2, "px", "image offset")):
            ax.axhline(0.0, color="k", lw=0.8)
            ax.set_xlabel("time since the calibration [s]")
            ax.set_ylabel(f"[{unit}]")
            ax.set_title(title, fontsize=10)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=9)
        temps = [o.temperature_k for o in obs]
        known = all(math.isfinite(v) for v in (*temps, model.temperature_ref_k))
        if temps and known:
            dt = ", ".join(f"{v - model.temperature_ref_k:+.2f}" for v in temps)
            fig.suptitle(f"Drift history (ΔT at each re-anchor: {dt} K)", fontsize=11)
        else:
            fig.suptitle("Drift history", fontsize=11)
        return self._save(fig, "drift-history.png")

    def _save(self, fig: Any, name: str) -> Path:
        path = self.path / name
        fig.savefig(path, dpi=110)
        plt.close(fig)
        self._note_file(name)
        return path

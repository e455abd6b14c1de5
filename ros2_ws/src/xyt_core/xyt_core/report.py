"""Per-run report folder: calibration YAML and URDF, dataset CSV, Markdown summary, PNG plots.

No ROS import. A `RunReport` is created in `<root>/<UTC timestamp>-<name>/`; each
step of a run adds to it (`add_scale`, `add_calibration`, `add_validation`,
`add_dataset`) and `write_summary()` (called after every step, so an interrupted
run still leaves a readable report) writes `summary.md`. Plots use matplotlib's
Agg backend: the self-calibration circle in joint space with the fitted model and
residuals, the classical residuals in the image, the ISO 9283 result per test
point like the paper's Figs. 11-12. Text shows µm and degrees; files keep SI.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402

from xyt_core.calibration_store import Calibration, write_calibration  # noqa: E402
from xyt_core.costs import classical_residuals, self_calibration_residuals  # noqa: E402
from xyt_core.iso9283 import Iso9283Summary  # noqa: E402
from xyt_core.kinematics import (  # noqa: E402
    JointLimits,
    KinematicParameters,
    ScaleFactor,
    joints_for_tool_tip,
    tool_tip_position,
)
from xyt_core.urdf import DRIVER_LIMITS, write_calibration_urdf  # noqa: E402

__all__ = [
    "PAPER_FIGURES",
    "RunReport",
    "ValidationSummary",
    "format_parameter",
    "parameter_table",
]

# The paper's figures, for the tables (Tables II, III; §III-A; Figs. 11, 12).
PAPER_FIGURES: dict[str, dict[str, float]] = {
    "self": {"gamma": -0.0096, "length": 86.9e-6, "tau": 4.310, "AP_um": 3.0, "RP_um": 0.8},
    "classical": {
        "gamma": -0.006,
        "length": 17.027e-6,
        "tau": 2.530,
        "zeta": -0.025,
        "u0": 841.093,
        "v0": 157.548,
        "AP_um": 5.0,
        "RP_um": 0.5,
    },
    "scale": {"scale": 0.9379e-6},
}

# name -> (display label, factor from SI to display, display unit)
_DISPLAY = {
    "gamma": ("γ", math.degrees(1.0), "deg"),
    "length": ("L", 1e6, "µm"),
    "tau": ("τ", math.degrees(1.0), "deg"),
    "scale": ("λ", 1e6, "µm/px"),
    "zeta": ("ζ", math.degrees(1.0), "deg"),
    "u0": ("u0", 1.0, "px"),
    "v0": ("v0", 1.0, "px"),
}


def format_parameter(name: str, value: float, sigma: float | None = None) -> str:
    """'γ = -0.5501 ± 0.0012 deg' style text of one parameter given in SI."""
    label, factor, unit = _DISPLAY[name]
    digits = 4 if unit in ("deg", "µm/px") else 3
    text = f"{label} = {value * factor:.{digits}f}"
    if sigma is not None and math.isfinite(sigma):
        text += f" ± {sigma * factor:.{digits}f}"
    return f"{text} {unit}"


def _fmt(value: float, factor: float, digits: int) -> str:
    return "—" if value is None or not math.isfinite(value) else f"{value * factor:.{digits}f}"


def parameter_table(
    calibration: Calibration,
    truth: dict[str, float] | None = None,
    paper: dict[str, float] | None = None,
) -> list[list[str]]:
    """Rows [parameter, unit, estimate, ±σ, truth, error, error/σ, paper] in display units."""
    rows = []
    names = list(calibration.parameter_names) or [
        n for n, v in calibration.parameters.items() if math.isfinite(v)
    ]
    for name in names:
        label, factor, unit = _DISPLAY[name]
        digits = 5 if unit in ("deg", "µm/px") else 3
        value = getattr(calibration, name)
        sigma = calibration.sigma(name)
        true = (truth or {}).get(name, math.nan)
        error = value - true
        ratio = error / sigma if math.isfinite(sigma) and sigma > 0 else math.nan
        rows.append(
            [
                label,
                unit,
                _fmt(value, factor, digits),
                _fmt(sigma, factor, digits),
                _fmt(true, factor, digits),
                _fmt(error, factor, digits),
                _fmt(ratio, 1.0, 2),
                _fmt((paper or {}).get(name, math.nan), factor, digits),
            ]
        )
    return rows


def _markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


@dataclass(frozen=True)
class ValidationSummary:
    """ISO 9283 result of one model (paper IV-B): `iso9283.iso9283_summary` in the plan's frame.

    frame "robot": positions in m; "image": in px, converted to m with `scale`.
    """

    model: str  # "self" or "classical"
    frame: str  # "robot" or "image"
    iso: Iso9283Summary
    scale: float  # [m/px]
    dataset_path: str = ""
    #: predicted radial σ of the tool tip per test point [m] (``uncertainty.predict_tool_tip``)
    predicted_sigma_m: tuple[float, ...] = ()
    #: how the model was compensated ("" = the plain model), e.g. the extended terms used
    compensated: str = ""
    #: [px] σ of one centroid measurement per image axis (measured at rest or assumed; NaN
    #: unknown): the measured errors have it beyond the predicted σ of the tool tip
    centroid_sigma_px: float = math.nan

    def to_m(self, value: float) -> float:
        """A length in the frame's unit, in metres."""
        return float(value) if self.frame == "robot" else float(value) * self.scale

    @property
    def ap_max_m(self) -> float:
        return self.to_m(self.iso.ap_max)

    @property
    def rp_max_m(self) -> float:
        return self.to_m(self.iso.rp_max)


@dataclass
class _Section:
    title: str
    body: str
    order: int


@dataclass
class RunReport:
    """A report folder for one run; see the module docstring."""

    root: Path
    name: str = "run"
    truth: dict[str, float] | None = None  # simulator truth (SI), when known
    limits: JointLimits | None = None  # joint limits of the URDF (None: urdf.DRIVER_LIMITS)
    path: Path = field(init=False)
    _sections: dict[str, _Section] = field(init=False, default_factory=dict)
    _files: list[str] = field(init=False, default_factory=list)

    def __post_init__(self) -> None:
        stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
        base = Path(self.root) / f"{stamp}-{self.name}"
        path, n = base, 1
        while path.exists():
            path = base.with_name(f"{base.name}-{n}")
            n += 1
        path.mkdir(parents=True)
        self.path = path
        self.created = datetime.now(UTC).isoformat(timespec="seconds")

    # -- contents -----------------------------------------------------------------------

    def add_dataset(self, dataset_path: str | os.PathLike[str], copy: bool = True) -> Path:
        """Copy (or just reference) a dataset CSV written during the run."""
        src = Path(dataset_path)
        if not copy:
            self._note_file(str(src))
            return src
        dst = self.path / src.name
        if src.resolve() != dst.resolve():
            shutil.copy2(src, dst)
        self._note_file(dst.name)
        return dst

    def add_scale(self, result: ScaleFactor, measurements: int, dataset_path: str = "") -> None:
        """Scale factor section (eq. 7)."""
        truth = (self.truth or {}).get("scale", math.nan)
        rows = [
            [
                what,
                _fmt(value, 1e6, 5),
                _fmt(std, 1e6, 5),
                str(n),
                _fmt(truth, 1e6, 5),
                _fmt(PAPER_FIGURES["scale"]["scale"], 1e6, 4),
            ]
            for what, value, std, n in (
                ("both axes", result.scale, result.scale_std, result.n_x + result.n_y),
                ("X increments", result.scale_x, result.scale_x_std, result.n_x),
                ("Y increments", result.scale_y, result.scale_y_std, result.n_y),
            )
        ]
        body = _markdown_table(
            ["λ from", "λ [µm/px]", "spread (1σ of one increment)", "increments", "truth", "paper"],
            rows,
        )
        body += f"\n\n{measurements} corner measurements"
        if dataset_path:
            body += f"; dataset `{Path(dataset_path).name}`"
        self._sections["scale"] = _Section("Scale factor λ (eq. 7)", body, 0)

    def add_calibration(
        self,
        calibration: Calibration,
        x: np.ndarray | None = None,
        y: np.ndarray | None = None,
        theta: np.ndarray | None = None,
        u: np.ndarray | None = None,
        v: np.ndarray | None = None,
    ) -> Path:
        """Write the calibration YAML and URDF, its parameter table and its plot (needs samples)."""
        method = calibration.method
        yaml_path = write_calibration(self.path / f"calibration-{method}.yaml", calibration)
        self._note_file(yaml_path.name)
        urdf_path = self.path / f"calibration-{method}.urdf"
        urdf = write_calibration_urdf(urdf_path, calibration, self.limits or DRIVER_LIMITS)
        self._note_file(urdf_path.name)
        paper = PAPER_FIGURES.get(method, {})
        rows = parameter_table(calibration, self.truth, paper)
        header = ["parameter", "unit", "estimate", "±σ", "truth", "error", "error/σ", "paper"]
        body = _markdown_table(header, rows)
        body += (
            f"\n\n- measurements: {calibration.measurement_count}"
            f"\n- identifiability: {calibration.identifiability or '—'}"
            f"\n- residual RMS: {_fmt(calibration.residual_rms_m, 1e6, 3)} µm"
        )
        if math.isfinite(calibration.residual_rms_px):
            body += f" ({calibration.residual_rms_px:.3f} px)"
        if calibration.dataset_path:
            body += f"\n- dataset: `{calibration.dataset_path}`"
        body += f"\n- URDF: `{urdf_path.name}`" + "".join(
            f"; {note}" for note in urdf.notes if not note.startswith("from the ")
        )
        for key in ("seed", "cost", "sim_s", "duration_s"):
            value = calibration.extra.get(key)
            if isinstance(value, float):
                body += f"\n- {key}: {value:.6g}"
            elif value is not None:
                body += f"\n- {key}: {value}"
        if x is not None and y is not None and theta is not None:
            if method == "self":
                png = self.plot_self_calibration(calibration, x, y, theta)
            elif u is not None and v is not None:
                png = self.plot_classical(calibration, x, y, theta, u, v)
            else:
                png = None
            if png is not None:
                body += f"\n\n![{method} calibration]({png.name})"
        title = {"self": "Self-calibration (II-B)", "classical": "Classical calibration (II-C)"}
        self._sections[method] = _Section(
            title.get(method, method), body, 1 if method == "self" else 2
        )
        return yaml_path

    def add_validation(self, result: ValidationSummary) -> Path:
        """ISO 9283 section and plot of one model."""
        png = self.plot_validation(result)
        paper = PAPER_FIGURES.get(result.model, {})
        unit = "µm" if result.frame == "robot" else "px"
        factor = 1e6 if result.frame == "robot" else 1.0
        rows = []
        for i, p in enumerate(result.iso.points):
            row = [
                f"P{i + 1}",
                f"({p.commanded[0] * factor:.1f}, {p.commanded[1] * factor:.1f}) {unit}",
                str(p.cycles),
                f"{result.to_m(p.ap) * 1e6:.3f}",
                f"{result.to_m(p.ap_x) * 1e6:+.3f}, {result.to_m(p.ap_y) * 1e6:+.3f}",
                f"{result.to_m(p.rp) * 1e6:.3f}",
            ]
            if result.frame == "image":
                row.insert(4, f"{p.ap:.3f}")
                row.append(f"{p.rp:.3f}")
            if result.predicted_sigma_m:
                row.append(_fmt(result.predicted_sigma_m[i], 1e6, 3))
            rows.append(row)
        components = "APx, APy [µm]" if result.frame == "robot" else "APu, APv [µm]"
        header = ["point", "target", "cycles", "AP [µm]", components, "RP [µm]"]
        if result.frame == "image":
            header.insert(4, "AP [px]")
            header.append("RP [px]")
        if result.predicted_sigma_m:
            header.append("predicted σ [µm]")
        body = _markdown_table(header, rows)
        if result.compensated:
            body += f"\n\nCompensated: {result.compensated}."
        if result.predicted_sigma_m:
            body += (
                "\n\nPredicted σ: radial 1σ of the tool tip at each point from the parameter "
                "covariance and the positioning repeatability (not the centroid noise)."
            )
        if math.isfinite(result.centroid_sigma_px):
            body += (
                f" A measured position adds the centroid's noise: {result.centroid_sigma_px:.4f} "
                f"px per image axis, {result.centroid_sigma_px * result.scale * 1e9:.1f} nm."
            )
        body += (
            f"\n\nLargest over the points: **AP = {result.ap_max_m * 1e6:.3f} µm, "
            f"RP = {result.rp_max_m * 1e6:.3f} µm** "
            f"(paper: AP ≈ {paper.get('AP_um', math.nan):g} µm, "
            f"RP ≈ {paper.get('RP_um', math.nan):g} µm)."
        )
        body += f"\n\n![ISO 9283 {result.model}]({png.name})"
        order = 3 if result.model == "self" else 4
        self._sections[f"validate-{result.model}"] = _Section(
            f"ISO 9283 validation of the {result.model} model ({result.frame} frame)", body, order
        )
        return png

    def add_extended_model(self, model: Any, reason: str = "") -> None:
        """Which extended terms were kept and why (``extended_model.TermReport``), with values;
        model None: why none was identified (`reason`)."""
        title = "Extended error model (issue 11)"
        if model is None:
            self._sections["extended"] = _Section(title, reason or "not identified", 2)
            return
        rows = []
        for r in model.reports:
            values = ""
            if r.kept:
                v, sd = model.term(r.name)
                values = ", ".join(f"{a:.4g} ± {b:.2g}" for a, b in zip(v, sd, strict=True))
            rows.append(["kept" if r.kept else "dropped", r.name, values, r.reason])
        body = _markdown_table(["verdict", "term", "values ± σ (SI)", "why"], rows)
        sel = model.selection
        body += (
            f"\n\nModel {model.version}; selection by held-out cross-validation "
            f"({sel.get('folds', '?')}, z ≥ {sel.get('z_min', math.nan):g}) and BIC: held-out "
            f"RMS {_fmt(sel.get('cv_rms_plain_px', math.nan), 1.0, 4)} px (plain) -> "
            f"{_fmt(sel.get('cv_rms_px', math.nan), 1.0, 4)} px; residual RMS "
            f"{_fmt(model.residual_rms_px, 1.0, 4)} px."
        )
        lut = sel.get("lut")
        if isinstance(lut, dict):
            body += (
                f" Residual look-up table ({lut.get('space')}): "
                f"{'kept' if lut.get('kept') else 'dropped'} (held-out "
                f"{_fmt(lut.get('cv_rms_without_px', math.nan), 1.0, 4)} -> "
                f"{_fmt(lut.get('cv_rms_px', math.nan), 1.0, 4)} px)."
            )
        self._sections["extended"] = _Section(title, body, 2)

    def add_note(self, key: str, title: str, text: str, order: int = 9) -> None:
        """A free section (e.g. the robot frame location, or why a step failed)."""
        self._sections[key] = _Section(title, text, order)

    def add_drift(self, model: Any, result: Any = None, bench_s: float = math.nan) -> None:
        """Drift section: this re-anchor (`drift.ReanchorResult`) and the drift history of
        the calibration (`drift.DriftModel`), with its plot (drift-history.png)."""
        lines = []
        if result is not None:
            lines.append(
                f"Re-anchor from {result.n_poses} poses in {bench_s:.1f} s: tool tip shift "
                f"{result.tip_shift_m * 1e6:.3f} ± {result.tip_shift_sigma_m * 1e6:.3f} µm; "
                f"tool offset {result.tool_drift_m * 1e6:.3f} ± "
                f"{result.tool_drift_sigma_m * 1e6:.3f} µm (ΔL {result.delta_length_m * 1e6:+.3f} "
                f"µm, Δτ {math.degrees(result.delta_tau_rad) * 1e3:+.3f} mdeg); image offset "
                f"{result.image_drift_px:.3f} ± {result.image_drift_sigma_px:.3f} px; residual "
                f"RMS {result.residual_rms_px:.3f} px."
            )
        rows = []
        for k, o in enumerate(model.observations):
            sig = [math.sqrt(max(o.covariance[i][i], 0.0)) for i in range(4)]
            rows.append([
                str(k + 1), f"{o.t_s - model.t_ref_s:.1f}",
                "–" if math.isnan(o.temperature_k) else f"{o.temperature_k - 273.15:.3f}",
                f"{o.offset[0] * 1e6:+.3f} ± {sig[0] * 1e6:.3f}",
                f"{o.offset[1] * 1e6:+.3f} ± {sig[1] * 1e6:.3f}",
                f"{o.offset[2]:+.3f} ± {sig[2]:.3f}", f"{o.offset[3]:+.3f} ± {sig[3]:.3f}",
                o.source,
            ])  # fmt: skip
        if rows:
            lines.append(
                _markdown_table(
                    [
                        "#",
                        "t − t_cal [s]",
                        "T [°C]",
                        "d_x [µm]",
                        "d_y [µm]",
                        "δu0 [px]",
                        "δv0 [px]",
                        "source",
                    ],
                    rows,
                )  # fmt: skip
            )
            lines.append(f"Model regressors: {', '.join(model.to_dict()['regressors'])}.")
            self.plot_drift(model)
        else:
            lines.append("Not applied: the calibration's drift history is unchanged (empty).")
        body = "\n\n".join(lines)
        self._sections["drift"] = _Section("Drift and re-anchoring (issue 11)", body, 4)

    def write_summary(self) -> Path:
        """Write summary.md with every section added so far; returns its path."""
        parts = [f"# xyt calibration report: {self.name}", "", f"Created {self.created} (UTC)."]
        if self.truth:
            parts.append("Truth columns are the simulator's parameters.")
        for section in sorted(self._sections.values(), key=lambda s: s.order):
            parts += ["", f"## {section.title}", "", section.body]
        if self._files:
            parts += ["", "## Files", ""] + [f"- `{f}`" for f in self._files]
        path = self.path / "summary.md"
        tmp = path.with_suffix(".md.tmp")
        tmp.write_text("\n".join(parts) + "\n", encoding="utf-8")
        os.replace(tmp, path)
        return path

    def _note_file(self, name: str) -> None:
        if name not in self._files:
            self._files.append(name)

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
        ax1.set_xlim(0, 1024)
        ax1.set_ylim(768, 0)  # image rows grow downwards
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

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

from xyt_core.model.iso9283 import ValidationSummary
from xyt_core.model.paper import PAPER_FIGURES
from xyt_core.model.parameters import display_of
from xyt_core.records.report_plots import ReportPlots

matplotlib.use("Agg")
import numpy as np  # noqa: E402

from xyt_core.model.kinematics import (
    JointLimits,
    ScaleFactor,
)
from xyt_core.model.urdf import DRIVER_LIMITS, write_calibration_urdf  # noqa: E402
from xyt_core.records.calibration import Calibration, write_calibration  # noqa: E402

__all__ = [
    "RunReport",
    "parameter_table",
]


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
        label, factor, unit = display_of(name)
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


@dataclass
class _Section:
    title: str
    body: str
    order: int


@dataclass
class RunReport(ReportPlots):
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
        title = "Extended error model"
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

    def add_commission(
        self, names: Any, steps: dict[str, Any], verdict: Any, record_path: str = ""
    ) -> None:
        """A commissioning's summary page: each step (``commissioning.StepRecord``) with its
        bench seconds and a link to its own report, then the verdict
        (``commissioning.Verdict``): the active model, its AP and RP beside the paper's, and
        its predicted σ per test point against the measured one."""
        rows, total = [], 0.0
        for name in names:
            s = steps[name]
            link = "—"
            if s.report_path:
                target = Path(s.report_path) / "summary.md"
                link = f"[{Path(s.report_path).name}]({os.path.relpath(target, self.path)})"
            if math.isfinite(s.bench_s):
                total += s.bench_s
            rows.append([name, s.status, _fmt(s.bench_s, 1.0, 1), _fmt(s.predicted_bench_s, 1.0, 1),
                         str(s.resumed or ""), link])  # fmt: skip
        rows.append(["total", "", f"{total:.1f}", "", "", ""])
        body = _markdown_table(
            ["step", "status", "bench s", "predicted bench s", "resumed", "report"], rows
        )
        if record_path:
            body += f"\n\nRecord (resume with it): `{record_path}`."
        self._sections["steps"] = _Section("Commissioning steps", body, 0)
        paper = PAPER_FIGURES.get(verdict.model, {})
        lines = [
            f"**Active: the {verdict.model} model**, AP = {verdict.ap_m * 1e6:.3f} µm, RP = "
            f"{verdict.rp_m * 1e6:.3f} µm (paper: AP ≈ {paper.get('AP_um', math.nan):g} µm, "
            f"RP ≈ {paper.get('RP_um', math.nan):g} µm); {verdict.other}.",
        ]
        pred, meas = verdict.predicted_sigma_m, verdict.measured_sigma_m
        if meas:
            point_rows = [
                [f"P{i + 1}", _fmt(pred[i] if i < len(pred) else math.nan, 1e6, 3),
                 _fmt(m, 1e6, 3)]
                for i, m in enumerate(meas)
            ]  # fmt: skip
            lines.append(
                _markdown_table(["point", "predicted σ [µm]", "measured σ [µm]"], point_rows)
            )
            lines.append(
                "Measured σ: the radial RMS error of the attained positions about the target "
                "(it includes the centroid's noise); predicted σ: the tool tip's radial 1σ "
                "from the parameter covariance and the repeatability."
            )
        self._sections["verdict"] = _Section("Verdict", "\n\n".join(lines), 10)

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
        self._sections["drift"] = _Section("Drift and re-anchoring", body, 4)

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

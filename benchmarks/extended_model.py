"""Benchmark: extended error model, predicted uncertainty and re-anchoring.

For budget seeds 1-3 of the simulated bench's `bench` budget (xyt_sim truth; a warm
bench), a classical sequence for the extended model (12 Θ × 25 points,
``extended_model.classical_extended_trajectory``), λ from eq. 7 on its increments, the
plain identification and the extended model selected by held-out CV. Held-out validation:
9 image targets × 6 Θ no calibration used, 30 cycles each (ISO 9283), AP/RP in µm.
predicted_over_measured: mean predicted σ (parameters + repeatability + centroid noise,
radial) over the measured RMS error at the test points. Drift: calibrate at ΔT = 0,
measure after +1 K (the budget's thermal terms), re-anchor with the designed poses
(``drift.design_reanchor``: σ ≤ 0.1 µm), validate again. λ: how much λ's own σ grows
σ of L, u0, v0 (``uncertainty.classical_covariance_with_scale``).

Human lines first; the last line is one JSON object.

    python benchmarks/extended_model.py [--quick]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from xyt_core.design.bench_time import BenchTiming
from xyt_core.identification.extended_fit import ClassicalData
from xyt_core.identification.extended_model import classical_extended_trajectory
from xyt_core.identification.extended_selection import select_model
from xyt_core.identification.solver import identify_classical
from xyt_core.model.kinematics import joints_for_image_point
from xyt_core.model.uncertainty import (
    Repeatability,
    classical_covariance_with_scale,
    extended_image_covariance,
    image_point_covariance,
    radial_sigma,
    scale_sigma,
)
from xyt_core.protocol.drift import design_reanchor, estimate_reanchor
from xyt_core.protocol.session import SessionSettings
from xyt_sim.budget import load_budget
from xyt_sim.errors import realise
from xyt_testing.sim_bench import (
    CENTROID_SIGMA_PX,
    SimBench,
    bench,
    scale_from_moves,
    validate,
    validation_targets,
)

COLD = {"thermal.warmup_k": 0.0, "thermal.room_amplitude_k": 0.0}
WARM = {"thermal.warmup_k": 1.0, "thermal.room_amplitude_k": 0.0}


def _calibrate(sim):
    x, y, th = classical_extended_trajectory()
    xr, yr, tr, u, v = sim.measure(x, y, th)
    sf = scale_from_moves(sim, xr, yr, tr, u, v)
    plain = identify_classical(xr, yr, tr, u, v, sf.scale)
    model = select_model(ClassicalData(xr, yr, tr, u, v, sf.scale), plain.values)
    return (xr, yr, tr), sf, plain, model, BenchTiming().sequence_s(x, y, th)


def _ratio(sim, cov_fn, joints_fn, targets, thetas, lam):
    summary, err = validate(sim, joints_fn, targets, thetas, lam)
    x, y = joints_fn(targets, thetas)
    cov = cov_fn(np.atleast_1d(x), np.atleast_1d(y), thetas)
    cov = cov + CENTROID_SIGMA_PX**2 * np.eye(2)
    predicted = float(radial_sigma(cov).mean()) * lam
    measured = float(np.sqrt((err**2).sum(-1).mean()))
    return summary, predicted / measured


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="budget seed 1 only, 2 x 2 image targets at 2 Θ"
    )
    args = parser.parse_args(argv)
    out: dict = {"budget": "bench", "seeds": {}, "quick": args.quick}
    if args.quick:
        targets, thetas = validation_targets(n_side=2, thetas_deg=(15, 195))
    else:
        targets, thetas = validation_targets()
    rep = Repeatability.from_settings(SessionSettings())
    for seed in (1,) if args.quick else (1, 2, 3):
        t0 = time.perf_counter()
        sim = bench(seed)
        (xr, yr, tr), sf, plain, model, seq_s = _calibrate(sim)
        lam = sf.scale
        sp, ratio_p = _ratio(
            sim,
            lambda x, y, t, p=plain: image_point_covariance(
                x, y, t, p.parameters, p.camera, p.covariance, rep
            ),
            lambda w, t, p=plain: joints_for_image_point(w, t, p.parameters, p.camera),
            targets,
            thetas,
            lam,
        )
        se, ratio_e = _ratio(
            sim,
            lambda x, y, t, m=model: extended_image_covariance(m, x, y, t, rep),
            model.joints_for_image_point,
            targets,
            thetas,
            lam,
        )
        s_lam = scale_sigma(sf)
        full = classical_covariance_with_scale(
            plain.values, plain.covariance, xr, yr, tr, lam, s_lam
        )
        growth = np.sqrt(np.diag(full)[:6]) / plain.std_dev

        # drift: calibrate at dT = 0, +1 K, re-anchor
        before = bench(seed, COLD)
        after = SimBench(realise(load_budget("bench", overrides=WARM), seed), seed=7)
        _, sf_d, _, m_d, _ = _calibrate(before)
        s_after, _ = validate(after, m_d.joints_for_image_point, targets, thetas, sf_d.scale)
        base = dict(zip(("gamma", "length", "tau", "zeta", "u0", "v0"), m_d.base, strict=True))
        base["scale"] = sf_d.scale
        design = design_reanchor(base)
        tgt = np.tile(np.asarray(design.target_px), (design.theta.size, 1))
        xq, yq = m_d.joints_for_image_point(tgt, design.theta)
        xa, ya, ta, ua, va = after.measure(xq, yq, design.theta)
        ra = estimate_reanchor(xa, ya, ta, ua, va, base, predicted_px=m_d.image_point(xa, ya, ta))
        new = m_d.with_base(**{k: ra.parameters[k] for k in ("length", "tau", "u0", "v0")})
        s_re, _ = validate(after, new.joints_for_image_point, targets, thetas, sf_d.scale)

        kept = list(model.terms) + (["lut"] if model.lut is not None else [])
        row = {
            "plain": {"AP_um": sp.ap_max * 1e6, "RP_um": sp.rp_max * 1e6},
            "compensated": {"AP_um": se.ap_max * 1e6, "RP_um": se.rp_max * 1e6},
            "improvement": sp.ap_max / se.ap_max,
            "kept_terms": kept,
            "dropped": {r.name: r.reason for r in model.reports if not r.kept},
            "predicted_over_measured": {"plain": ratio_p, "extended": ratio_e},
            "calibration_bench_s": seq_s,
            "lambda_sigma_rel": s_lam / lam,
            "sigma_growth_with_lambda": {
                "length": float(growth[1]),
                "u0": float(growth[4]),
                "v0": float(growth[5]),
            },
            "drift": {
                "after_K": 1.0,
                "plain_AP_um": s_after.ap_max * 1e6,
                "reanchored_AP_um": s_re.ap_max * 1e6,
                "reanchor_bench_s": design.bench_s,
                "reanchor_poses": int(design.theta.size),
                "reanchor_sigma_um": design.sigma_m * 1e6,
                "tool_drift_um": ra.tool_drift_m * 1e6,
                "tool_drift_sigma_um": ra.tool_drift_sigma_m * 1e6,
                "image_drift_px": ra.image_drift_px,
            },
            "seconds": time.perf_counter() - t0,
        }
        out["seeds"][str(seed)] = row
        print(
            f"seed {seed}: AP plain {row['plain']['AP_um']:.3f} um -> extended "
            f"{row['compensated']['AP_um']:.3f} um ({row['improvement']:.1f}x), RP "
            f"{row['plain']['RP_um']:.3f} / {row['compensated']['RP_um']:.3f} um; kept {kept}; "
            f"predicted/measured plain {ratio_p:.2f}, extended {ratio_e:.2f}"
        )
        print(
            f"  lambda sigma {s_lam / lam * 1e6:.1f} ppm grows sigma of L x{growth[1]:.3f}, "
            f"u0 x{growth[4]:.3f}, v0 x{growth[5]:.3f}; calibration sequence {seq_s:.0f} bench s"
        )
        d = row["drift"]
        print(
            f"  +1 K: AP {d['plain_AP_um']:.3f} um -> re-anchored {d['reanchored_AP_um']:.3f} um "
            f"with {d['reanchor_poses']} poses, {d['reanchor_bench_s']:.1f} bench s (sigma "
            f"{d['reanchor_sigma_um']:.3f} um); tool drift {d['tool_drift_um']:.3f} +- "
            f"{d['tool_drift_sigma_um']:.3f} um, image drift {d['image_drift_px']:.3f} px"
        )
    rows = out["seeds"].values()
    out["targets_met"] = {
        "compensated_AP_le_0.5um": all(r["compensated"]["AP_um"] <= 0.5 for r in rows),
        "predicted_over_measured_0.7_1.5": all(
            0.7 <= r["predicted_over_measured"]["extended"] <= 1.5 for r in rows
        ),
        "reanchor_le_20s_AP_le_0.5um": all(
            r["drift"]["reanchor_bench_s"] <= 20 and r["drift"]["reanchored_AP_um"] <= 0.5
            for r in rows
        ),
        "improvement_ge_4x": all(r["improvement"] >= 4 for r in rows),
    }
    print(
        json.dumps(
            out, default=lambda v: None if isinstance(v, float) and not math.isfinite(v) else v
        )
    )


if __name__ == "__main__":
    main()

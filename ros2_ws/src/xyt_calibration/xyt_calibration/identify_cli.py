"""``calibrate identify`` (also ``identify``): offline identification, without ROS.

    identify --method self|classical --dataset FILE [--scale M_PER_PX] [--seed N]
             [--cost polished|paper] [--error-model plain|extended] [--json]
    identify --bag BAG [--method self|classical] [--seed N] [...]

The one command-line home of offline identification: from a dataset CSV, or from a
session bag (``--bag``: the recorded measurements, `xyt_bags.bag_dataset.reidentify_from_bag`;
the method, seed and λ default to the recorded ones, so the same seed reproduces the
live result).

Prints a table for people (µm, degrees, ± one standard deviation, identifiability
verdict) or, with --json, one JSON object in SI units (see
IdentificationResult.to_dict). Rows are those of the dataset's sequence named like
the method when the file holds several sequences; classical calibration uses the
rows with a measured centroid (``dataset.rows_for_method``). The dataset is the
format xyt writes or a bench export naming ``x_m, y_m, theta_rad[, u_px, v_px]``
(see ``dataset``). λ comes from --scale or the dataset's ``scale_m_per_px``
(required for classical). With ``--error-model extended`` (classical only) the extended
error model is selected on the same measurements as the calibration node does
(``extended_model.select_for_classical``): the table lists each candidate term, kept or
dropped and why; the JSON carries it as ``extended_model`` (or ``extended_model_note``
when none could be identified). Errors: one line on stderr of at most 200 characters,
exit 2. Only ``--bag`` imports ``xyt_bags`` (rosbags): a CSV needs nothing but xyt_core.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any, NoReturn

from xyt_core.identification.extended_model import ExtendedModel
from xyt_core.identification.extended_selection import select_for_classical
from xyt_core.identification.result import IdentificationResult
from xyt_core.identification.solver import identify_classical, identify_self_calibration
from xyt_core.model.parameters import PARAMETER_UNITS, display_of
from xyt_core.protocol.servo import servoed_joints
from xyt_core.records.dataset import DatasetError, read_dataset, rows_for_method
from xyt_core.records.text import bounded

PROG = "identify"


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:
        raise _UsageError(message)


def _parser(prog: str = PROG) -> argparse.ArgumentParser:
    p = _Parser(
        prog=prog,
        description="Identify XYTheta calibration parameters offline from a dataset CSV or a "
        "session bag.",
    )
    p.add_argument(
        "--method", choices=("self", "classical"),
        help="required with --dataset; --bag: default the recorded calibration's method",
    )  # fmt: skip
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--dataset", metavar="FILE", help="dataset CSV")
    source.add_argument("--bag", metavar="BAG", help="session bag (folder, .mcap or .db3)")
    p.add_argument(
        "--scale", type=float, metavar="M_PER_PX",
        help="lambda [m/px] (default: the dataset's; --bag: the recorded one)",
    )  # fmt: skip
    p.add_argument(
        "--seed", type=int, default=None,
        help="differential evolution seed (default 0; --bag: the recorded one)",
    )  # fmt: skip
    p.add_argument("--cost", choices=("polished", "paper"), default="polished")
    p.add_argument(
        "--error-model", choices=("plain", "extended"), default="plain",
        help="classical only: also select the extended error model (default plain)",
    )  # fmt: skip
    p.add_argument("--json", action="store_true", help="print one JSON object (SI units)")
    return p


def _row(name: str, value: float, std: float) -> str:
    """One parameter's table row: display value ± σ (units from ``model.parameters``), SI."""
    symbol, factor, unit = display_of(name)
    digits = _DIGITS.get(unit, 4)
    shown = f"{value * factor:12.{digits}f} {unit:<3}"
    sd = f"{std * factor:.2g} {unit}" if math.isfinite(std) else "undetermined"
    si = "" if PARAMETER_UNITS[name] == unit else f"{value:+.6e} {PARAMETER_UNITS[name]}"
    return f"  {symbol:<9} {shown}  +/- {sd:<12} {si}".rstrip()


#: decimals shown per display unit (deg: 1e-5 deg is about 0.2 µrad)
_DIGITS = {"deg": 5, "µm": 4, "µm/px": 5, "px": 3}


def _table(result: IdentificationResult, path: str, scale: float | None) -> str:
    rows = []
    title = (
        "self-calibration (eq. 2)" if result.method == "self" else "classical calibration (eq. 3)"
    )
    rows.append(
        f"{title} of {path}: {result.n_measurements} measurements, cost {result.cost_form}, "
        f"seed {result.seed}"
    )
    rows.append(f"  {'parameter':<9} {'value':>16}   {'std dev':<12} SI")
    for name, value, std in zip(result.names, result.values, result.std_dev, strict=True):
        rows.append(_row(name, float(value), float(std)))
    if result.camera is not None:
        symbol, factor, unit = display_of("scale")
        rows.append(f"  {symbol:<9} {float(result.camera.scale) * factor:12.5f} {unit} (given)")
    if result.fixed_point_m is not None:
        fx, fy = result.fixed_point_m
        rows.append(f"  fixed point (robot frame): ({fx * 1e6:.3f}, {fy * 1e6:.3f}) µm")
    if result.method == "self":
        rows.append(f"  residual RMS: {result.residual_rms_m * 1e6:.4f} µm")
        if scale:
            rows.append(f"               ({result.residual_rms_m / scale:.4f} px at lambda)")
        rows.append(f"  cost (eq. 2): {result.cost * 1e6:.6g} µm")
    else:
        rows.append(
            f"  residual RMS: {result.residual_rms_px:.4f} px"
            f" = {result.residual_rms_m * 1e6:.4f} µm"
        )
        rows.append(f"  cost (eq. 3): {result.cost:.6g} px")
    rows.append(
        f"  DE generations: {result.de_generations}, {result.seconds:.3f} s, "
        f"condition number {result.condition_number:.3g}"
    )
    verdict = "ok" if result.identifiable else "WARNING: " + result.identifiability
    rows.append(f"  identifiability: {verdict}")
    return "\n".join(rows)


def _extended_table(model: ExtendedModel | None, note: str) -> str:
    """The extended model's terms for people: kept (values ± σ, SI) or dropped, and why."""
    if model is None:
        return f"extended error model: {note}"
    rows = [f"extended error model {model.version}: terms kept {list(model.terms) or 'none'}"]
    for r in model.reports:
        values = ""
        if r.kept:
            v, sd = model.term(r.name)
            values = " " + ", ".join(f"{a:+.4g} +/- {b:.2g}" for a, b in zip(v, sd, strict=True))
        rows.append(f"  {'kept' if r.kept else 'dropped':<8} {r.name:<14}{values}  ({r.reason})")
    sel = model.selection
    rows.append(
        f"  held-out RMS {sel.get('cv_rms_plain_px', math.nan):.4f} px (plain) -> "
        f"{sel.get('cv_rms_px', math.nan):.4f} px; residual RMS {model.residual_rms_px:.4f} px"
    )
    return "\n".join(rows)


def _from_dataset(args: argparse.Namespace, notes: list[str]) -> tuple[Any, Any, float | None]:
    """(identification, rows identified, λ) of --dataset."""
    if args.method is None:
        raise _UsageError("--dataset needs --method self|classical")
    data = read_dataset(args.dataset)
    data, more = rows_for_method(data, args.method)
    notes += more
    scale = args.scale if args.scale is not None else data.scale_m_per_px
    seed = 0 if args.seed is None else args.seed
    if args.method == "self":
        x, y, how = servoed_joints(data.x, data.y, data.u, data.v, data.metadata)
        if not how.startswith("none"):
            notes.append(how)
        return identify_self_calibration(x, y, data.theta, seed=seed, cost=args.cost), data, scale
    if scale is None:
        raise DatasetError(
            f"{args.dataset}: no scale_m_per_px in the dataset; give --scale M_PER_PX"
        )
    result = identify_classical(
        data.x, data.y, data.theta, data.u, data.v, scale, seed=seed, cost=args.cost
    )
    return result, data, scale


def _from_bag(args: argparse.Namespace, notes: list[str]) -> tuple[Any, Any, float | None]:
    """(identification, rows identified, λ) of --bag: the session's measurements of the
    method, with the recorded method, seed and λ unless given."""
    from xyt_bags.bag_dataset import read_session, reidentify_from_bag
    from xyt_bags.bag_format import BagError

    try:
        session = read_session(args.bag)
        if session.recovery is not None:  # a killed session's bag, read up to its damage
            notes.append(f"recovered bag: {bounded(session.recovery.summary(), 120)}")
        result = reidentify_from_bag(
            args.bag, args.seed, method=args.method, scale=args.scale, session=session,
            cost=args.cost,
        )  # fmt: skip
        data, _ = rows_for_method(session.dataset, result.method)  # the rows it identified
    except BagError as exc:
        raise DatasetError(str(exc)) from exc
    scale = float(result.camera.scale) if result.camera is not None else args.scale
    return result, data, scale if scale is not None else session.dataset.scale_m_per_px


def main(argv: list[str] | None = None, prog: str = PROG) -> int:
    """Entry point of ``identify`` (``calibrate identify``: `prog`); returns the exit status
    (0 ok, 2 error)."""
    notes: list[str] = []
    try:
        args = _parser(prog).parse_args(argv)
        if args.error_model == "extended" and args.method == "self":
            raise _UsageError(
                "--error-model extended needs --method classical (the self model's one "
                "image point cannot identify the extended terms)"
            )
        if args.scale is not None and not (math.isfinite(args.scale) and args.scale > 0):
            raise DatasetError(f"--scale must be finite and > 0 m/px, got {args.scale}")
        if args.bag is not None:
            result, data, scale = _from_bag(args, notes)
        else:
            result, data, scale = _from_dataset(args, notes)
        if args.error_model == "extended" and result.method != "classical":
            raise _UsageError(
                "--error-model extended needs a classical identification (the bag's is "
                f"{result.method!r}: give --method classical)"
            )
        extended: tuple[ExtendedModel | None, str] | None = None
        if args.error_model == "extended":
            extended = select_for_classical(
                data.x, data.y, data.theta, data.u, data.v, scale, result.values
            )
    except _UsageError as exc:
        print(f"{prog}: error: {exc} (see {prog} --help)", file=sys.stderr)
        return 2
    except (OSError, ValueError) as exc:
        print(f"{prog}: error: {bounded(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except SystemExit as exc:  # --help
        return exc.code if isinstance(exc.code, int) else 0
    for note in notes:
        print(f"{prog}: note: {note}", file=sys.stderr)
    source = args.bag if args.bag is not None else args.dataset
    if args.json:
        out = result.to_dict()
        out["bag" if args.bag is not None else "dataset"] = str(source)
        if extended is not None:
            model, note = extended
            out["extended_model" if model is not None else "extended_model_note"] = (
                model.to_dict() if model is not None else note
            )
        print(json.dumps(out, allow_nan=False))
    else:
        print(_table(result, str(source), scale))
        if extended is not None:
            print(_extended_table(*extended))
    return 0


if __name__ == "__main__":
    sys.exit(main())

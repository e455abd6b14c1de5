"""Monte Carlo benchmark of the identification against the Cramér–Rao bound.

Truth: the paper's identified parameters (Table II for self-calibration; Table III
and PAPER_CAMERA for classical calibration), paper-like noise (synthetic.PAPER_NOISE:
50 nm encoders, 5 µrad Θ, 0.1 px centroids, 0.5 px servo tolerance), the paper's
designs (72 poses at 5°; 1081 measurements on five squares). For each trial a new
dataset is drawn and identified; per parameter the RMSE of the estimates is divided
by the Cramér–Rao standard deviation (Fisher information of the true model at the
true parameters with the known noise, linearised errors-in-variables; see
synthetic.self_calibration_crb / classical_crb). A trial is a failure when any
parameter is off by more than 5 CRB standard deviations. Times are per
identification, one thread.

With n trials the ratio itself has a sampling spread of about 1/sqrt(2n)
(0.07 at n = 100), shown as ± in the table: the default of 500 trials is what
resolves "within 1.1× the bound".

    python benchmarks/identification.py [--trials N] [--seed S] [--quick]
    python benchmarks/identification.py --size N [--cost polished|paper]

--quick: 3 trials per method (the same code paths; the ratios then mean nothing).

Prints tables, then as its last line one JSON object:
{"self": {"paper_cost": {...}, "polished": {...}}, "classical": {...}}, each with
rmse_over_crb (per parameter), failures, median_s and trials.

With --size, identifies one synthetic dataset of N measurements per method (self:
N poses at the fixed point, Θ spread over the circle; classical: N measurements on
the paper's five squares), each in a fresh subprocess, and prints per method one line
``identify_<N/1000>k: {"method": ..., "s": ..., "peak_mb": ..., "base_mb": ...}`` and last
one JSON object ``{"size": {method: that object}}``:
s is the identification's wall time, peak_mb the subprocess's peak resident memory
(getrusage ru_maxrss: interpreter, imports and data included), base_mb its peak
just before the identification (data generated). Targets at N = 100 000 (a long bench session
identified on a laptop): s <= 10, peak_mb <= 1024.
"""

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # one core, as the speed target says

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
from xyt_core.identification.solver import identify_classical, identify_self_calibration  # noqa: E402
from xyt_core.model.paper import PAPER_CAMERA, PAPER_CLASSICAL_KINEMATICS, PAPER_SELF_CALIBRATION  # noqa: E402
from xyt_core.protocol.synthetic import PAPER_NOISE, classical_dataset, self_calibration_dataset  # noqa: E402

FAILURE_SIGMAS = 5.0
UNIT = {
    "gamma": (1e3, "mrad"),
    "length": (1e9, "nm"),
    "tau": (1e3, "mrad"),
    "zeta": (1e3, "mrad"),
    "u0": (1.0, "px"),
    "v0": (1.0, "px"),
}


def wrapped_error(values, truth, names):
    e = np.asarray(values, dtype=float) - truth
    for k, name in enumerate(names):
        if name in ("tau", "zeta"):
            e[k] = (e[k] + math.pi) % (2 * math.pi) - math.pi
    return e


def run(method, cost, trials, seed):
    if method == "self":
        p = PAPER_SELF_CALIBRATION
        truth = np.array([p.gamma, p.length, p.tau])
    else:
        p, c = PAPER_CLASSICAL_KINEMATICS, PAPER_CAMERA
        truth = np.array([p.gamma, p.length, p.tau, c.zeta, c.u0, c.v0])
    errors, crbs, reported, seconds = [], [], [], []
    names = None
    for trial in range(trials):
        rng = np.random.default_rng([seed, trial])
        if method == "self":
            d = self_calibration_dataset(
                PAPER_SELF_CALIBRATION, PAPER_CAMERA, PAPER_NOISE, seed=rng
            )
            t0 = time.perf_counter()
            r = identify_self_calibration(d.x, d.y, d.theta, seed=trial, cost=cost)
        else:
            d = classical_dataset(PAPER_CLASSICAL_KINEMATICS, PAPER_CAMERA, PAPER_NOISE, seed=rng)
            t0 = time.perf_counter()
            r = identify_classical(d.x, d.y, d.theta, d.u, d.v, d.camera.scale, seed=trial,
                                   cost=cost)  # fmt: skip
        seconds.append(time.perf_counter() - t0)
        names = r.names
        errors.append(wrapped_error(r.values, truth, names))
        crbs.append(np.sqrt(np.diag(d.crb_covariance())))
        reported.append(r.std_dev)
    errors, crbs, reported = np.array(errors), np.array(crbs), np.array(reported)
    z = errors / crbs
    rmse_over_crb = np.sqrt(np.mean(z**2, axis=0))
    failures = int(np.sum(np.any(np.abs(z) > FAILURE_SIGMAS, axis=1)))
    return {
        "names": names,
        "truth": truth,
        "rmse": np.sqrt(np.mean(errors**2, axis=0)),
        "crb": crbs.mean(axis=0),
        "bias_over_crb": z.mean(axis=0),
        "rmse_over_crb": rmse_over_crb,
        "reported_over_crb": (reported / crbs).mean(axis=0),
        "failures": failures,
        "median_s": float(np.median(seconds)),
        "max_s": float(np.max(seconds)),
        "trials": trials,
    }


def table(title, res):
    n = res["trials"]
    spread = 1.0 / math.sqrt(2 * n)
    lines = [
        f"{title}: {n} trials, failures (> {FAILURE_SIGMAS:g} sigma) {res['failures']}, "
        f"median {res['median_s'] * 1e3:.1f} ms, max {res['max_s'] * 1e3:.1f} ms",
        f"  {'param':<7}{'truth':>12} {'unit':<5}{'RMSE':>11}{'CRB sd':>11}"
        f"{'RMSE/CRB':>14}{'bias/CRB':>10}{'sd/CRB':>8}",
    ]
    for k, name in enumerate(res["names"]):
        f, unit = UNIT[name]
        lines.append(
            f"  {name:<7}{res['truth'][k] * f:>12.4f} {unit:<5}{res['rmse'][k] * f:>11.4g}"
            f"{res['crb'][k] * f:>11.4g}{res['rmse_over_crb'][k]:>8.3f} ±{spread:.2f}"
            f"{res['bias_over_crb'][k]:>+10.3f}{res['reported_over_crb'][k]:>8.3f}"
        )
    return "\n".join(lines)


def summary(res):
    return {
        "rmse_over_crb": {
            n: round(float(v), 4) for n, v in zip(res["names"], res["rmse_over_crb"], strict=True)
        },
        "failures": res["failures"],
        "median_s": round(res["median_s"], 5),
        "trials": res["trials"],
    }


def _rss_mb():
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # kB on Linux


def size_one(method, n, cost):
    """Identify one dataset of n measurements in this process; returns the figures."""
    rng = np.random.default_rng(n)
    if method == "self":
        thetas = rng.uniform(0.0, 2 * math.pi, n)
        d = self_calibration_dataset(thetas=thetas, seed=rng)
    else:
        d = classical_dataset(seed=rng, n_measurements=n)
    base = _rss_mb()
    t0 = time.perf_counter()
    if method == "self":
        r = identify_self_calibration(d.x, d.y, d.theta, cost=cost)
    else:
        r = identify_classical(d.x, d.y, d.theta, d.u, d.v, d.camera.scale, cost=cost)
    seconds = time.perf_counter() - t0
    return {
        "method": method,
        "cost": cost,
        "n": r.n_measurements,
        "s": round(seconds, 3),
        "peak_mb": round(_rss_mb(), 1),
        "base_mb": round(base, 1),
        "identifiable": r.identifiable,
        "length_um": round(r.value("length") * 1e6, 4),
    }


def size_benchmark(n, cost):
    import subprocess

    out = {}
    for method in ("self", "classical"):
        proc = subprocess.run(
            [sys.executable, __file__, "--one", method, str(n), cost],
            capture_output=True,
            text=True,
            check=False,
        )
        tag = f"identify_{n // 1000}k" if n % 1000 == 0 else f"identify_{n}"
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or ["failed"])[-1]
            res = {"method": method, "cost": cost, "n": n, "refused": last}
            print(f"{tag}: {json.dumps(res)}", flush=True)
            out[method] = res
            continue
        res = json.loads(proc.stdout.strip().splitlines()[-1])
        print(f"{tag}: {json.dumps(res)}", flush=True)
        out[method] = res
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=500, help="trials per method (default 500)")
    parser.add_argument("--seed", type=int, default=2024)
    parser.add_argument("--size", type=int, help="time and peak memory at N measurements")
    parser.add_argument("--cost", choices=("polished", "paper"), default="polished")
    parser.add_argument("--one", nargs=3, metavar=("METHOD", "N", "COST"), help=argparse.SUPPRESS)
    parser.add_argument("--quick", action="store_true", help="3 trials per method")
    args = parser.parse_args(argv)
    if args.quick:
        args.trials = 3
    if args.one:
        method, n, cost = args.one
        print(json.dumps(size_one(method, int(n), cost)))
        return 0
    if args.size is not None:
        if args.size < 10:
            parser.error("--size must be >= 10")
        print(json.dumps({"size": size_benchmark(args.size, args.cost)}))
        return 0
    if args.trials < 2:
        parser.error("--trials must be >= 2")
    # warm up (first-call imports inside scipy) so that timings are per identification
    d = classical_dataset(seed=0, n_measurements=50)
    identify_classical(d.x, d.y, d.theta, d.u, d.v, d.camera.scale)
    results = {}
    for key, method, cost, title in (
        (("self", "polished"), "self", "polished", "self-calibration, polished (least squares)"),
        (("self", "paper_cost"), "self", "paper", "self-calibration, paper cost (eq. 2)"),
        (("classical",), "classical", "polished", "classical calibration, polished, 1081"),
    ):
        res = run(method, cost, args.trials, args.seed)
        print(table(title, res), flush=True)
        print(flush=True)
        results[key] = res
    out = {
        "self": {
            "paper_cost": summary(results[("self", "paper_cost")]),
            "polished": summary(results[("self", "polished")]),
        },
        "classical": summary(results[("classical",)]),
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())

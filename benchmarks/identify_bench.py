"""Benchmark of `ddts identify` against the issue's targets (issue 4).

A synthetic rig log: the reference facility under the default multi-axis sine command for
`--t1` s (default 10) at `--rate` Hz (default 1000), with white noise of 1e-5 m on the leg
lengths and 5e3 Pa on the differential pressures, a few NaN dropouts, and only the channels
a rig records (t, cmd_*, l_p_i, dp_i), written as CSV and read back with `load_log`.  Six
keys start 10-30 % off and are fitted by Levenberg-Marquardt (forward-mode Jacobians).
Reported: the time (compile included, and the first iteration apart), the errors against
the truth, the standard errors against the Cramer-Rao bound sqrt(diag((J^T J)^-1)) from the
Jacobian at the truth with the true noise levels, whether the 95 % intervals hold the truth;
and, in the same run, SciPy `least_squares` (trf) with 2-point finite-difference Jacobians on
the same residual (jitted primal solves).

    python benchmarks/identify_bench.py            # the full target problem
    python benchmarks/identify_bench.py --t1 2     # a reduced one
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import platform
import sys
import tempfile
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import ddts_jax as ddts
from ddts_jax.identify import identify, load_log
from ddts_jax.identify._loss import build_problem, residuals_and_jacobian, residuals_plain
from ddts_jax.io import write_table

KEYS = ("hydraulics.beta_e", "hydraulics.K_c", "friction.B_p", "friction.F_f", "servo.K_g",
        "table.m_T")  # fmt: skip
FACTORS = (1.2, 0.75, 1.3, 0.8, 1.1, 0.9)  # initial / truth: 10-30 % off
NOISE = {"l_p": 1e-5, "dp": 5e3}


def make_log(path: Path, t1: float, rate: float, seed: int = 0) -> None:
    params, command = ddts.load_params(), ddts.load_command()
    sol = ddts.simulate(params, command, t1, rate=rate)
    rng = np.random.default_rng(seed)
    t = np.asarray(sol.t)
    l_p = np.asarray(sol.l_p) + NOISE["l_p"] * rng.standard_normal(sol.l_p.shape)
    dp = np.asarray(sol.dp) + NOISE["dp"] * rng.standard_normal(sol.dp.shape)
    for arr in (l_p, dp):  # a few dropouts
        arr[rng.choice(t.size, 20, replace=False), rng.integers(0, 6, 20)] = np.nan
    cols = ("t", *(f"cmd_{n}" for n in ddts.POSE_NAMES), *(f"l_p_{i}" for i in range(1, 7)),
            *(f"dp_{i}" for i in range(1, 7)))  # fmt: skip
    write_table(path, cols, np.column_stack([t, np.asarray(sol.cmd_pose), l_p, dp]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--max-iter", type=int, default=30)
    ap.add_argument("--no-scipy", action="store_true")
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("identify_results.json"))
    args = ap.parse_args(argv)

    truth_params = ddts.load_params()
    truth = np.array([float(ddts.get_value(truth_params, k)) for k in KEYS])
    start = truth_params
    for k, f in zip(KEYS, FACTORS):
        start = ddts.set_value(start, k, float(ddts.get_value(truth_params, k)) * f)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "rig_log.csv"
        make_log(path, args.t1, args.rate)
        log = load_log(path)

    times = []

    def progress(it, loss, text):
        times.append(time.perf_counter())
        print(f"LM iteration {it}: loss {loss:.6e}", file=sys.stderr, flush=True)

    t0 = time.perf_counter()
    result = identify([log], start, KEYS, channels=("l_p", "dp"), sigma=NOISE,
                      max_iter=args.max_iter, progress=progress)  # fmt: skip
    wall = time.perf_counter() - t0
    first_iter = times[0] - t0 if times else float("nan")
    per_iter = float(np.median(np.diff(times))) if len(times) > 1 else float("nan")

    # Cramer-Rao bound at the truth (true noise levels): J at the truth, cov = (J^T J)^-1
    problem, _ = build_problem([log], start, KEYS, channels=("l_p", "dp"), sigma=NOISE)
    theta_true = jnp.log(jnp.asarray(truth))
    _, J_true = eqx.filter_jit(residuals_and_jacobian)(theta_true, problem)
    J_true = np.asarray(J_true)
    crb_theta = np.sqrt(np.diag(np.linalg.inv(J_true.T @ J_true)))
    crb_value = truth * crb_theta

    rel_err = result.estimate / truth - 1
    inside = (result.ci95_low <= truth) & (truth <= result.ci95_high)
    out = {
        "problem": {"t1_s": args.t1, "rate_hz": args.rate, "samples": log.n, "keys": list(KEYS),
                    "initial_factors": list(FACTORS), "noise": NOISE,
                    "channels": ["l_p", "dp"], "reduced": args.t1 < 10.0},  # fmt: skip
        "lm": {
            "wall_s": wall, "first_iteration_s (compile included)": first_iter,
            "median_iteration_s": per_iter, "iterations": result.iterations,
            "converged": result.converged,
            "per_key": {k: {"truth": float(truth[i]), "initial": float(result.initial[i]),
                            "estimate": float(result.estimate[i]),
                            "rel_error": float(rel_err[i]),
                            "std_error": float(result.std_error[i]),
                            "cramer_rao_std": float(crb_value[i]),
                            "se_over_crb": float(result.std_error[i] / crb_value[i]),
                            "ci95": [float(result.ci95_low[i]), float(result.ci95_high[i])],
                            "truth_in_ci95": bool(inside[i])}
                        for i, k in enumerate(KEYS)},  # fmt: skip
            "all_within_1_percent": bool(np.all(np.abs(rel_err) < 0.01)),
            "all_truth_in_ci95": bool(np.all(inside)),
            "residual_variance_factor": result.s2,
            "rms_after": result.rms_after,
            "warnings": result.warnings,
        },
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                    "jax": jax.__version__, "device": str(jax.devices()[0])},  # fmt: skip
    }
    print(json.dumps(out["lm"], indent=1), flush=True)

    if not args.no_scipy:
        from scipy.optimize import least_squares

        f = eqx.filter_jit(residuals_plain)
        theta0 = jnp.log(jnp.asarray(result.initial))
        np.asarray(f(theta0, problem))  # compile outside the timing
        nfev = [0]

        def fun(th):
            nfev[0] += 1
            return np.asarray(f(jnp.asarray(th), problem))

        t0 = time.perf_counter()
        ls = least_squares(fun, np.asarray(theta0), jac="2-point", method="trf",
                           xtol=1e-10, ftol=1e-10, max_nfev=400)  # fmt: skip
        t_sp = time.perf_counter() - t0
        est = np.exp(ls.x)
        out["scipy_least_squares_fd"] = {
            "wall_s (compile excluded)": t_sp, "nfev": nfev[0], "njev": int(ls.njev or 0),
            "status": int(ls.status), "message": ls.message,
            "rel_error": {k: float(est[i] / truth[i] - 1) for i, k in enumerate(KEYS)},
        }
        print(json.dumps(out["scipy_least_squares_fd"], indent=1), flush=True)

    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

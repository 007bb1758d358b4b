"""Profile of one six-key identification (issue 20, "Identification time").

The inputs of benchmarks/latency.py's `ddts identify` row (its `make_identify_inputs`: a
`--t1` s (default 10), 1 kHz log of the reference facility written by `ddts simulate`, an
initial file 10 % off on six keys, channels l_p and dp, at most 30 iterations), fitted by
`identify` with each Levenberg-Marquardt Jacobian (`--methods`, default both:
`fixed-step` and `adaptive`), each in a fresh process (no persistent cache) set up as the
`ddts identify` process is: the fit twice (the first traces and compiles; the second is
warm), and then, jitted apart, one residual (`residuals_plain`: the adaptive primal solves),
one residual and Jacobian by forward mode through the adaptive solve
(`residuals_and_jacobian`) and one fixed-step Jacobian (`fixed_step_jacobian`), each the
best of 2 warm calls (in the first method's process only).  Reported per method:
iterations, residual and Jacobian evaluations (one of each per iteration, plus a repeat
where a fixed-step Jacobian failed), seconds per iteration (from the progress callback),
trace / lower / compile seconds (JAX's monitoring events) of the first fit, the warm fit's
wall time, estimates and standard errors, and whether a loss repeats after convergence (the
symptom of issue 20).  In the same run, one warm 10 s `simulate` (latency.py's
measurement) gives the ratios.

    python benchmarks/identify_profile.py [--t1 10] [--methods fixed-step,adaptive]

Writes `benchmarks/identify_profile.json` (`--out`).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from _harness import machine_info, write_json  # noqa: E402
from latency import _ONE_RUN, DDTS, make_identify_inputs  # noqa: E402

CHILD = r"""
import json, sys, time
from ddts_jax.cli import own_process_settings
own_process_settings(False)  # as the `ddts identify` process, before JAX is imported
import jax, jax.monitoring as mon
jax.config.update("jax_enable_x64", True)
import equinox as eqx
import numpy as np
from ddts_jax.identify import identify, load_log
from ddts_jax.identify._fixed_jacobian import fixed_step_jacobian, jacobian_step
from ddts_jax.identify._loss import (build_problem, residuals_and_jacobian, residuals_plain,
                                     to_theta, initial_values)
from ddts_jax.io import load_params
method, keys = sys.argv[1], sys.argv[2].split(",")  # method: comma-separated
EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
          "/jax/core/compile/backend_compile_duration": "compile_s"}
split = {v: 0.0 for v in EVENTS.values()}
traced = []
def listener(event, duration, **kw):
    if event in EVENTS:
        split[EVENTS[event]] += duration
    if event == "/jax/core/compile/jaxpr_trace_duration":
        traced.append(str(kw.get("fun_name")))
mon.register_event_duration_secs_listener(listener)
log, params = load_log("log.csv", channels=["l_p", "dp"]), load_params("init.toml")
def fit(method):
    stamps = []
    for k in split:
        split[k] = 0.0
    traced.clear()
    t0 = time.perf_counter()
    res = identify([log], params, keys, channels=["l_p", "dp"], max_iter=30,
                   jacobian_method=method,
                   progress=lambda i, loss, text: stamps.append(time.perf_counter()))
    wall = time.perf_counter() - t0
    per_it = np.diff([t0] + stamps).tolist()
    big = sorted({f for f in traced if f.startswith("_lm")})
    return res, wall, per_it, {**split, "lm_traces": {f: traced.count(f) for f in big},
                               "traces": len(traced)}
methods = method.split(",")
first = {m: fit(m) for m in methods}  # each traces and compiles its programs
warm = {m: [] for m in methods}
for _ in range(int(sys.argv[4])):  # warm fits, the methods interleaved (the same load)
    for m in methods:
        warm[m].append(fit(m))
problem, _ = build_problem([log], params, keys, channels=["l_p", "dp"])
theta = to_theta(problem, initial_values(problem))
def best_of(f):
    jax.block_until_ready(f(theta, problem))  # compile
    ts = []
    for _ in range(2):
        t = time.perf_counter(); jax.block_until_ready(f(theta, problem))
        ts.append(time.perf_counter() - t)
    return min(ts)
parts = None
if sys.argv[3] == "parts":  # (once per run: the same programs for every method)
    parts = {"residual_s": best_of(eqx.filter_jit(residuals_plain)),
             "adaptive_residual_and_jacobian_s": best_of(eqx.filter_jit(residuals_and_jacobian)),
             "fixed_step_jacobian_s": best_of(eqx.filter_jit(fixed_step_jacobian)),
             "fixed_step_dt_s": jacobian_step()}
rows = {}
for m in methods:
    res, wall_first, per_it_first, split_first = first[m]
    h = res.loss_history
    repeats = sum(1 for a, b in zip(h, h[1:]) if abs(a - b) <= 1e-12 * abs(a))
    evals = res.iterations + len(res.jacobian_fallback)
    w = min(warm[m], key=lambda x: x[1])
    rows[m] = {
        "method": m, "jacobian_method_used": res.jacobian_method,
        "jacobian_fallback": res.jacobian_fallback, "iterations": res.iterations,
        "residual_evaluations": evals, "jacobian_evaluations": evals,
        "converged": res.converged, "stopped": res.stopped,
        "loss_history": h, "loss_repeats_after_converged": repeats,
        "first_fit_s": wall_first, "first_fit_per_iteration_s": per_it_first,
        "first_fit_split": split_first, "warm_fit_s": w[1],
        "warm_fit_all_s": [x[1] for x in warm[m]],
        "warm_per_iteration_s": w[2], "warm_fit_split": w[3],
        "parts_warm": parts, "keys": list(res.keys), "estimate": res.estimate.tolist(),
        "std_error": res.std_error.tolist()}
print("PROFILE " + json.dumps(rows))
"""


def child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(HERE.parent) + os.pathsep + env.get("PYTHONPATH", "")
    env["DDTS_CACHE_DIR"] = ""  # no persistent cache: every process compiles
    return env


def run_child(code: str, args: list[str], cwd: Path, env: dict) -> str:
    p = subprocess.run([sys.executable, "-c", code, *args], cwd=cwd, env=env,
                       capture_output=True, text=True, timeout=3600)  # fmt: skip
    if p.returncode != 0:
        raise SystemExit(f"child failed ({p.returncode}): {p.stderr[-2000:]}")
    return p.stdout


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=10.0, help="log length, s (default 10)")
    ap.add_argument("--methods", default="fixed-step,adaptive")
    ap.add_argument("--rounds", type=int, default=2, help="warm fits per method (default 2)")
    ap.add_argument("--no-parts", action="store_true", help="leave the parts out")
    ap.add_argument("--out", type=Path, default=HERE / "identify_profile.json")
    args = ap.parse_args(argv)
    env = child_env()
    out = {"command": " ".join(["benchmarks/identify_profile.py", *(argv or sys.argv[1:])]),
           "machine": machine_info(), "load_average_start": os.getloadavg(), "t1": args.t1}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        argv_cli = make_identify_inputs(work, env)
        if args.t1 != 10.0:  # the same recipe, a shorter log
            subprocess.run(DDTS + ["simulate", "--t1", repr(args.t1), "--out", "log.csv"],
                           cwd=work, env=env, check=True, capture_output=True)  # fmt: skip
        keys = argv_cli[argv_cli.index("--fit") + 1]
        one = float(run_child(_ONE_RUN, [], work, env).split()[-1])
        out["one_10s_simulate_after_compile_s"] = one
        print(f"one warm 10 s simulate: {one:.3f} s", flush=True)
        t = time.perf_counter()
        text = run_child(CHILD, [args.methods, keys, "-" if args.no_parts else "parts",
                                 str(args.rounds)], work, env)  # fmt: skip
        rows = json.loads([x for x in text.splitlines() if x.startswith("PROFILE ")][-1][8:])
        out["process_s"] = time.perf_counter() - t
        for method, row in rows.items():
            row["warm_fit_x_one_10s_simulate"] = row["warm_fit_s"] / one
            row["first_fit_x_one_10s_simulate"] = row["first_fit_s"] / one
            print(f"{method}: {row['iterations']} iterations, first fit {row['first_fit_s']:.1f} s"
                  f" (trace {row['first_fit_split']['trace_s']:.1f}, lower "
                  f"{row['first_fit_split']['lower_s']:.1f}, compile "
                  f"{row['first_fit_split']['compile_s']:.1f}), warm {row['warm_fit_s']:.1f} s "
                  f"= {row['warm_fit_x_one_10s_simulate']:.0f}x one simulate; "
                  f"{row['warm_per_iteration_s']} s per warm iteration; parts "
                  f"{json.dumps(row['parts_warm'])}", flush=True)  # fmt: skip
        out["methods"] = rows
        if "fixed-step" in rows and "adaptive" in rows:
            a, f = rows["adaptive"], rows["fixed-step"]
            out["fixed_step_vs_adaptive"] = {
                "warm_fit_time_ratio": f["warm_fit_s"] / a["warm_fit_s"],
                "first_fit_time_ratio": f["first_fit_s"] / a["first_fit_s"],
                "estimate_rel": [abs(x / y - 1) for x, y in zip(f["estimate"], a["estimate"])],
                "std_error_rel": [abs(x / y - 1) for x, y in zip(f["std_error"], a["std_error"])],
            }  # fmt: skip
            print("fixed-step vs adaptive:", json.dumps(out["fixed_step_vs_adaptive"]))
    write_json(args.out, out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

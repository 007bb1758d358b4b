"""When Levenberg-Marquardt stops (issue 20, "Identification time").

Three fits, each run twice in one process (the first compiles; the second, warm, is timed):

- `small`: beta_e alone (start 1.2x the truth) from a 3 s, 500 Hz log of the reference
  facility under its default command, noise 1e-5 m on l_p and 5e3 Pa on dp (the case the
  issue timed);
- `noise_free`: the case of tests/test_identify_fit.py (0.5 s at 200 Hz, table command,
  l_p and dp, beta_e, B_p, K_g from 1.2, 0.8, 1.1 x the truth, noise-free);
- `joint`: the case of tests/test_identify_joint.py (two noisy logs with dropouts).

Written per case: iterations, loss history, warm wall time, estimates and standard errors,
so that a run before and after a change of the stopping rule can be compared
(`--compare before.json`: relative changes of the estimates and standard errors).

    python benchmarks/identify_stopping.py --out benchmarks/identify_stopping_after.json \
        --compare benchmarks/identify_stopping_before.json
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # a script of its own: float64 for ddts_jax
import sys
import tempfile
import time
from pathlib import Path

import equinox as eqx
import numpy as np

import ddts_jax as ddts
from ddts_jax.identify import identify, load_log
from ddts_jax.io import save_results, write_table

NOISE = {"l_p": 1e-5, "dp": 5e3}


def _perturbed(params, keys, factors):
    for k, f in zip(keys, factors):
        params = ddts.set_value(params, k, float(ddts.get_value(params, k)) * f)
    return params


def _table(command, t1, rate):
    t = np.arange(int(round(t1 * rate)) + 1) / rate
    return ddts.TableCommand.from_samples(t, np.stack([np.asarray(command.pose(x)) for x in t]))


def small_case(folder: Path):
    params, command = ddts.load_params(), ddts.load_command()
    sol = ddts.simulate(params, command, 3.0, rate=500.0)
    rng = np.random.default_rng(0)
    l_p = np.asarray(sol.l_p) + NOISE["l_p"] * rng.standard_normal(sol.l_p.shape)
    dp = np.asarray(sol.dp) + NOISE["dp"] * rng.standard_normal(sol.dp.shape)
    cols = ("t", *(f"cmd_{n}" for n in ddts.POSE_NAMES), *(f"l_p_{i}" for i in range(1, 7)),
            *(f"dp_{i}" for i in range(1, 7)))  # fmt: skip
    path = folder / "small.csv"
    write_table(path, cols, np.column_stack([np.asarray(sol.t), np.asarray(sol.cmd_pose), l_p, dp]))
    keys = ("hydraulics.beta_e",)
    return [load_log(path)], _perturbed(params, keys, (1.2,)), keys, {}


def noise_free_case(folder: Path):
    params, command = ddts.load_params(), ddts.load_command()
    sol = ddts.simulate(params, _table(command, 0.5, 200.0), 0.5, rate=200.0)
    path = folder / "noise_free.csv"
    save_results(sol, path)
    keys = ("hydraulics.beta_e", "friction.B_p", "servo.K_g")
    return ([load_log(path)], _perturbed(params, keys, (1.2, 0.8, 1.1)), keys,
            {"channels": ("l_p", "dp"), "max_iter": 30})  # fmt: skip


def joint_case(folder: Path):
    params, command = ddts.load_params(), ddts.load_command()
    other = eqx.tree_at(lambda c: (c.omega_c, c.delta), command,
                        (1.7 * command.omega_c, -0.8 * command.delta))  # fmt: skip
    logs = []
    for seed, cmd, name in ((1, command, "a.csv"), (2, other, "b.parquet")):
        sol = ddts.simulate(params, _table(cmd, 0.5, 200.0), 0.5, rate=200.0)
        rng = np.random.default_rng(seed)
        noisy = eqx.tree_at(lambda s: (s.l_p, s.dp), sol,
                            (sol.l_p + NOISE["l_p"] * rng.standard_normal(sol.l_p.shape),
                             sol.dp + NOISE["dp"] * rng.standard_normal(sol.dp.shape)))
        l_p = np.asarray(noisy.l_p).copy()
        t = np.asarray(sol.t)
        l_p[rng.choice(t.size, 5, replace=False), rng.integers(0, 6, 5)] = np.nan
        save_results(eqx.tree_at(lambda s: s.l_p, noisy, l_p), folder / name)
        logs.append(load_log(folder / name))
    keys = ("hydraulics.beta_e", "friction.B_p", "servo.K_g")
    return (logs, _perturbed(params, keys, (0.8, 1.25, 0.9)), keys,
            {"channels": ("l_p", "dp"), "sigma": NOISE, "max_iter": 30})  # fmt: skip


CASES = {"small": small_case, "noise_free": noise_free_case, "joint": joint_case}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--compare", type=Path, default=None)
    ap.add_argument("--cases", default=",".join(CASES))
    args = ap.parse_args(argv)
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.cases.split(","):
            logs, start, keys, kw = CASES[name](Path(tmp))
            identify(logs, start, keys, **kw)  # compile
            t0 = time.perf_counter()
            res = identify(logs, start, keys, **kw)
            wall = time.perf_counter() - t0
            out[name] = {"keys": list(keys), "iterations": res.iterations,
                         "converged": res.converged, "wall_s_warm": wall,
                         "loss_history": res.loss_history,
                         "estimate": res.estimate.tolist(),
                         "std_error": res.std_error.tolist(),
                         "report": {k: v for k, v in res.report().items()
                                    if k in ("optimizer", "stopped", "rejected_steps")}}  # fmt: skip
            print(name, json.dumps(out[name]), flush=True)
    if args.compare is not None:
        before = json.loads(args.compare.read_text())
        for name, now in out.items():
            if name not in before.get("cases", before):
                continue
            b = before.get("cases", before)[name]
            now["change_vs_before"] = {
                "estimate_rel": (np.abs(np.array(now["estimate"]) / np.array(b["estimate"]) - 1)).tolist(),
                "std_error_rel": (np.abs(np.array(now["std_error"]) / np.array(b["std_error"]) - 1)).tolist(),
                "iterations_before": b["iterations"], "wall_s_warm_before": b["wall_s_warm"],
            }  # fmt: skip
            print(name, "vs before:", json.dumps(now["change_vs_before"]))
    import subprocess

    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()  # fmt: skip
    args.out.write_text(json.dumps({"commit": commit, "command": " ".join(sys.argv),
                                    "cases": out}, indent=2) + "\n")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

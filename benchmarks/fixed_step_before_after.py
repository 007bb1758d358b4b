"""`fixed_step_batch` throughput before and after a change (issue 22: "the matched-accuracy
throughput unchanged within noise, same run, before and after").

    python benchmarks/fixed_step_before_after.py --before 33322b2 [--rounds 3]

The package at `--before` (a git revision, unpacked with `git archive`) and the working
tree are each run in fresh processes pinned to one core, interleaved round by round, on the
sweep's `--accuracy 1e-6` chunk: B = 128 members, 2 s, Tsit5 at `step_for_accuracy(1e-6)`,
the built-in metrics at 1 kHz from the dense output (the public `fixed_step_batch` API, the
same in both).  Seconds per call after a warm-up call, and member-steps per second.
Writes `benchmarks/fixed_step_before_after.json`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent

CHILD = r"""
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp, numpy as np
import ddts_jax as d
B, T1, ACC = 128, 2.0, 1e-6
p, c = d.load_params(), d.load_command()
scale = jnp.linspace(0.95, 1.05, B)
beta = d.get_value(p, "hydraulics.beta_e")
ps = jax.vmap(lambda s: d.set_value(p, "hydraulics.beta_e", beta * s))(scale)
dt = d.step_for_accuracy(ACC)
ts = np.arange(int(round(T1 * 1000)) + 1) / 1000.0
f = jax.jit(lambda ps: d.fixed_step_batch(ps, c, T1, dt, metrics=True, metric_times=ts,
                                          save_every=None, settle=0.5).metrics)
t0 = time.perf_counter(); jax.block_until_ready(f(ps)); first = time.perf_counter() - t0
runs = []
for _ in range(3):
    t0 = time.perf_counter(); m = jax.block_until_ready(f(ps))
    runs.append(time.perf_counter() - t0)
n_steps = int(np.ceil(T1 / dt - 1e-9))
print(json.dumps({"first_s": first, "run_s": runs, "dt": dt, "n_steps": n_steps,
                  "max_leg_error_mean": float(np.mean(np.asarray(m["max_leg_error"])))}))
"""


def unpack(rev: str, dest: Path) -> Path:
    tar = dest / "src.tar"
    with open(tar, "wb") as fh:
        subprocess.run(["git", "archive", rev, "ddts_jax"], cwd=ROOT, stdout=fh, check=True)
    with tarfile.open(tar) as t:
        t.extractall(dest / "tree", filter="data")
    return dest / "tree"


def child(tree: Path, core: int) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "PYTHONPATH")}
    env.update(PYTHONPATH=str(tree), XLA_FLAGS="--xla_cpu_multi_thread_eigen=false",
               DDTS_CACHE_DIR="")  # fmt: skip
    r = subprocess.run(["taskset", "-c", str(core), sys.executable, "-c", CHILD], env=env,
                       capture_output=True, text=True, cwd=tree)  # fmt: skip
    if r.returncode:
        raise SystemExit(f"child in {tree} failed: {r.stderr[-1500:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--before", required=True, help="git revision of the 'before' package")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--core", type=int, default=0)
    ap.add_argument("--out", type=Path, default=HERE / "fixed_step_before_after.json")
    a = ap.parse_args()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, text=True,
                          capture_output=True).stdout.strip()  # fmt: skip
    out = {"started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
           "before": a.before, "after": f"{head} (working tree)", "B": 128, "t1_s": 2.0,
           "accuracy_m": 1e-6, "loadavg_before": os.getloadavg(), "rounds": []}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        trees = {"before": unpack(a.before, Path(tmp)), "after": ROOT}
        for k in range(a.rounds):
            row = {}
            for name, tree in trees.items():
                row[name] = child(tree, a.core)
                best = min(row[name]["run_s"])
                print(f"round {k} {name}: {best:.3f} s per call, "
                      f"first {row[name]['first_s']:.1f} s", flush=True)
            out["rounds"].append(row)
    summary = {}
    for name in ("before", "after"):
        best = [min(r[name]["run_s"]) for r in out["rounds"]]
        n = out["rounds"][0][name]["n_steps"]
        med = statistics.median(best)
        summary[name] = {"median_best_s": med, "member_steps_per_s": 128 * n / med,
                         "first_call_s": statistics.median(r[name]["first_s"]
                                                           for r in out["rounds"])}  # fmt: skip
    summary["after_over_before_time"] = (summary["after"]["median_best_s"]
                                         / summary["before"]["median_best_s"])  # fmt: skip
    out["summary"] = summary
    out["loadavg_after"] = os.getloadavg()
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(summary, indent=2))


if __name__ == "__main__":
    main()

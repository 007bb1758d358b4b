"""A/B of single-kernel while loops (`ddts_jax.SINGLE_KERNEL_LOOPS`) on the batched forward
paths a sweep worker runs: `fixed_step_batch` at the `--accuracy 1e-6` step with metrics
(the sweep's fixed-step chunk) and `simulate_batch` (the adaptive chunk), one pinned process
per variant and round, each with the workers' flags, alternating A and B.

    python benchmarks/loop_flag_ab.py [--rounds 3] [--B 128] [--t1 2] [--out FILE]

Prints and writes (default benchmarks/loop_flag_ab.json) the wall of one compiled call per
process (best of 3 calls after the compile), simulated seconds per wall second, and the
ratio flag / base per path, with the load averages.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
CHILD = r"""
import json, os, sys, time
path, B, t1 = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
os.sched_setaffinity(0, {0})
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
import ddts_jax as d
p, c = d.load_params(), d.load_command()
beta = jnp.linspace(0.95, 1.05, B) * float(d.get_value(p, "hydraulics.beta_e"))
pb = jax.vmap(lambda b: d.set_value(p, "hydraulics.beta_e", b))(beta)
if path == "fixed":
    dt = d.step_for_accuracy(1e-6)
    ts = jnp.arange(0.0, t1 + 1e-9, 1e-3)  # the sweep's metric times (1 kHz)
    f = jax.jit(lambda pb: d.fixed_step_batch(pb, c, t1, dt, save_every=None, metrics=True,
                                              metric_times=ts).metrics)
else:
    f = lambda pb: d.simulate_batch(pb, c, t1, rate=100.0).l_p  # (compiled inside)
jax.block_until_ready(f(pb))
walls = []
for _ in range(3):
    t = time.perf_counter(); jax.block_until_ready(f(pb)); walls.append(time.perf_counter() - t)
print(json.dumps({"wall_s": min(walls), "walls_s": walls}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--B", type=int, default=128)
    ap.add_argument("--t1", type=float, default=2.0)
    ap.add_argument("--out", type=Path, default=HERE / "loop_flag_ab.json")
    a = ap.parse_args()
    sys.path.insert(0, str(HERE.parent))
    from ddts_jax.runtime._workers import (
        SINGLE_KERNEL_LOOPS,
        WORKER_XLA_FLAGS,
        own_process_environment,
    )

    variants = {"base": WORKER_XLA_FLAGS, "single_kernel_loops":
                f"{WORKER_XLA_FLAGS} {SINGLE_KERNEL_LOOPS}"}  # fmt: skip
    res = {"B": a.B, "t1": a.t1, "rounds": a.rounds, "variants": variants,
           "loadavg_before": os.getloadavg(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
           "paths": {}}  # fmt: skip
    for path in ("fixed", "adaptive"):
        walls = {k: [] for k in variants}
        for _ in range(a.rounds):
            for name, flags in variants.items():
                env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
                env.update(own_process_environment(flags, env), DDTS_CACHE_DIR="")
                env["PYTHONPATH"] = str(HERE.parent)
                p = subprocess.run([sys.executable, "-c", CHILD, path, str(a.B), str(a.t1)],
                                   env=env, capture_output=True, text=True, check=True)
                walls[name].append(json.loads(p.stdout.strip().splitlines()[-1])["wall_s"])
        best = {k: min(v) for k, v in walls.items()}
        res["paths"][path] = {
            "walls_s": walls, "best_wall_s": best,
            "sim_s_per_s": {k: a.B * a.t1 / w for k, w in best.items()},
            "ratio_single_kernel_over_base": best["base"] / best["single_kernel_loops"]}
        print(path, json.dumps(res["paths"][path]))
    res["loadavg_after"] = os.getloadavg()
    a.out.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()

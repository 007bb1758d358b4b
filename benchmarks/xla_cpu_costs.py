"""What XLA's CPU runtime charges for this model's small arrays (benchmarks/README.md,
"Where the time goes").  `python benchmarks/xla_cpu_costs.py [--out FILE.json]`

1. The vector field inside a compiled loop with the state as the 15-leaf `State` pytree
   (every buffer <= 512 bytes) and as the flat, scaled 90-vector (720 bytes) the solver
   integrates.  XLA's thunk executor runs a computation's kernels sequentially on the
   calling thread only when every buffer is <= 512 bytes (or there are <= 8 kernels);
   otherwise it schedules them concurrently on its thread pool, which costs per kernel.
2. Its reverse-mode derivative (`jax.vjp` with respect to the state and the parameters)
   against the forward evaluation: the cost of one backward stage of `jax.grad` through the
   solver.
3. One 10 s `simulate` (1 kHz output) in this process and in a child process pinned to
   one core (`taskset`), whose XLA thread pool then has one thread.

Run it on a quiet machine; each figure is the minimum of 7 repeats.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import re
import subprocess
import sys
import time
from pathlib import Path

N_LOOP = 4000


def _best(fn, *args, repeats=7):
    import jax

    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t)
    return min(times)


def _kernels(fn, *args) -> int:
    hlo = fn.lower(*args).compile().as_text()
    return len(re.findall(r"^\s*(?:ROOT )?\S+ = \S+ fusion\(", hlo, re.M))


def vector_field_costs() -> dict:
    import jax
    import jax.numpy as jnp

    import ddts_jax as d
    from ddts_jax import State

    p, c = d.load_params(), d.load_command()
    y0 = d.initial_state(p, c)
    scale = State.typical_scale().to_flat()

    def flat_field(t, yh, params):
        return d.vector_field(t, State.from_flat(yh * scale), (params, c)).to_flat() / scale

    tree = jax.jit(lambda y, q: jax.lax.fori_loop(
        0, N_LOOP, lambda i, y: jax.tree.map(lambda a, b: a + 1e-9 * b, y,
                                             d.vector_field(1e-3 * i, y, (q, c))), y))
    flat = jax.jit(lambda y, q: jax.lax.fori_loop(
        0, N_LOOP, lambda i, y: y + 1e-9 * flat_field(1e-3 * i, y, q), y))

    def vjp_body(i, carry):
        y, acc = carry
        out, pull = jax.vjp(lambda yy, qq: flat_field(1e-3 * i, yy, qq), y, p)
        gy, gp = pull(out * 1e-9)
        return y + 1e-9 * gy, acc + 1e-12 * sum(jnp.sum(x) for x in jax.tree.leaves(gp))

    vjp = jax.jit(lambda y, q: jax.lax.fori_loop(0, N_LOOP, vjp_body, (y, 0.0)))
    yh = y0.to_flat() / scale
    out = {}
    for name, fn, y in (("pytree_state", tree, y0), ("flat_state", flat, yh),
                        ("vjp_flat_state", vjp, yh)):  # fmt: skip
        us = _best(fn, y, p) / N_LOOP * 1e6
        out[name] = {"us_per_call": us, "kernels": _kernels(fn, y, p)}
        print(f"vector field, {name}: {us:.2f} us per call, {out[name]['kernels']} kernels",
              flush=True)
    out["vjp_over_forward"] = out["vjp_flat_state"]["us_per_call"] / out["flat_state"]["us_per_call"]
    return out


def trajectory() -> dict:
    import jax

    import ddts_jax as d

    p, c = d.load_params(), d.load_command()
    sec = _best(lambda: d.simulate(p, c, 10.0))
    print(f"10 s simulate, affinity {sorted(os.sched_getaffinity(0))}: {sec * 1e3:.1f} ms",
          flush=True)
    del jax
    return {"wall_s": sec, "affinity": sorted(os.sched_getaffinity(0))}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=None, help="also write the numbers as JSON")
    ap.add_argument("--child-trajectory", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child_trajectory:
        print("RESULT " + json.dumps(trajectory()))
        return 0
    res = {"vector_field": vector_field_costs(), "trajectory": trajectory()}
    cores = sorted(os.sched_getaffinity(0))
    child = subprocess.run(
        ["taskset", "-c", str(cores[0]), sys.executable, __file__, "--child-trajectory"],
        capture_output=True, text=True, check=True,
    )
    line = [x for x in child.stdout.splitlines() if x.startswith("RESULT ")][-1]
    res["trajectory_pinned"] = json.loads(line[len("RESULT "):])
    print(f"10 s simulate pinned to core {cores[0]}: "
          f"{res['trajectory_pinned']['wall_s'] * 1e3:.1f} ms", flush=True)
    if a.out:
        a.out.write_text(json.dumps(res, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())

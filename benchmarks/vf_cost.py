"""Cost of one vector-field evaluation inside a compiled loop, single and batched, and the
kernels (fusions, reductions, sin/cos) XLA makes of it.

    python benchmarks/vf_cost.py [--out benchmarks/vf_cost.json]

Two formulations, each measured in a fresh process pinned to one core (one XLA thread):

- ``current``: the package as it is: short sums over the six actuators or three
  components written as additions (`ddts_jax/model/_linalg.py`).
- ``reductions``: the same field with those sums written as `jnp.sum` (the formulation
  before; the package's functions are replaced by the old ones in that process only).

Writes JSON with both rows and the load average around the run.
"""

from __future__ import annotations

import argparse
import json
import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
N_CALLS = 2000
BATCHES = (64, 256, 512)
FLAGS = "--xla_cpu_multi_thread_eigen=false"  # the sweep workers' flag (ddts_jax/runtime/_workers.py)


def _use_reductions():
    """Replace the additions over actuators/components by `jnp.sum` (the old form)."""
    import jax.numpy as jnp

    import ddts_jax.model._dynamics as D
    import ddts_jax.model._linalg as L
    import ddts_jax.model._vector_field as V

    def matvec(M, v):
        return jnp.sum(M * v[..., None, :], axis=-1)

    def rows_weighted_sum(w, G):
        return jnp.stack([jnp.sum(w * G[:, j]) for j in range(G.shape[1])])

    def weighted_gram_lower(rigid, terms):
        cols = [[G[:, j] for j in range(6)] for _, G in terms]
        S = [[None] * 6 for _ in range(6)]
        for j in range(6):
            for k in range(j + 1):
                acc = sum(w * c[j] * c[k] for (w, _), c in zip(terms, cols, strict=True))
                S[j][k] = rigid[j, k] + jnp.sum(acc)
        return S

    for mod in (L, D, V):
        if hasattr(mod, "matvec"):
            mod.matvec = matvec
    L.rows_weighted_sum = D.rows_weighted_sum = rows_weighted_sum
    D._weighted_gram_lower = weighted_gram_lower


def loop_cost(f, y, n=N_CALLS):
    import jax
    import numpy as np

    def body(i, y):
        return jax.tree.map(lambda a, b: a + 1e-9 * b, y, f(0.001 * i, y))

    run = jax.jit(lambda y: jax.lax.fori_loop(0, n, body, y))
    jax.block_until_ready(run(y))
    times = []
    for _ in range(5):
        t = time.perf_counter()
        jax.block_until_ready(run(y))
        times.append(time.perf_counter() - t)
    return float(np.min(times)) / n, run


def kernels(run, y) -> dict:
    hlo = run.lower(y).compile().as_text()
    return {
        "fusions": len(re.findall(r"^\s*(?:ROOT )?\S+ = \S+ fusion\(", hlo, re.M)),
        "reduce_ops": len(re.findall(r" reduce\(", hlo)),
        "sin_ops": len(re.findall(r" sine\(", hlo)),
        "cos_ops": len(re.findall(r" cosine\(", hlo)),
    }


def worker(variant: str) -> dict:
    import jax
    import jax.numpy as jnp

    import ddts_jax as d

    if variant == "reductions":
        _use_reductions()
    p, c = d.load_params(), d.load_command()
    y0 = d.initial_state(p, c)
    f = lambda t, y: d.vector_field(t, y, (p, c))  # noqa: E731
    single, run = loop_cost(f, y0)
    out = {"single_us_per_call": single * 1e6, "single_kernels": kernels(run, y0)}
    fb = jax.vmap(f, in_axes=(None, 0))
    for B in BATCHES:
        yb = jax.tree.map(lambda a, B=B: jnp.broadcast_to(a, (B,) + a.shape) * 1.0, y0)
        per, run_b = loop_cost(fb, yb, n=200)
        out[f"B{B}_us_per_member_call"] = per / B * 1e6
        if B == BATCHES[-1]:
            out[f"B{B}_kernels"] = kernels(run_b, yb)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=HERE / "vf_cost.json")
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        print("RESULT " + json.dumps(worker(args.worker)), flush=True)
        return 0
    res = {"date": time.strftime("%Y-%m-%dT%H:%M:%S"), "load_before": os.getloadavg()[0],
           "xla_flags": FLAGS, "n_calls_single": N_CALLS, "variants": {}}  # fmt: skip
    env = dict(os.environ, XLA_FLAGS=FLAGS, DDTS_CACHE_DIR="")
    for variant in ("current", "reductions", "current", "reductions"):  # interleaved twice
        cmd = [sys.executable, __file__, "--worker", variant]
        if hasattr(os, "sched_getaffinity"):
            cmd = ["taskset", "-c", str(min(os.sched_getaffinity(0)))] + cmd
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
        row = json.loads(next(ln for ln in r.stdout.splitlines()
                              if ln.startswith("RESULT "))[7:])  # fmt: skip
        prev = res["variants"].get(variant)
        if prev is not None:  # keep the better of the two runs per figure
            for k, v in row.items():
                if k.endswith("_us_per_call") or k.endswith("_us_per_member_call"):
                    row[k] = min(v, prev[k])
        res["variants"][variant] = row
        print(variant, {k: (round(v, 3) if isinstance(v, float) else v) for k, v in row.items()})
    res["load_after"] = os.getloadavg()[0]
    cur, old = res["variants"]["current"], res["variants"]["reductions"]
    res["speedup_B512"] = old["B512_us_per_member_call"] / cur["B512_us_per_member_call"]
    with tempfile.NamedTemporaryFile("w", dir=args.out.parent, delete=False) as fh:
        json.dump(res, fh, indent=1)
    os.replace(fh.name, args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Cost of one vector-field evaluation inside a compiled loop, single and batched, and the
number of kernels (fusions) XLA makes of it.  `python benchmarks/vf_cost.py`."""

import os
os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import re
import time

import jax
import jax.numpy as jnp
import numpy as np

import ddts_jax as d

N_CALLS = 2000


def loop_cost(f, y, n=N_CALLS):
    def body(i, y):
        return jax.tree.map(lambda a, b: a + 1e-9 * b, y, f(0.001 * i, y))

    run = jax.jit(lambda y: jax.lax.fori_loop(0, n, body, y))
    jax.block_until_ready(run(y))
    times = []
    for _ in range(5):
        t = time.perf_counter()
        jax.block_until_ready(run(y))
        times.append(time.perf_counter() - t)
    return float(np.median(times)) / n, run


def main():
    p, c = d.load_params(), d.load_command()
    y0 = d.initial_state(p, c)
    f = lambda t, y: d.vector_field(t, y, (p, c))  # noqa: E731
    single, run = loop_cost(f, y0)
    hlo = run.lower(y0).compile().as_text()
    fusions = len(re.findall(r"^\s*(?:ROOT )?\S+ = \S+ fusion\(", hlo, re.M))
    sins = len(re.findall(r" sine\(", hlo))
    print(f"single member: {single * 1e6:.2f} us per call, {fusions} fusions, {sins} sin ops")
    for B in (64, 512, 2048):
        yb = jax.tree.map(lambda a, B=B: jnp.broadcast_to(a, (B,) + a.shape) * 1.0, y0)
        fb = jax.vmap(f, in_axes=(None, 0))
        per, _ = loop_cost(fb, yb, n=200)
        print(f"B={B:5d}: {per / B * 1e6:.3f} us per member-call")


if __name__ == "__main__":
    main()

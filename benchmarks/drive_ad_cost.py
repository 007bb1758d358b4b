"""Cost of the derivatives Gauss-Newton could use for the drive (a 2 s run, 10 ms knots):
forward solve, one forward-mode JVP, a batch of 8 JVPs, and one reverse-mode VJP through the
diffrax solve (`RecursiveCheckpointAdjoint`).  Writes benchmarks/drive_ad_cost.json
(first call = compile + run; run = minimum of 3 after compile)."""

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")
import json
import time
from pathlib import Path

import diffrax
import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)
import ddts_jax as ddts  # noqa: E402
from ddts_jax.drive._grid import SplineMap, knot_grid, sample_command  # noqa: E402

T1, H = 2.0, 0.01


def main():
    p, c = ddts.load_params(), ddts.load_command()
    tk = knot_grid(T1, H)
    n = tk.size
    r = jnp.asarray(sample_command(c, tk))
    S = SplineMap.build(tk)

    def resp(v, adj):
        return ddts.simulate(p, S.command(v), T1, rate=(n - 1) / T1, throw=False,
                             adjoint=adj).pose  # fmt: skip

    fwd = jax.jit(lambda v: resp(v, diffrax.ForwardMode()))
    jvp = jax.jit(lambda v, dv: jax.jvp(lambda x: resp(x, diffrax.ForwardMode()), (v,), (dv,)))
    jvp8 = jax.jit(lambda v, dvs: jax.vmap(
        lambda dv: jax.jvp(lambda x: resp(x, diffrax.ForwardMode()), (v,), (dv,))[1])(dvs))

    def vjpf(v, ct):
        _, f = jax.vjp(lambda x: resp(x, None), v)
        return f(ct)[0]

    vjp = jax.jit(vjpf)
    dv = jnp.ones_like(r) * 1e-3
    out = {"t1_s": T1, "knots": n, "load_at_start": os.getloadavg()[0]}
    for name, f, a in (("forward", fwd, (r,)), ("jvp_1", jvp, (r, dv)),
                       ("jvp_8", jvp8, (r, jnp.stack([dv] * 8))),
                       ("vjp_reverse", vjp, (r, jnp.ones_like(r)))):  # fmt: skip
        t0 = time.perf_counter()
        jax.block_until_ready(f(*a))
        first = time.perf_counter() - t0
        runs = []
        for _ in range(3):
            t0 = time.perf_counter()
            jax.block_until_ready(f(*a))
            runs.append(time.perf_counter() - t0)
        out[name] = {"first_call_s": first, "run_s": min(runs)}
        print(name, out[name], flush=True)
    for k in ("jvp_1", "jvp_8", "vjp_reverse"):
        out[k]["per_forward"] = out[k]["run_s"] / out["forward"]["run_s"]
    Path(__file__).with_name("drive_ad_cost.json").write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()

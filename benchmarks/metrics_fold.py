"""What the streaming metrics cost in an adaptive sweep chunk.

The sweep's adaptive and shared-step modes fold the streaming metrics (`ddts_jax.solving._metrics`)
over each `Solution`'s samples with `lax.scan`.  This times, for one chunk of B members
(jit(vmap), after compile, median of `--rounds`): the solve (`simulate`), the scan fold of the
built-in metrics, and a vectorised formula of the same metrics over the whole (T, 6) arrays
(the form the sweep used before the streaming definitions; the baseline of the same run).

    python benchmarks/metrics_fold.py [--B 32] [--t1 2] [--rounds 3]

Writes benchmarks/metrics_fold.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ddts_jax as ddts  # noqa: E402
from ddts_jax.solving._metrics import BUILTIN_METRICS, MetricSet  # noqa: E402


def vectorised(params, sol, settle):
    """The built-in metrics over the whole history at once (the pre-streaming form)."""
    after = (sol.t >= settle - 1e-12) & sol.valid
    err = jnp.abs(sol.l_p - sol.l_c)
    w, v = after[:, None], sol.valid[:, None]
    out = [jnp.max(jnp.where(w, err, 0.0)),
           jnp.sqrt(jnp.sum(jnp.where(w, err, 0.0) ** 2) / (jnp.maximum(jnp.sum(after), 1) * 6))]
    out += list(jnp.max(jnp.where(w, jnp.abs(sol.pose - sol.cmd_pose), 0.0), axis=0))
    out.append(jnp.max(jnp.where(v, jnp.abs(sol.dp), 0.0)))
    act = params.actuator
    margin = jnp.minimum(sol.l_p - act.l_0, act.l_0 + act.l_pm - sol.l_p)
    out.append(jnp.min(jnp.where(v, margin, jnp.inf)))
    q = sol.state.q_e
    out.append(jnp.sqrt(jnp.max(jnp.where(v, q[..., 0] ** 2 + q[..., 1] ** 2, 0.0))))
    return jnp.stack(out)


def streaming(params, sol, settle):
    m = MetricSet().of_solution(params, sol, settle)
    return jnp.stack([m[k] for k in BUILTIN_METRICS])


def timed(fn, *args, rounds):
    jax.block_until_ready(fn(*args))  # compile
    out = []
    for _ in range(rounds):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        out.append(time.perf_counter() - t)
    return float(np.median(out)), out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--B", type=int, default=32)
    ap.add_argument("--t1", type=float, default=2.0)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).with_name("metrics_fold.json")))
    a = ap.parse_args()
    params, command = ddts.load_params(), ddts.load_command()
    betas = jnp.linspace(5e8, 9e8, a.B)
    ps = jax.vmap(lambda b: ddts.set_value(params, "hydraulics.beta_e", b))(betas)
    solve = jax.jit(jax.vmap(lambda p: ddts.simulate(p, command, a.t1, throw=False)))
    sols = solve(ps)
    settle = 1.0 if a.t1 > 1.0 else 0.0
    fold = jax.jit(jax.vmap(lambda p, s: streaming(p, s, settle)))
    vec = jax.jit(jax.vmap(lambda p, s: vectorised(p, s, settle)))
    t_solve, r_solve = timed(solve, ps, rounds=a.rounds)
    t_fold, r_fold = timed(fold, ps, sols, rounds=a.rounds)
    t_vec, r_vec = timed(vec, ps, sols, rounds=a.rounds)
    diff = float(np.max(np.abs(np.asarray(fold(ps, sols)) - np.asarray(vec(ps, sols)))
                        / np.maximum(np.abs(np.asarray(vec(ps, sols))), 1e-300)))
    res = {
        "B": a.B, "t1_s": a.t1, "samples": int(sols.t.shape[1]), "rounds": a.rounds,
        "load_average": list(os.getloadavg()),
        "solve_s": t_solve, "streaming_fold_s": t_fold, "vectorised_s": t_vec,
        "fold_over_solve": t_fold / t_solve, "fold_over_vectorised": t_fold / t_vec,
        "max_rel_diff_fold_vs_vectorised": diff,
        "rounds_s": {"solve": r_solve, "streaming_fold": r_fold, "vectorised": r_vec},
    }  # fmt: skip
    print(json.dumps(res, indent=1))
    Path(a.out).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()

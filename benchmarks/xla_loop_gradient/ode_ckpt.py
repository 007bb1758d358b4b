"""Simple diffrax ODE, reverse-mode gradient, RecursiveCheckpointAdjoint with few checkpoints
(forces the recompute path of equinox's checkpointed_while_loop).
usage: python ode_ckpt.py CHECKPOINTS [N] [event]"""
import json
import os
import sys

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)
import diffrax
import optimistix as optx

C = int(sys.argv[1]); N = int(sys.argv[2]) if len(sys.argv) > 2 else 90
use_event = "event" in sys.argv
def solve(k):
    def f(t, y, a):
        return -a * y + jnp.sin(3.0 * t) + 0.1 * jnp.roll(y, 1) ** 2
    ev = None
    if use_event:
        ev = diffrax.Event(lambda t, y, args, **kw: 10.0 - jnp.sum(y), root_finder=optx.Newton(rtol=1e-10, atol=1e-10))
    adj = diffrax.RecursiveCheckpointAdjoint(checkpoints=C) if C > 0 else diffrax.RecursiveCheckpointAdjoint()
    sol = diffrax.diffeqsolve(diffrax.ODETerm(f), diffrax.Tsit5(), 0.0, 1.0, 0.01, jnp.linspace(0.1, 1.0, N), args=k,
        saveat=diffrax.SaveAt(ts=jnp.linspace(0, 1, 51)), stepsize_controller=diffrax.PIDController(rtol=1e-8, atol=1e-8),
        adjoint=adj, event=ev, throw=False)
    return jnp.mean(sol.ys ** 2), sol.stats["num_steps"]
k = jnp.linspace(1.0, 2.0, N)
g = jax.jit(jax.grad(lambda k: solve(k)[0]))(k)
v, ns = jax.jit(solve)(k)
print(json.dumps({"flag": "small_while" in os.environ.get("XLA_FLAGS", ""), "C": C, "N": N, "event": use_event,
                  "steps": int(ns), "value": float(v), "g0": float(g[0]), "gsum": float(g.sum())}), flush=True)

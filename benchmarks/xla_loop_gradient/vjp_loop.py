"""Does the ddts field's derivative inside a plain JAX loop change under the flag?
No diffrax.  usage: python vjp_loop.py KIND [n] [dt]
KIND: scan (lax.fori_loop fixed trip -> scan; reverse via scan transpose)
      while_ckpt (equinox checkpointed_while_loop, as diffrax uses)
      fwd (jax.jvp through the scan)"""
import json
import os
import sys
import time

import jax
import jax.numpy as jnp

jax.config.update("jax_enable_x64", True)
import ddts_jax as d
from ddts_jax.solving._fast_field import scaled_field, to_scaled

kind = sys.argv[1]; n = int(sys.argv[2]) if len(sys.argv) > 2 else 300
dt = float(sys.argv[3]) if len(sys.argv) > 3 else 1e-6
p, c = d.load_params(), d.load_command()
yh0 = to_scaled(d.initial_state(p, c))
KEY = "hydraulics.K_c"; x0 = float(d.get_value(p, KEY))
def loss(x):
    q = d.set_value(p, KEY, x)
    def body(i, y):
        t = i * dt
        k1 = scaled_field(t, y, (q, c))
        k2 = scaled_field(t + dt, y + dt * k1, (q, c))
        return y + 0.5 * dt * (k1 + k2)
    if kind == "while_ckpt":
        import equinox.internal as eqxi
        _, y = eqxi.while_loop(lambda s: s[0] < n, lambda s: (s[0] + 1, body(s[0], s[1])), (0, yh0),
                               max_steps=n, kind="checkpointed")
    else:
        y = jax.lax.fori_loop(0, n, body, yh0)
    return jnp.sum((y - yh0) ** 2)
t0 = time.time(); X = jnp.asarray(x0)
if kind == "fwd":
    L, g = jax.jit(lambda x: jax.jvp(loss, (x,), (jnp.ones_like(x),)))(X)
else:
    L, g = jax.jit(jax.value_and_grad(loss))(X)
print(json.dumps({"kind": kind, "n": n, "dt": dt, "flag": "small_while" in os.environ.get("XLA_FLAGS", ""),
                  "L": float(L), "g": float(g), "sec": round(time.time() - t0, 1)}), flush=True)

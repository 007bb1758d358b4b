"""Does reverse mode through simulate come out wrong with single-kernel loops in effect?"""
import json
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
import ddts_jax as d

p, c = d.load_params(), d.load_command()
T = 0.3
def loss(q):
    sol = d.simulate(q, c, T, rtol=1e-10, throw=False)
    return jnp.mean((sol.l_p - sol.l_c) ** 2)
keys = ["hydraulics.beta_e", "friction.F_f"] if len(sys.argv) < 2 else sys.argv[1:]
vg = jax.jit(jax.value_and_grad(loss)); lj = jax.jit(loss)
L0, g = vg(p)
out = {"XLA_FLAGS": os.environ.get("XLA_FLAGS", ""), "L0": float(L0)}
txt = jax.jit(jax.value_and_grad(loss)).lower(p).compile().as_text()
out["small_call_in_grad"] = "small_call" in txt
for k in keys:
    x = float(d.get_value(p, k)); h = 2e-3 * abs(x)
    cd = lambda h: (float(lj(d.set_value(p, k, x + h))) - float(lj(d.set_value(p, k, x - h)))) / (2 * h)
    fd = (4 * cd(h) - cd(2 * h)) / 3
    ad = float(d.get_value(g, k))
    out[k] = {"ad": ad, "fd": fd, "rel": abs(ad - fd) / abs(fd)}
print(json.dumps(out))

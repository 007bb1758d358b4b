"""Bisection of the wrong-gradient-under-single-kernel-while-loops finding.

usage: python bisect.py MODE [T] [RTOL]
MODE: base | y0 | fixed | fwd | direct | noevent | noevent_y0 | ...
Prints one JSON line: d loss / d hydraulics.K_c by AD (reverse or forward mode).
Compare the same MODE with and without
XLA_FLAGS=--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000
"""
import json
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)
import diffrax
import optimistix as optx

import ddts_jax as d
import ddts_jax.solving._simulate as dsim
from ddts_jax.solving._channels import output_channels
from ddts_jax.solving._fast_field import from_scaled, scaled_field, to_scaled

mode = sys.argv[1]
T = float(sys.argv[2]) if len(sys.argv) > 2 else 0.3
RTOL = float(sys.argv[3]) if len(sys.argv) > 3 else 1e-10
KEY = "hydraulics.K_c"
p, c = d.load_params(), d.load_command()
x0 = float(d.get_value(p, KEY))
y0_fixed = d.initial_state(p, c)
parts = set(mode.split("+"))

def kw():
    k = dict(rtol=RTOL, throw=False)
    if "fixed" in parts:
        k["dt"] = 1e-4
    if "direct" in parts:
        k["adjoint"] = diffrax.DirectAdjoint()
    if "fwd" in parts:
        k["adjoint"] = diffrax.ForwardMode()
    if "y0" in parts:
        k["y0"] = y0_fixed
    return k

def own_solve(q):
    """diffrax called directly on the scaled field, with no event (and y0 fixed)."""
    ts = jnp.asarray(dsim.sample_times(0.0, T, 1000.0))
    yh0 = to_scaled(y0_fixed) if "y0" in parts else to_scaled(d.initial_state(q, c))
    ctrl = (diffrax.ConstantStepSize() if "fixed" in parts
            else diffrax.PIDController(rtol=RTOL, atol=RTOL))
    adj = diffrax.RecursiveCheckpointAdjoint()
    ms = 100_000
    if "allckpt" in parts:  # one checkpoint per step: no recomputation in the backward pass
        ms = 20_000; adj = diffrax.RecursiveCheckpointAdjoint(checkpoints=ms)
    if "direct" in parts: adj = diffrax.DirectAdjoint()
    if "fwd" in parts: adj = diffrax.ForwardMode()
    ev = None
    if "event" in parts:
        def stroke(t, y, args, **kwargs):
            return dsim.stroke_margin(args[0], from_scaled(y))
        ev = diffrax.Event(stroke, root_finder=optx.Newton(rtol=1e-10, atol=1e-10))
    sol = diffrax.diffeqsolve(diffrax.ODETerm(scaled_field), diffrax.Tsit5(), 0.0, T,
                              1e-5 if "fixed" in parts else None, yh0, args=(q, c),
                              saveat=diffrax.SaveAt(ts=ts), stepsize_controller=ctrl,
                              adjoint=adj, event=ev, max_steps=ms, throw=False)
    
    ys = from_scaled(sol.ys)
    jax.debug.callback(lambda n: print('num_steps', int(n), flush=True), sol.stats['num_steps'])
    out = jax.vmap(lambda ti, yi: output_channels(q, c, ti, yi, ("l_p", "l_c")))(ts, ys)
    l_p, l_c = out["l_p"], out["l_c"]
    return jnp.mean((l_p - l_c) ** 2)

def loss_x(x):
    q = d.set_value(p, KEY, x)
    if "own" in parts:
        return own_solve(q)
    sol = d.simulate(q, c, T, **kw())
    return jnp.mean((sol.l_p - sol.l_c) ** 2)

t = time.time()
X = jnp.asarray(x0)
if "fwd" in parts:
    L, g = jax.jit(lambda x: jax.jvp(loss_x, (x,), (jnp.ones_like(x),)))(X)
else:
    L, g = jax.jit(jax.value_and_grad(loss_x))(X)
out = {"mode": mode, "T": T, "rtol": RTOL, "flag": "small_while" in os.environ.get("XLA_FLAGS", ""),
       "L": float(L), "g": float(g), "sec": round(time.time() - t, 1)}
if "fd" in parts:
    lj = jax.jit(loss_x); h = 2e-3 * abs(x0)
    cd = lambda h: (float(lj(X + h)) - float(lj(X - h))) / (2 * h)
    out["fd"] = (4 * cd(h) - cd(2 * h)) / 3
print(json.dumps(out), flush=True)

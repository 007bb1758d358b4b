"""`gradients` (run by the `compile` section): the cost of `jax.grad` and of the
forward-mode Jacobian (`jax.jacfwd`, `diffrax.ForwardMode()`) of a 2 s run with respect to
20 parameters, relative to one forward solve, in a fresh worker process."""

from __future__ import annotations

import statistics
import time

from _harness import emit, summary
from _problem import GRAD_KEYS, T_BATCH, grad_theta, jax_setup


def w_gradients(a: dict) -> None:
    """Fresh process.  First: `jax.jit(jax.grad(loss))` first call (the grad compile time).
    Then the forward loss, the forward-mode Jacobian of the residuals and their timings."""
    jax, d, _ = jax_setup()
    import diffrax
    import jax.numpy as jnp
    import numpy as np

    params, command = d.load_params(), d.load_command()
    theta0, with_theta = grad_theta(d, params)

    def residuals(theta, p, c, adjoint=None):
        sol = d.simulate(with_theta(theta, p), c, T_BATCH, throw=False, adjoint=adjoint)
        return (sol.l_p - sol.l_c).reshape(-1)

    def loss(theta, p, c):
        return jnp.mean(residuals(theta, p, c) ** 2)

    def residuals_fwd(theta, p, c):
        return residuals(theta, p, c, adjoint=diffrax.ForwardMode())

    fns = {
        "grad": jax.jit(jax.grad(loss)),
        "forward": jax.jit(loss),
        "jacfwd": jax.jit(jax.jacfwd(residuals_fwd)),
        "forward_fwdmode": jax.jit(residuals_fwd),
    }
    first, out = {}, {}
    for name in ("grad", "forward", "jacfwd", "forward_fwdmode"):
        t = time.perf_counter()
        out[name] = jax.block_until_ready(fns[name](theta0, params, command))
        first[name] = time.perf_counter() - t
        print(f"{name}: first call {first[name]:.2f} s", flush=True)
    runs = {k: [] for k in fns}
    for _ in range(a.get("repeats", 5)):
        for name, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn(theta0, params, command))
            runs[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in runs.items()}
    g = np.asarray(out["grad"])
    J = np.asarray(out["jacfwd"])
    r = np.asarray(out["forward_fwdmode"])
    g_from_J = 2.0 / r.size * (J.T @ r)  # d mean(r^2) / d theta from the Jacobian
    emit(
        "gradients",
        {
            "keys": list(GRAD_KEYS),
            "t1": T_BATCH,
            "rate": 1000.0,
            "n_residuals": int(r.size),
            "jacobian_shape": list(J.shape),
            "loss": float(np.mean(r**2)),
            "first_call_s": first,
            "compile_s": {k: first[k] - med[k] for k in fns},
            "wall_s": {k: summary(v) for k, v in runs.items()},
            "grad_over_forward": med["grad"] / med["forward"],
            "jacfwd_over_forward": med["jacfwd"] / med["forward"],
            "jacfwd_over_forward_fwdmode": med["jacfwd"] / med["forward_fwdmode"],
            "grad_finite": bool(np.all(np.isfinite(g))),
            "jacobian_finite": bool(np.all(np.isfinite(J))),
            "grad_vs_jacobian_rel_diff": float(np.linalg.norm(g - g_from_J) / np.linalg.norm(g)),
        },
    )

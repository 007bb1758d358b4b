"""Experiment 7: can `simulate_batch`'s shared adaptive steps be taken by the project's one
Runge-Kutta step (`ddts_jax.solving._rk.rk_step`, the fixed-step loops' step) instead of
diffrax's `Tsit5().step`?  (Issue 22, "one stepping implementation".)

`BufferRK` wraps diffrax's Tsit5 as a diffrax solver whose `step` is `rk_step` (the pattern
of diffrax's `HalfSolver`), so diffrax's controller, saving and adjoints drive it.  One step
equals `Tsit5().step` to rounding, and the forward solves agree within the tolerance, but
the reverse-mode gradient through the default `RecursiveCheckpointAdjoint` disagrees with
central differences at tight tolerances, while forward mode (`diffrax.ForwardMode`) and
reverse mode with a checkpoint per step are right.  Run:

    python experiments/exp7_shared_step_rk.py --t1 0.2 --rtol 1e-9

prints, for diffrax's Tsit5 and for `BufferRK`, the gradient of the loss of
tests/test_batch.py::test_grad_through_the_batch_matches_central_differences (d/d beta_e of
two members) against Richardson-extrapolated central differences, and the shared steps.
"""

from __future__ import annotations

import argparse

import diffrax
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ddts_jax  # noqa: E402
from ddts_jax.solving._rk import rk_step  # noqa: E402


class BufferRK(diffrax.AbstractAdaptiveSolver, diffrax.AbstractWrappedSolver):
    """`rk_step` as a diffrax solver: the tableau, error estimate and dense output of the
    wrapped FSAL `solver` (e.g. `diffrax.Tsit5()`), stepped by the project's one step
    function, so that `diffrax.diffeqsolve` (its step-size controller, saving, adjoints)
    drives the same stepping code as the fixed-step loops.  The pattern of diffrax's own
    wrapper `HalfSolver`.  ODE terms only (``terms.vf(t, y, args)`` is dy/dt).

    The solver state is the FSAL stage f(t0, y0), computed in `init`; after a jump (only
    with a controller that has jump times) it is computed again."""

    solver: diffrax.AbstractERK

    @property
    def term_structure(self):
        return self.solver.term_structure

    @property
    def interpolation_cls(self):  # pyright: ignore
        return self.solver.interpolation_cls

    @property
    def term_compatible_contr_kwargs(self):
        return self.solver.term_compatible_contr_kwargs

    @property
    def scan_kind(self) -> str:
        """What diffrax's adjoints read from a Runge-Kutta solver (they see the wrapped
        solver's type through `AbstractWrappedSolver`): the stage loop of `rk_step` is a
        plain `lax` loop, with forward and reverse mode, so nothing is to be replaced."""
        return "lax"

    def order(self, terms):
        return self.solver.order(terms)

    def error_order(self, terms):
        return self.solver.error_order(terms)

    def func(self, terms, t0, y0, args):
        return terms.vf(t0, y0, args)

    def init(self, terms, t0, t1, y0, args):
        del t1
        return terms.vf(t0, y0, args)

    def step(self, terms, t0, t1, y0, args, solver_state, made_jump):
        def f(t, y):
            return terms.vf(t, y, args)

        f0 = solver_state
        if made_jump is not False:  # diffrax resolves it to False when there are no jumps
            f0 = jax.lax.cond(made_jump, lambda: f(t0, y0), lambda: f0)
        h = t1 - t0
        out = rk_step(self.solver, f, t0, h, y0, f0, stages=True)
        dense_info = dict(y0=y0, y1=out.y1, k=h * out.ks)
        return out.y1, out.y_error, dense_info, out.f1, diffrax.RESULTS.successful



def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=0.2)
    ap.add_argument("--rtol", type=float, default=1e-9)
    a = ap.parse_args()
    params, command = ddts_jax.load_params(), ddts_jax.load_command()
    betas = jnp.asarray([6.9e8, 4.0e8])
    cases = {
        "diffrax Tsit5, reverse": (diffrax.Tsit5(), None, "grad"),
        "BufferRK, reverse": (BufferRK(diffrax.Tsit5()), None, "grad"),
        "BufferRK, forward mode": (BufferRK(diffrax.Tsit5()), diffrax.ForwardMode(), "jacfwd"),
        "BufferRK, reverse, 3000 checkpoints": (
            BufferRK(diffrax.Tsit5()), diffrax.RecursiveCheckpointAdjoint(checkpoints=3000),
            "grad"),
    }  # fmt: skip
    for name, (solver, adjoint, mode) in cases.items():
        extra = {} if adjoint is None else {"adjoint": adjoint}

        def loss(b, solver=solver, extra=extra):
            ps = jax.vmap(lambda v: ddts_jax.set_value(params, "hydraulics.beta_e", v))(b)
            sol = ddts_jax.simulate_batch(ps, command, a.t1, rate=200.0, rtol=a.rtol,
                                          solver=solver, **extra)  # fmt: skip
            err = jnp.mean((sol.l_p - sol.l_c) ** 2, axis=(1, 2))
            return jnp.sum(err * jnp.asarray([1.0, 2.0])), sol.stats["num_steps"][0]

        f = jax.jit(loss)
        d = (jax.grad if mode == "grad" else jax.jacfwd)(lambda b: loss(b)[0])
        g = np.asarray(jax.jit(d)(betas))

        def central(i, h, f=f):
            return (float(f(betas.at[i].add(h))[0]) - float(f(betas.at[i].add(-h))[0])) / (2 * h)

        h = 2e-3 * np.asarray(betas)
        fd = np.asarray([(4 * central(i, h[i]) - central(i, 2 * h[i])) / 3 for i in range(2)])
        print(f"{name}: steps {int(f(betas)[1])}, gradient {g}, central differences {fd}, "
              f"relative error {np.abs(g - fd) / np.abs(fd)}", flush=True)


if __name__ == "__main__":
    main()

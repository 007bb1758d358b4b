"""Experiment 7: could `simulate_batch`'s shared adaptive steps be taken by the project's own
stage-buffer Runge-Kutta step (the fixed-step loops' step until issue 22, now
`benchmarks/stepper_ab.py`'s `buffer_step`) instead of diffrax's `Tsit5().step`?  (Issue 22,
"one stepping implementation".)  No: the loops now step with diffrax's step instead, and
this experiment shows why.

`BufferRK` wraps diffrax's Tsit5 as a diffrax solver whose `step` is the buffer step (the
pattern of diffrax's `HalfSolver`), so diffrax's controller, saving and adjoints drive it.
One step equals `Tsit5().step` to rounding, and the forward solves agree within the
tolerance, but the reverse-mode gradient through the default `RecursiveCheckpointAdjoint`
disagrees with central differences at tight tolerances, while forward mode
(`diffrax.ForwardMode`) and reverse mode with a checkpoint per step are right.

The cause, printed first: the buffer step's values change in the last bits when it is
evaluated as the primal of `jax.vjp` (the context in which the checkpointed adjoint
recomputes steps in the backward pass), while diffrax's step gives the same bits in both.
A recomputed step that differs from the forward's can take another accept/reject decision
near the tolerance, and the backward pass then follows another step sequence.  Run:

    python experiments/exp7_shared_step_rk.py --t1 0.2 --rtol 1e-9

prints that comparison (one step of the model's vector field), then, for diffrax's Tsit5
and for `BufferRK`, the gradient of the loss of
tests/test_batch.py::test_grad_through_the_batch_matches_central_differences (d/d beta_e of
two members) against Richardson-extrapolated central differences, and the shared steps.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import diffrax
import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import ddts_jax  # noqa: E402
from ddts_jax.model._state import State  # noqa: E402
from ddts_jax.model._vector_field import vector_field  # noqa: E402
from ddts_jax.solving._rk import rk_step  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from stepper_ab import buffer_step  # noqa: E402


class BufferRK(diffrax.AbstractAdaptiveSolver, diffrax.AbstractWrappedSolver):
    """`buffer_step` as a diffrax solver: the tableau, error estimate and dense output of the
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
        solver's type through `AbstractWrappedSolver`): the stage loop of `buffer_step` is a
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
        out, ks = buffer_step(self.solver, f, t0, h, y0, f0, stages=True)
        dense_info = dict(y0=y0, y1=out.y1, k=h * ks)
        return out.y1, out.y_error, dense_info, out.f1, diffrax.RESULTS.successful



def bits_under_vjp(params, command) -> None:
    """One step of the model's scaled vector field by each step function, evaluated plainly
    and as the primal of `jax.vjp`: whether the bits agree, and the largest difference."""
    scale = State.typical_scale().to_flat()

    def field(t, y):
        return vector_field(t, State.from_flat(y * scale), (params, command)).to_flat() / scale

    Y = ddts_jax.initial_state(params, command, 0.0).to_flat() / scale
    for name, step_fn in (("buffer step", buffer_step), ("diffrax's step (rk_step)", rk_step)):

        def step(y, step_fn=step_fn):
            s = step_fn(diffrax.Tsit5(), field, 0.01, 2e-3, y, field(0.01, y))
            return s.y1, s.y_error

        plain = jax.jit(step)(Y)
        primal = jax.jit(lambda y, step=step: jax.vjp(step, y)[0])(Y)
        same = [bool(jnp.array_equal(a, b)) for a, b in zip(plain, primal, strict=True)]
        diff = [float(jnp.max(jnp.abs(a - b))) for a, b in zip(plain, primal, strict=True)]
        print(f"{name}: y1, y_error bit-identical under jax.vjp: {same}; largest differences "
              f"{diff}", flush=True)  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=0.2)
    ap.add_argument("--rtol", type=float, default=1e-9)
    a = ap.parse_args()
    params, command = ddts_jax.load_params(), ddts_jax.load_command()
    bits_under_vjp(params, command)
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

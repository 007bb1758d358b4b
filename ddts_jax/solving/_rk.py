"""The explicit Runge-Kutta step of the fixed-step loops (`fixed_step_batch`, plain and dense
output): diffrax's own, the one `simulate_batch` takes, and the methods by name.

- ``"tsit5"``: `diffrax.Tsit5` (its `tableau`: c, a_lower, b_sol, b_error; its
  `interpolation_cls` for the dense output).  Six new vector fields per step: the seventh
  stage is f at the step end, the next step's first (FSAL).
- ``"rk4"``: the classical Runge-Kutta scheme, which diffrax lacks, written once as a
  `diffrax.ButcherTableau` (`RK4_TABLEAU`) and a `diffrax.AbstractERK` (`RK4`), so that
  `diffrax.diffeqsolve` can use it too.  A fifth, FSAL stage f(t1, y1) (classical RK4's next
  first stage: still four new fields per step) carries an embedded third-order solution
  b^ = (1/6, 1/3, 1/3, 0, 1/6): b_sol - b^ = (0, 0, 0, 1/6, -1/6), so the local error
  estimate is h (k4 - f(t1, y1)) / 6, O(h^4).  Dense output: diffrax's cubic Hermite
  interpolant from the first and last stage (`ThirdOrderHermitePolynomialInterpolation`).

`rk_step` is diffrax's own `solver.step` (the step `diffrax.diffeqsolve` takes in the
shared-step path, `simulate_batch`), called with the FSAL stage carried by the loop: one
stepping implementation for every path (issue 22).  Its stage loop is one of equinox's while
loops, whose kind sets which automatic differentiation works through it (the solver's
`scan_kind`, chosen from a diffrax adjoint by `for_adjoint`, as `diffrax.diffeqsolve` does):

- `diffrax.RecursiveCheckpointAdjoint()` (default): diffrax's default ``"checkpointed"``
  loop, reverse mode (`jax.grad`) only;
- `diffrax.ForwardMode()`: ``"lax"``, forward mode (`jax.jvp`, `jax.jacfwd`) only;
- `diffrax.DirectAdjoint()`: ``"bounded"``, both, at some cost.

The project's own stage buffer (an (S, ...) array contracted with the tableau's rows in a
`lax.fori_loop`, the step before this one) was no faster: CPU time per member-step within a
few per cent of diffrax's step either way (benchmarks/stepper_ab_kinds.json).  And its
primal values change in the last bits under `jax.vjp` / `jax.linearize` (diffrax's stay
bit-identical), which breaks diffrax's checkpointed recomputation at tight tolerances:
experiments/exp7_shared_step_rk.py.
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["DEFAULT_ADJOINT", "RK4", "RK4_TABLEAU", "SOLVERS", "Step", "dense_weights",
           "for_adjoint", "rk_step", "stage_table"]

#: classical RK4 (Kutta 1901) with the FSAL stage and the embedded third-order pair (module
#: docs); diffrax has no classical RK4 to take it from
RK4_TABLEAU = diffrax.ButcherTableau(
    c=np.array([0.5, 0.5, 1.0, 1.0]),
    a_lower=(
        np.array([0.5]),
        np.array([0.0, 0.5]),
        np.array([0.0, 0.0, 1.0]),
        np.array([1.0, 2.0, 2.0, 1.0]) / 6.0,
    ),
    b_sol=np.array([1.0, 2.0, 2.0, 1.0, 0.0]) / 6.0,
    b_error=np.array([0.0, 0.0, 0.0, 1.0, -1.0]) / 6.0,
)


class RK4(diffrax.AbstractERK):
    """The classical fourth-order Runge-Kutta method as a diffrax solver (`RK4_TABLEAU`):
    four vector fields per step (FSAL), an embedded third-order error estimate, cubic
    Hermite dense output."""

    tableau: ClassVar[diffrax.ButcherTableau] = RK4_TABLEAU
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        del terms
        return 4


#: the fixed-step methods by name
SOLVERS: dict[str, diffrax.AbstractERK] = {"tsit5": diffrax.Tsit5(), "rk4": RK4()}


class StageTable(NamedTuple):
    """A tableau as NumPy arrays: S stages, `c` (S,) with c_0 = 0, `a` (S, S) strictly lower,
    `b` (S,) and `e` (S,) (b_error)."""

    S: int
    c: np.ndarray
    a: np.ndarray
    b: np.ndarray
    e: np.ndarray


def stage_table(solver: diffrax.AbstractERK) -> StageTable:
    """`solver.tableau` as a `StageTable`; the fixed-step loops need an FSAL tableau whose
    last stage input is the solution (diffrax's `fsal` and `ssal`)."""
    tab = solver.tableau
    if not (tab.fsal and tab.ssal):
        raise ValueError(f"{type(solver).__name__}: need an FSAL tableau whose last stage is "
                         "the solution")  # fmt: skip
    S = tab.num_stages
    a = np.zeros((S, S))
    for i, row in enumerate(tab.a_lower):
        a[i + 1, : len(row)] = row
    c = np.concatenate([[0.0], np.asarray(tab.c, np.float64)])
    return StageTable(S, c, a, np.asarray(tab.b_sol, np.float64),
                      np.asarray(tab.b_error, np.float64))  # fmt: skip


def dense_weights(solver: diffrax.AbstractERK, theta) -> jax.Array:
    """(m, S) weights w_i(theta) of `solver`'s dense output, y(t0 + theta h) = y0 +
    sum_i w_i(theta) h k_i over the S stage derivatives k_i, at m fractions `theta` of the
    step: diffrax's own interpolant (`solver.interpolation_cls`) evaluated on the unit
    vectors (it is linear in y0, y1 and the stage increments; y1 = y0 + sum_i b_i h k_i)."""
    tab = stage_table(solver)
    eye = jnp.eye(tab.S, dtype=jnp.float64)
    interp = solver.interpolation_cls(t0=0.0, t1=1.0, y0=jnp.zeros(tab.S), y1=jnp.asarray(tab.b),
                                      k=eye)  # fmt: skip
    return jax.vmap(interp.evaluate)(jnp.atleast_1d(jnp.asarray(theta, jnp.float64)))


#: `fixed_step_batch`'s default adjoint (diffrax's default): reverse mode
DEFAULT_ADJOINT = diffrax.RecursiveCheckpointAdjoint()


def for_adjoint(solver: diffrax.AbstractERK, adjoint) -> diffrax.AbstractERK:
    """`solver` with the stage loop that `adjoint` needs (module docs): what
    `diffrax.diffeqsolve` does with its `adjoint` argument for Runge-Kutta solvers."""
    kinds = {diffrax.RecursiveCheckpointAdjoint: None, diffrax.ForwardMode: "lax",
             diffrax.DirectAdjoint: "bounded"}  # fmt: skip
    if type(adjoint) not in kinds:
        raise ValueError("adjoint must be diffrax.RecursiveCheckpointAdjoint() (reverse mode), "
                         "diffrax.ForwardMode() (forward mode) or diffrax.DirectAdjoint() "
                         f"(both), got {adjoint!r}")  # fmt: skip
    return eqx.tree_at(lambda s: s.scan_kind, solver, kinds[type(adjoint)],
                       is_leaf=lambda x: x is None)  # fmt: skip


class Step(NamedTuple):
    """One step's results: `y1` the solution at t + h, `y_error` the embedded local error
    estimate (diffrax's `y_error`), `f1` the vector field at (t + h, y1) (the next step's
    first stage), `y_theta` (m, ...) the dense output at the fractions asked for (or None)."""

    y1: jax.Array
    y_error: jax.Array
    f1: jax.Array
    y_theta: jax.Array | None


def rk_step(solver: diffrax.AbstractERK, f, t, h, y0: jax.Array, f0: jax.Array,
            theta=None) -> Step:  # fmt: skip
    """One step of `solver` (diffrax's `solver.step`, its stage loop as `for_adjoint` set it)
    from (t, y0) to t + h, with f0 = f(t, y0) given (the FSAL solver state, so each step
    evaluates the tableau's new stages only), and the dense output (`dense_weights`,
    diffrax's interpolant) at `theta`: (m,) fractions of the step in [0, 1], or None.
    `f(t, y)` maps an array to an array of its shape."""
    term = diffrax.ODETerm(lambda tt, y, args: f(tt, y))
    y1, y_error, dense, (_, f1), _ = solver.step(term, t, t + h, y0, None,
                                                 (jnp.asarray(False), f0), made_jump=False)
    y_theta = None
    if theta is not None:  # dense["k"]: the (S, ...) stage increments h k_i
        w = dense_weights(solver, theta)
        y_theta = y0[None] + jnp.einsum("mi,i...->m...", w, dense["k"])
    return Step(y1, y_error, f1, y_theta)

"""One explicit Runge-Kutta step for the fixed-step loops (`fixed_step_batch`, plain and
dense output), with every coefficient taken from diffrax's public solver objects.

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

`rk_step` keeps the stage derivatives in a buffer contracted with the tableau's rows.
benchmarks/stepper_ab.py measured it against diffrax's own `Tsit5().step` in the scan and
against running stage sums into a shift register of pending stage inputs (no dynamic index,
no tensordot): by CPU time per member-step the buffer and diffrax's step were alike and the
running sums slower (benchmarks/stepper_ab.json, stepper_ab_quiet.json).  diffrax's step is
not used because its stage loop (equinox's checkpointed while loop, a custom_vjp) has no
forward mode: `jax.jacfwd` through it fails, and the sweep's `--gradients` needs it.
"""

from __future__ import annotations

from typing import ClassVar, NamedTuple

import diffrax
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["RK4", "RK4_TABLEAU", "SOLVERS", "Step", "dense_weights", "rk_step", "stage_table"]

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


class Step(NamedTuple):
    """One step's results: `y1` the solution at t + h, `y_error` the embedded local error
    estimate (diffrax's `y_error`), `f1` the vector field at (t + h, y1) (the next step's
    first stage), `y_theta` (m, ...) the dense output at the fractions asked for (or None),
    `ks` the (S, ...) stage derivatives (with `stages=True`, else None)."""

    y1: jax.Array
    y_error: jax.Array
    f1: jax.Array
    y_theta: jax.Array | None
    ks: jax.Array | None = None


def rk_step(solver: diffrax.AbstractERK, f, t, h: float, y0: jax.Array, f0: jax.Array,
            theta=None, stages: bool = False) -> Step:  # fmt: skip
    """One step of `solver`'s tableau from (t, y0), with f0 = f(t, y0) given (FSAL): the
    stage derivatives in an (S, ...) buffer, each stage input a tableau row contracted with
    it (one vector field in the stage loop); the solution is the last stage's input (the
    tableau's `ssal`), the error estimate `b_error` contracted with the stages, the dense
    output (`dense_weights`, diffrax's interpolant) at `theta`: (m,) fractions of the step in
    [0, 1], or None; `stages`: also return the stage derivatives (`Step.ks`; used by
    experiments/exp7_shared_step_rk.py).  `f(t, y)` maps an array to an array of its shape."""
    tab = stage_table(solver)
    A_, c_, e_ = jnp.asarray(tab.a), jnp.asarray(tab.c), jnp.asarray(tab.e)

    def stage(i, carry):
        ks, _ = carry
        z = y0 + h * jnp.tensordot(A_[i], ks, axes=1)
        return ks.at[i].set(f(t + c_[i] * h, z)), z

    ks0 = jnp.zeros((tab.S,) + y0.shape, y0.dtype).at[0].set(f0)
    ks, y1 = jax.lax.fori_loop(1, tab.S, stage, (ks0, y0))
    y_theta = None
    if theta is not None:
        w = dense_weights(solver, theta)
        y_theta = y0[None] + h * jnp.einsum("mi,i...->m...", w, ks)
    return Step(y1, h * jnp.tensordot(e_, ks, axes=1), ks[-1], y_theta, ks if stages else None)

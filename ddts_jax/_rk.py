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

`rk_step` combines the stages with running sums (each stage derivative, once computed,
added by a fused multiply-add into the pending inputs of the later stages, the error
estimate and the dense-output points): no stage buffer read back by a dynamic index and no
tensordot.  The pending stage inputs are kept as a shift register (the next stage's input
always in row 0), so the stage loop (one vector field in the compiled code, a short compile)
indexes only a small table of coefficients.  benchmarks/stepper_ab.py measures it against a
stage buffer combined with tensordot and against diffrax's own `Tsit5().step`
(benchmarks/stepper_ab.json).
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
    first stage), `y_theta` (m, ...) the dense output at the fractions asked for (or None)."""

    y1: jax.Array
    y_error: jax.Array
    f1: jax.Array
    y_theta: jax.Array | None


def rk_step(solver: diffrax.AbstractERK, f, t, h: float, y0: jax.Array, f0: jax.Array,
            theta=None) -> Step:  # fmt: skip
    """One step of `solver`'s tableau from (t, y0), with f0 = f(t, y0) given (FSAL), by
    running sums (module docs).  `f(t, y)` maps an array to an array of its shape; `theta`:
    (m,) fractions of the step in [0, 1] at which to form the dense output as well."""
    tab = stage_table(solver)
    S = tab.S
    # shift[i, r] = h a[i + 1 + r, i]: what stage i adds to the pending input in row r (the
    # input of stage i + 1 + r); rows past the last stage are padding
    shift = np.zeros((S, S - 1))
    for i in range(S):
        for r in range(S - 1):
            if i + 1 + r < S:
                shift[i, r] = h * tab.a[i + 1 + r, i]
    shift_, c_, e_ = jnp.asarray(shift), jnp.asarray(tab.c * h), jnp.asarray(tab.e * h)
    bshape = (S - 1,) + (1,) * y0.ndim
    pending = y0[None] + shift_[0].reshape(bshape) * f0[None]  # (S - 1, ...)
    err = e_[0] * f0
    dense = None
    if theta is not None:
        w_ = h * dense_weights(solver, theta)  # (m, S)
        wshape = (w_.shape[0],) + (1,) * y0.ndim
        dense = (w_, y0[None] + w_[:, 0].reshape(wshape) * f0[None])

    def stage(i, carry):
        pending, _, err, yth = carry
        z = pending[0]
        k = f(t + c_[i], z)
        nxt = jnp.concatenate([pending[1:], y0[None]], axis=0)
        pending = nxt + shift_[i].reshape(bshape) * k[None]
        err = err + e_[i] * k
        if yth is not None:
            yth = yth + dense[0][:, i].reshape(wshape) * k[None]
        return pending, (z, k), err, yth

    carry0 = (pending, (y0, f0), err, None if dense is None else dense[1])
    _, (y1, f1), err, yth = jax.lax.fori_loop(1, S, stage, carry0)
    return Step(y1, err, f1, yth)

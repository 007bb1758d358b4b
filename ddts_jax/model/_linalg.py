"""Small dense linear algebra written as elementwise arithmetic.

XLA compiles a 3x3 or 6x6 `dot` or a LAPACK `solve` into a kernel of its own, and under
`vmap` into a batched call with per-member overhead; written as broadcasts, products and
sums, the same arithmetic fuses with its neighbours and vectorises across the batch
(benchmarks/vf_cost.py measures the difference).  Short sums (over the six actuators or
three components) go through `small_sum`: additions, not `jnp.sum`, because a reduction is
a kernel of its own on XLA's CPU backend (`benchmarks/vf_cost.json` counts them and times
both forms), with a `jnp.sum` derivative (the additions' transpose would be a `pad` per
term in reverse mode).  Likewise the components of a small array are taken with
`components` (tangents by one `unstack`, transposed to one `stack`) rather than by
indexing, which in reverse mode gives a `pad` of the whole array for every component read
(`tests/test_xla_settings.py` checks that the field's VJP has none;
`benchmarks/xla_cpu_costs.json`, `vjp_over_forward`, measures its cost).
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float


def components(x, axis: int = 0) -> tuple:
    """The slices of `x` along `axis` as a tuple; a tuple or list is returned as it is.

    The values are taken by indexing (the forward computation is the one XLA compiled
    before); the tangents with one `jnp.unstack`, whose reverse-mode
    transpose is one `stack`, where indexing gives one `pad` of the whole of `x` per
    component read."""
    if isinstance(x, (tuple, list)):
        return tuple(x)
    return _components(x, axis % jnp.ndim(x))


@partial(jax.custom_jvp, nondiff_argnums=(1,))
def _components(x, axis):
    return tuple(jax.lax.index_in_dim(x, i, axis, keepdims=False) for i in range(x.shape[axis]))


@_components.defjvp
def _components_jvp(axis, primals, tangents):
    (x,), (dx,) = primals, tangents
    return _components(x, axis), tuple(jnp.unstack(dx, axis=axis))


def entries(M) -> tuple:
    """The entries of a matrix as nested tuples, ``entries(M)[i][k] == M[i, k]`` (taken
    with `components`)."""
    return tuple(components(row, 0) for row in components(M, 0))


@partial(jax.custom_jvp, nondiff_argnums=(1,))
def small_sum(x: Array, axis: int) -> Array:
    """`jnp.sum(x, axis)` for a short axis, written as additions of its slices (module
    docs).  Derivatives are those of `jnp.sum`: the tangent is a reduction, whose
    transpose in reverse mode is a broadcast."""
    axis = axis % x.ndim
    parts = [jax.lax.index_in_dim(x, i, axis, keepdims=False) for i in range(x.shape[axis])]
    return sum(parts[1:], parts[0])


@small_sum.defjvp
def _small_sum_jvp(axis, primals, tangents):
    (x,), (dx,) = primals, tangents
    return small_sum(x, axis), jnp.sum(dx, axis=axis)


def matvec(M: Float[Array, "... m n"], v: Float[Array, "... n"]) -> Float[Array, "... m"]:
    """M @ v over the last two axes."""
    return small_sum(M * v[..., None, :], -1)


def rows_dot(G: Float[Array, "i m"], x) -> Float[Array, " i"]:
    """G @ x for one row per actuator, as a sum of columns (`x`: array or scalars)."""
    cols, xs = components(G, 1), components(x, 0)
    return sum(c * xj for c, xj in zip(cols, xs, strict=True))


def rows_weighted_sum(w: Float[Array, " i"], G: Float[Array, "i m"]) -> Float[Array, " m"]:
    """G^T w = sum_i w_i G_i, written as additions over the actuators (module docs)."""
    return small_sum(w[:, None] * G, 0)


def gram(w: Float[Array, " i"], G: Float[Array, "i n"]) -> Float[Array, "n n"]:
    """sum_i w_i G_i^T G_i for the rows G_i of G."""
    return jnp.sum(w[:, None, None] * G[:, :, None] * G[:, None, :], axis=0)


def cho_solve_spd(S, b: Float[Array, " n"]) -> Float[Array, " n"]:
    """Solve S x = b for a small symmetric positive-definite S (unrolled Cholesky).

    `S` is an (n, n) array or nested lists of scalars; only its lower triangle (S[i][j],
    j <= i) is read.  The loops run at trace time over the (static) size, so the result is
    straight-line elementwise code.

    Derivatives are those of the solution, not of the factorization: the tangent solves
    S dx = db - dS x with the same factor (`_spd_solve_jvp`), so neither forward nor
    reverse mode differentiates through the Cholesky recursion (the field's reverse-mode
    cost: `benchmarks/xla_cpu_costs.json`, `vjp_over_forward`).
    """
    n = b.shape[-1]
    if hasattr(S, "shape"):
        S = entries(S)
    lower = tuple(tuple(S[i][j] for j in range(i + 1)) for i in range(n))
    return _spd_solve(lower, b)


def _cholesky(S) -> list:
    """The lower Cholesky factor (nested lists of scalars) of S given by its lower rows."""
    n = len(S)
    L = [[None] * n for _ in range(n)]
    for j in range(n):
        acc = S[j][j]
        for k in range(j):
            acc = acc - L[j][k] * L[j][k]
        L[j][j] = jnp.sqrt(acc)
        inv = 1.0 / L[j][j]
        for i in range(j + 1, n):
            acc = S[i][j]
            for k in range(j):
                acc = acc - L[i][k] * L[j][k]
            L[i][j] = acc * inv
    return L


def _substitute(L, b) -> list:
    """x with L L^T x = b (b: n scalars), by forward and back substitution."""
    n = len(b)
    z = [None] * n
    for i in range(n):
        acc = b[i]
        for k in range(i):
            acc = acc - L[i][k] * z[k]
        z[i] = acc / L[i][i]
    x = [None] * n
    for i in reversed(range(n)):
        acc = z[i]
        for k in range(i + 1, n):
            acc = acc - L[k][i] * x[k]
        x[i] = acc / L[i][i]
    return x


@jax.custom_jvp
def _spd_solve(S, b):
    return jnp.stack(_substitute(_cholesky(S), components(b)))


@_spd_solve.defjvp
def _spd_solve_jvp(primals, tangents):
    (S, b), (dS, db) = primals, tangents
    L = _cholesky(S)
    x = _substitute(L, components(b))
    n = len(x)
    dbc = tuple(jnp.unstack(db, axis=0))  # a tangent: unstack (transposed to one stack)

    def dS_ij(i, j):  # the symmetric tangent from its lower triangle
        return dS[i][j] if j <= i else dS[j][i]

    rhs = [dbc[i] - sum(dS_ij(i, j) * x[j] for j in range(n)) for i in range(n)]
    return jnp.stack(x), jnp.stack(_substitute(L, rhs))

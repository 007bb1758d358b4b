"""The Gauss-Newton (Levenberg-Marquardt) drive update on the nonlinear model.

The drive is the cubic spline of its knot values v (`SplineMap`), the residual the weighted
pose error e(v) = w (r - y(v)) on the knot grid.  A full Gauss-Newton step needs J^T, and
reverse mode through the diffrax solve costs many forward solves, against about one per
tangent for a batch of forward-mode JVPs (`benchmarks/drive_ad_cost.json`).  So the step is taken in a subspace whose Jacobian costs one batched JVP:

    d_{k+1} = d_k + D c,   c = argmin |e - (w J) D c|^2 + lambda |diag(M^T M)^(1/2) c|^2,

with the columns of D the FRF correction K (r - y_k) (`FRFInverse`, the preconditioner: the
directions the linear model says fix the error) cut into smooth time windows, one column per
iterated axis and window, plus the previous step of each axis.  With one window and no memory
this is the FRF step with a least-squares step length; the windows and axes let the true
Jacobian correct the linear model's gain and cross-coupling where the nonlinear model departs
from it.  lambda is adapted as in Levenberg-Marquardt: a step that does not lower the error
is retried with a larger lambda.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model._params import Params
from ..solving._simulate import simulate
from ._grid import SplineMap


def windows(t: np.ndarray, count: int) -> np.ndarray:
    """A smooth partition of unity (count, n) on the times t: cosine-squared bumps with
    centres spread evenly over [t_0, t_end]."""
    n = t.size
    if count <= 1:
        return np.ones((1, n))
    centres = np.linspace(t[0], t[-1], count)
    width = centres[1] - centres[0]
    x = np.clip(np.abs(t[None, :] - centres[:, None]) / width, 0.0, 1.0)
    b = np.cos(0.5 * np.pi * x) ** 2
    return b / b.sum(axis=0, keepdims=True)


def directions(correction: np.ndarray, axes: tuple[int, ...], bumps: np.ndarray,
               previous: np.ndarray | None) -> np.ndarray:
    """The subspace (K, n, 6): the FRF correction per axis and window, plus the previous
    step per axis (when it is not zero)."""
    out = []
    for a in axes:
        for b in bumps:
            d = np.zeros_like(correction)
            d[:, a] = b * correction[:, a]
            out.append(d)
        if previous is not None and np.any(previous[:, a] != 0):
            d = np.zeros_like(correction)
            d[:, a] = previous[:, a]
            out.append(d)
    return np.stack(out)


@eqx.filter_jit
def _response_and_tangents(params: Params, spline: SplineMap, external, values, tangents,
                           t1: float, rate: float, rtol: float, max_steps: int):
    def pose(v):
        cmd = spline.command(v, external)
        sol = simulate(params, cmd, t1, rate=rate, rtol=rtol, throw=False, max_steps=max_steps,
                       adjoint=diffrax.ForwardMode())  # fmt: skip
        return sol.pose

    def one(dv):
        return jax.jvp(pose, (values,), (dv,))

    y, dy = jax.vmap(one)(tangents)
    return y[0], dy


def response_and_jacobian(params, spline, external, values, tangents, t1, rate, rtol,
                          max_steps):
    """The pose response (n, 6) on the knot grid and its derivatives along the `tangents`
    (K, n, 6) -> (K, n, 6), in one batched forward-mode solve."""
    y, dy = _response_and_tangents(params, spline, external, jnp.asarray(values),
                                   jnp.asarray(tangents), float(t1), float(rate), float(rtol),
                                   int(max_steps))  # fmt: skip
    return np.asarray(y), np.asarray(dy)


def lm_coefficients(M: np.ndarray, e: np.ndarray, lam: float) -> np.ndarray:
    """argmin |e - M c|^2 + lam |diag(M^T M)^(1/2) c|^2 (M: (N, K), e: (N,))."""
    H = M.T @ M
    g = M.T @ e
    d = np.diag(H).copy()
    d[d <= 0] = 1.0
    return np.linalg.lstsq(H + lam * np.diag(d), g, rcond=None)[0]

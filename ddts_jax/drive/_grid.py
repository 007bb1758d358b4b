"""The drive's time grid and its spline: knots on a uniform grid, sampled targets, and the
cubic spline of `TableCommand` written as a linear map of the knot values (for autodiff).

A drive is a pose history on the uniform knot grid t_i = i h, i = 0 ... N-1 (h the knot
spacing, t_{N-1} = t1), replayed by `TableCommand` (scipy `CubicSpline`, not-a-knot ends).
The spline coefficients are linear in the knot values, so `SplineMap` precomputes the
matrix once (host side, scipy applied to the identity) and `SplineMap.command(values)`
builds the same `TableCommand` inside `jit`/`grad`.  The drive written to a CSV file holds
exactly the knot values, so `TableCommand.from_samples` on the file gives the same spline
(to round-off): what was optimised is what is replayed.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import InputError
from ..model._commands import POSE_NAMES, AbstractCommand, ExternalLoad, TableCommand


def knot_grid(t1: float, knot_spacing: float) -> np.ndarray:
    """Uniform knots 0, h, ..., t1 with h the largest spacing <= `knot_spacing` that divides
    t1 (so that the last knot is t1 exactly)."""
    if not t1 > 0:
        raise ValueError(f"t1 must be positive, got {t1}")
    if not knot_spacing > 0:
        raise ValueError(f"knot_spacing must be positive, got {knot_spacing}")
    n = max(4, int(np.ceil(t1 / knot_spacing - 1e-9)) + 1)
    return np.linspace(0.0, float(t1), n)


def sample_command(command: AbstractCommand, t: np.ndarray) -> np.ndarray:
    """Poses (n, 6) of `command` at the times `t` (host side)."""
    import jax

    return np.asarray(jax.vmap(command.pose)(jnp.asarray(t, dtype=jnp.float64)))


def sample_command_derivatives(command: AbstractCommand, t: np.ndarray):
    """(pose, rate, acceleration), each (n, 6), of `command` at the times `t`."""
    import jax

    out = jax.vmap(command.trajectory)(jnp.asarray(t, dtype=jnp.float64))
    return tuple(np.asarray(a) for a in out)


def table_command(t: np.ndarray, values: np.ndarray,
                  external: ExternalLoad | None = None) -> TableCommand:
    """The `TableCommand` replaying knot values (n, 6) at knot times (n,) (host side)."""
    return TableCommand.from_samples(t, values, external)


class SplineMap(eqx.Module):
    """The cubic-spline coefficients of `TableCommand` as a linear map of the knot values.

    `matrix[k, i, j]` is coefficient k of interval i per unit value at knot j, so
    `coeffs = einsum("kij,jd->kid", matrix, values)`; identical to scipy's `CubicSpline`
    (not-a-knot) up to round-off.
    """

    knots: Float[Array, " n"]
    matrix: Float[Array, "4 n1 n"]

    @classmethod
    def build(cls, t: np.ndarray) -> SplineMap:
        from scipy.interpolate import CubicSpline

        t = np.asarray(t, dtype=np.float64)
        m = CubicSpline(t, np.eye(t.size), axis=0).c  # (4, n-1, n)
        return cls(knots=jnp.asarray(t), matrix=jnp.asarray(m))

    def command(self, values: Float[Array, "n 6"],
                external: ExternalLoad | None = None) -> TableCommand:
        coeffs = jnp.einsum("kij,jd->kid", self.matrix, values)
        return TableCommand(knots=self.knots, coeffs=coeffs,
                            external=external if external is not None else ExternalLoad.none())


def error_weights(t: np.ndarray, settle: float) -> np.ndarray:
    """Weight of the error in the update: 0 before settle/2, a half-cosine ramp to 1 at
    `settle`, 1 after (all 1 for settle = 0)."""
    if settle <= 0:
        return np.ones_like(t)
    x = np.clip((t - 0.5 * settle) / (0.5 * settle), 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * x))


def axes_indices(axes) -> tuple[int, ...]:
    """The pose indices (0..5) of `axes` (names of `POSE_NAMES`; None: all six), sorted;
    `InputError` for an unknown name."""
    if axes is None:
        return tuple(range(6))
    names = [axes] if isinstance(axes, str) else list(axes)
    if not names:
        raise InputError(argument="axes", value=axes, what="must name at least one of " + ", ".join(POSE_NAMES))
    out = []
    for a in names:
        if a not in POSE_NAMES:
            raise InputError(argument="axes", value=a, what=f"unknown axis; use {', '.join(POSE_NAMES)}")
        out.append(POSE_NAMES.index(a))
    return tuple(sorted(set(out)))


def to_knots(e: np.ndarray, t: np.ndarray, tk: np.ndarray) -> np.ndarray:
    e = np.where(np.isfinite(e), e, 0.0)
    return np.stack([np.interp(tk, t, e[:, j]) for j in range(6)], axis=1)

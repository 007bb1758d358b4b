"""The vector field as the solvers see it: a flat, scaled state and a field run as its own
XLA computation.  Two performance devices, kept here so that the solves only call
`scaled_field`, `to_scaled` and `from_scaled`.

1. **Flat scaled state.**  The solver integrates the flat 90-vector (`State.to_flat`)
   divided by each state's typical magnitude (`State.typical_scale`): one array instead of
   15 pytree leaves, so each Runge-Kutta stage combination is one kernel rather than
   fifteen, and one `atol` means `atol` times each state's magnitude.  Measurement:
   `benchmarks/README.md`, "Solver state".
2. **Field in its own computation.**  The field is the branch of a `lax.cond` taken for every
   finite t (the other branch returns NaN, as the field itself would).  All buffers of that
   computation are `State` leaves of at most 512 bytes, which XLA's CPU runtime runs kernel
   after kernel on the calling thread, instead of scheduling them over its thread pool as it
   does for computations with larger buffers (the 720-byte flat state).  Measurement:
   `benchmarks/xla_cpu_costs.json` (`vector_field`: `pytree_state` against `flat_state`)
   and `benchmarks/results.json` (`trajectory`); method in `benchmarks/README.md`, "XLA's
   CPU runtime and small buffers".  Under `vmap` the predicate is batched, the cond becomes
   a select and changes nothing.  Derivatives use the plain field (custom JVP): the
   transposed cond made reverse mode slower (same README section).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..model._state import State
from ..model._vector_field import vector_field

__all__ = ["field_own_computation", "from_scaled", "scaled_field", "state_scale", "to_scaled"]


def state_scale() -> jax.Array:
    """(90,) typical magnitudes of the flat state."""
    return State.typical_scale().to_flat()


def to_scaled(y: State) -> jax.Array:
    """`State` (any leading batch axes) -> flat scaled vector (..., 90)."""
    return y.to_flat() / state_scale()


def from_scaled(yh: jax.Array) -> State:
    """Flat scaled vector (..., 90) -> `State`."""
    return State.from_flat(yh * state_scale())


def _nan_field(t, y: State, args) -> State:
    return jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), y)


@jax.custom_jvp
def field_own_computation(t, y: State, args) -> State:
    """`vector_field`, evaluated as a separate XLA computation (module docs, item 2)."""
    return jax.lax.cond(jnp.isfinite(t), vector_field, _nan_field, t, y, args)


@field_own_computation.defjvp
def _field_own_computation_jvp(primals, tangents):
    return jax.jvp(vector_field, primals, tangents)


def scaled_field(t, yh, args):
    """The right-hand side of the scaled flat state: diffrax's `f(t, y, args)` with
    `args = (params, command)`."""
    return field_own_computation(t, from_scaled(yh), args).to_flat() / state_scale()

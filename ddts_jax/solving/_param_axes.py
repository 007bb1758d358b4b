"""Which leaves of a batch of `Params` carry the batch axis (`fixed_step_batch(param_axes=...)`).

A batch built by `jax.vmap` over some varied keys (`set_value` inside `vmap`) holds every
leaf B times, although only the varied keys differ between members; vmapping the vector
field over such copies costs transposes and copies of values that are the same for every
member (e.g. r_a as (B, 6, 3)).  A `param_axes` pytree (the structure of `Params`, leaves 0
for batched and None for shared) lets the batched loops take the shared leaves once:

- `varied_axes(params, keys)`: 0 at the leaves of the dotted `keys` (what a sweep varies:
  `set_value` replaces exactly that leaf), None elsewhere;
- `split_shared(batch)`: on the host, a concrete batch reduced to its varying leaves: the
  leaves whose B rows are all equal (bit for bit) become one unbatched value.
"""

from __future__ import annotations

from collections.abc import Sequence

import equinox as eqx
import jax
import numpy as np

from ..model._params import Params
from ..model._schema import split_key

__all__ = ["split_shared", "varied_axes"]


def varied_axes(params: Params, keys: Sequence[str]):
    """The `param_axes` of a batch in which only the dotted `keys` vary: a pytree like
    `params` with 0 at those keys' leaves and None at every other leaf."""
    marks = jax.tree.map(lambda _: 1, params)
    sections = [split_key(k) for k in keys]
    if sections:
        marks = eqx.tree_at(lambda p: [getattr(getattr(p, s), n) for s, n in sections], marks,
                            [0] * len(sections))  # fmt: skip
    return jax.tree.map(lambda m: 0 if m == 0 else None, marks)


def split_shared(batch: Params):
    """(params, param_axes) of a concrete batch (every leaf with leading axis B, host or
    device arrays, not traced): a leaf whose B rows are all equal is kept once, without
    the batch axis (axis None); the others are kept as they are (axis 0)."""

    def same(x):
        a = np.asarray(x)
        if a.ndim == 0:
            raise ValueError("split_shared: every leaf needs a leading batch axis")
        # bitwise equality (NaN rows equal to NaN rows, -0.0 kept apart from 0.0)
        b = a.view(np.uint8).reshape(a.shape[0], -1) if a.dtype != object else a
        return bool(np.all(b == b[:1]))

    flags = jax.tree.map(same, batch)
    params = jax.tree.map(lambda x, s: x[0] if s else x, batch, flags)
    axes = jax.tree.map(lambda s: None if s else 0, flags)
    return params, axes

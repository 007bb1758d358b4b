"""Perturbed facilities: the batch a drive is checked on (and, with `robust`, optimised on).

`perturbed_facilities` gives the 2^k corners of +-`rel` on k keys (default beta_e, K_c and
F_f off by 5 %): for a drive that is nearly linear in the parameters the worst facility of a
box is one of its corners.  `batch_response` simulates one command on a batch of facilities
in one `jax.vmap`; `batch_solutions` gives each member's response, status and failure
time, for the limits and the status checks of `iterate(robust=True)`.
"""

from __future__ import annotations

import itertools
import types
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model._params import Params, get_value, set_value
from ..solving._simulate import simulate

#: the keys perturbed by default, and by how much.
ROBUST_KEYS = ("hydraulics.beta_e", "hydraulics.K_c", "friction.F_f")
ROBUST_REL = 0.05


def perturbed_facilities(params: Params, keys: Sequence[str] = ROBUST_KEYS,
                         rel: float = ROBUST_REL) -> tuple[Params, np.ndarray]:
    """The corners of the box value * (1 +- rel) on `keys` as one batched `Params` (leading
    axis 2^k) and the factors (2^k, k) applied."""
    if not keys:
        raise ValueError("keys must name at least one parameter")
    if not 0 < rel < 1:
        raise ValueError(f"rel must be in (0, 1), got {rel}")
    factors = np.array(list(itertools.product((1 - rel, 1 + rel), repeat=len(keys))))
    members = []
    for row in factors:
        p = params
        for key, fac in zip(keys, row, strict=True):
            p = set_value(p, key, float(get_value(params, key)) * float(fac))
        members.append(p)
    batch = jax.tree.map(lambda *xs: jnp.stack(xs) if eqx.is_array(xs[0]) else xs[0], *members)
    return batch, factors


@eqx.filter_jit
def _batch(batch: Params, command, t1: float, rate: float, rtol: float, max_steps: int):
    def one(p):
        s = simulate(p, command, t1, rate=rate, rtol=rtol, throw=False, max_steps=max_steps)
        return s.t, s.pose, s.l_p, s.ldot_p, s.dp, s.valid, s.status, s.t_end

    return jax.vmap(one)(batch)


def batch_solutions(batch: Params, command, t1: float, rate: float, rtol: float = 1e-6,
                    max_steps: int = 100_000) -> list[types.SimpleNamespace]:
    """`command` on each facility of `batch` (one vmapped solve): per facility a namespace
    with the `Solution` fields the limits and the error need (t, pose, l_p, ldot_p, dp,
    valid, status, t_end), NumPy arrays."""
    out = _batch(batch, command, float(t1), float(rate), float(rtol), int(max_steps))
    names = ("t", "pose", "l_p", "ldot_p", "dp", "valid", "status", "t_end")
    arrays = [np.asarray(a) for a in out]
    return [types.SimpleNamespace(**{n: a[i] for n, a in zip(names, arrays, strict=True)})
            for i in range(arrays[0].shape[0])]


def batch_response(batch: Params, command, t1: float, rate: float, rtol: float = 1e-6,
                   max_steps: int = 100_000):
    """Pose (B, n, 6), status (B,) and t_end (B,) of `command` on each facility of `batch`."""
    sols = batch_solutions(batch, command, t1, rate, rtol, max_steps)
    return (np.stack([s.pose for s in sols]), np.stack([s.status for s in sols]),
            np.stack([s.t_end for s in sols]))

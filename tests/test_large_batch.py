"""Batches larger than 16,384 members under `jit(vmap(...))` agree with unbatched calls.

jaxlib 0.10.2 miscompiles, on CPU, a `jit(vmap(...))` of a matrix-vector product followed by a
reduction once the batch exceeds 16,384 members in float64 (upstream JAX issue 39103; the
pyproject excludes that release).  These tests run the project's own batched computations at
B = 16,385 (one past the limit) under `jit(vmap)` and compare every member with the same
function applied to one member at a time (`jax.lax.map`: a scan of unbatched calls in one
compiled program) and, for a few members including the last ones, with separate unbatched
calls (leg lengths, metrics).  Only the cheap per-member functions are exercised (vector
field, leg lengths, sweep metrics), no ODE solves.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax
from ddts_jax.model._params import set_value
from ddts_jax.model._state import State
from ddts_jax.solving._metrics import BUILTIN_METRICS, MetricSet
from ddts_jax.solving._simulate import Solution

B = 16_385  # one past the 16,384 members where jaxlib 0.10.2 goes wrong
#: members also checked by separate eager calls: the first, some in the middle, the last ones
SPOT = (0, 1, 8191, 16_383, 16_384)


def _leaves_close(batched, reference, rtol=1e-11, what=""):
    for a, b in zip(jax.tree.leaves(batched), jax.tree.leaves(reference)):
        a, b = np.asarray(a), np.asarray(b)
        assert a.shape == b.shape
        scale = np.max(np.abs(b), axis=0, keepdims=True) + 1e-300
        err = np.abs(a - b) / scale
        worst = np.unravel_index(int(np.argmax(err)), err.shape)
        assert err.max() <= rtol, f"{what}: member {worst[0]} differs by {err.max():.3g} (rel)"


@pytest.fixture(scope="module")
def states(y0):
    """B states about the equilibrium: every state perturbed by up to 1e-3 of its typical
    magnitude (so the rates, pressures and servo states are all non-trivial)."""
    rng = np.random.default_rng(7)
    scale = np.asarray(State.typical_scale().to_flat())
    x = np.asarray(y0.to_flat())[None] + 1e-3 * scale * rng.uniform(-1, 1, (B, 90))
    return jnp.asarray(x)


def test_vector_field_batch_of_16385(params, command, states):
    """vector_field vmapped over the state, the time and two parameters (as a sweep chunk)."""
    t = jnp.linspace(0.0, 2.0, B)
    beta = jnp.linspace(4e8, 9e8, B)
    k_c = jnp.linspace(0.5, 2.0, B) * float(params.hydraulics.K_c)

    def f(ti, x, b, kc):
        p = set_value(set_value(params, "hydraulics.beta_e", b), "hydraulics.K_c", kc)
        return ddts_jax.vector_field(ti, State.from_flat(x), (p, command)).to_flat()

    batched = jax.jit(jax.vmap(f))(t, states, beta, k_c)
    one_by_one = jax.jit(lambda *a: jax.lax.map(lambda z: f(*z), a))(t, states, beta, k_c)
    assert np.all(np.isfinite(np.asarray(batched)))
    _leaves_close(batched, one_by_one, what="vector_field")


def test_actuator_lengths_batch_of_16385(params):
    """Leg lengths of B poses (a workspace grid), vmapped and under jit."""
    rng = np.random.default_rng(3)
    poses = jnp.asarray(rng.uniform(-1, 1, (B, 6)) * np.array([0.1, 0.1, 0.1, 0.05, 0.05, 0.05]))
    poses = poses.at[:, 0].add(float(ddts_jax.load_command().pose(0.0)[0]))

    def f(pose):
        return ddts_jax.actuator_lengths(params, pose)

    batched = jax.jit(jax.vmap(f))(poses)
    one_by_one = jax.jit(lambda p: jax.lax.map(f, p))(poses)
    _leaves_close(batched, one_by_one, rtol=1e-14, what="actuator_lengths")
    for i in SPOT:
        np.testing.assert_allclose(batched[i], jax.jit(f)(poses[i]), rtol=1e-14)


def test_sweep_metrics_batch_of_16385(params):
    """The sweep's built-in metrics (`_metrics.MetricSet`, folded over each Solution's
    samples) of B synthetic solutions."""
    n_t = 8
    rng = np.random.default_rng(11)
    l0 = float(params.actuator.l_0) + 0.5 * float(params.actuator.l_pm)

    def arr(*shape, scale=1.0, offset=0.0):
        return jnp.asarray(offset + scale * rng.standard_normal(shape))

    flat = arr(B, n_t, 90, scale=1e-3)
    p1, p2 = arr(B, n_t, 6, scale=1e6), arr(B, n_t, 6, scale=1e6)
    sols = Solution(
        t=jnp.broadcast_to(jnp.linspace(0.0, 2.0, n_t), (B, n_t)),
        pose=arr(B, n_t, 6, scale=1e-2), cmd_pose=arr(B, n_t, 6, scale=1e-2),
        l_p=arr(B, n_t, 6, scale=1e-3, offset=l0), ldot_p=arr(B, n_t, 6, scale=1e-2),
        l_c=arr(B, n_t, 6, scale=1e-3, offset=l0), p1=p1, p2=p2, dp=p1 - p2,
        state=State.from_flat(flat), valid=jnp.asarray(rng.uniform(size=(B, n_t)) < 0.9),
        status=jnp.zeros(B, jnp.int32), t_end=jnp.full(B, 2.0), stats={},
    )  # fmt: skip
    def f(sol):
        m = MetricSet().of_solution(params, sol, 0.5)
        return jnp.stack([m[k] for k in BUILTIN_METRICS])

    batched = jax.jit(jax.vmap(f))(sols)
    one_by_one = jax.jit(lambda s: jax.lax.map(f, s))(sols)
    assert batched.shape == (B, len(BUILTIN_METRICS))
    _leaves_close(batched, one_by_one, rtol=1e-13, what="sweep metrics")
    for i in SPOT:
        one = jax.tree.map(lambda a, i=i: a[i], sols)
        np.testing.assert_allclose(batched[i], jax.jit(f)(one), rtol=1e-13)

"""`simulate_batch` (one shared step for B members) against `jax.vmap(simulate)` (one
adaptive step per member, a root-found stroke event): the same trajectories to within the
solver's own accuracy, failures isolated to their member, and gradients against central
differences.  Horizons are short and every test reuses one of three compiled solves."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax
from ddts_jax import simulate_batch
from ddts_jax.solving._status import Status

STATUS_NONFINITE, STATUS_OK, STATUS_STROKE = Status.NONFINITE, Status.OK, Status.STROKE

T = 0.3
# the default tolerance keeps leg lengths within ~1e-8 m of a tight reference
# (benchmarks/solver_choice.py); two solves with different step sequences agree to a few
# times that
L_TOL = 1e-7


def _member(tree, i):
    return jax.tree.map(lambda x: x[i], tree)


@pytest.fixture(scope="module")
def stroke_lpm(params, command):
    """A stroke l_pm that the sine command's longest leg crosses mid-run (about 0.13 s),
    from a start inside it."""
    sol = ddts_jax.simulate(params, command, T, throw=False)
    return float(np.nanmax(np.asarray(sol.l_p))) - float(params.actuator.l_0) - 0.005


@pytest.fixture(scope="module")
def failing_batch(params, command, stroke_lpm):
    """Five members with the shared sine command: ok, leaves the stroke mid-run,
    non-finite initial state, ok (other bulk modulus), starts outside the stroke."""
    lpm = float(params.actuator.l_pm)
    ps = jax.vmap(
        lambda lp, b: ddts_jax.set_value(ddts_jax.set_value(params, "actuator.l_pm", lp),
                                         "hydraulics.beta_e", b)
    )(jnp.asarray([lpm, stroke_lpm, lpm, lpm, 0.6]),
      jnp.asarray([6.9e8, 6.9e8, 6.9e8, 6.0e8, 6.9e8]))  # fmt: skip
    y0 = jax.vmap(ddts_jax.initial_state, in_axes=(0, None))(ps, command)
    y0 = eqx.tree_at(lambda s: s.p1, y0, y0.p1.at[2, 0].set(jnp.nan))
    return ps, y0, simulate_batch(ps, command, T, y0=y0)


def test_batched_commands_match_vmapped_simulate(params, command):
    """Members differing in parameters *and* commands (batched_command=True) follow the
    per-member adaptive solutions to the solver's accuracy."""
    values = jnp.asarray([[6.9e8, 1.0], [5.5e8, 0.6], [8.0e8, 1.3]])

    def make(v):
        p = ddts_jax.set_value(params, "hydraulics.beta_e", v[0])
        c = eqx.tree_at(lambda c: c.delta, command, command.delta * v[1])
        return p, c

    ps, cs = jax.vmap(make)(values)
    batch = simulate_batch(ps, cs, T, batched_command=True)
    ref = jax.vmap(lambda p, c: ddts_jax.simulate(p, c, T, throw=False))(ps, cs)
    tight = jax.vmap(lambda p, c: ddts_jax.simulate(p, c, T, rtol=1e-10, throw=False))(ps, cs)
    np.testing.assert_array_equal(np.asarray(batch.status), [STATUS_OK] * 3)
    np.testing.assert_array_equal(np.asarray(ref.status), [STATUS_OK] * 3)
    assert batch.l_p.shape == ref.l_p.shape == (3, 301, 6)
    assert batch.t.shape == (3, 301) and np.all(np.asarray(batch.valid))
    # as accurate as the per-member solves, measured against a tight reference
    for name in ("l_p", "p1", "q_e"):
        get = (lambda s, n=name: getattr(s.state, n)) if name == "q_e" else (
            lambda s, n=name: getattr(s, n))
        e_batch = float(jnp.max(jnp.abs(get(batch) - get(tight))))
        e_vmap = float(jnp.max(jnp.abs(get(ref) - get(tight))))
        print(f"{name}: error of simulate_batch {e_batch:.2e}, of vmap(simulate) {e_vmap:.2e}")
        assert e_batch <= 1.5 * e_vmap
    assert float(jnp.max(jnp.abs(batch.l_p - ref.l_p))) < L_TOL
    print(f"shared steps {int(batch.stats['num_steps'][0])}, per member "
          f"{np.asarray(ref.stats['num_steps'])}")
    # the members really differ (the test would pass trivially otherwise)
    assert float(jnp.max(jnp.abs(batch.l_p[0] - batch.l_p[1]))) > 1e-3
    # the commands are per member
    np.testing.assert_allclose(np.asarray(batch.l_c), np.asarray(ref.l_c), rtol=0, atol=1e-12)
    # one shared step sequence at least as fine as the finest member's
    assert int(batch.stats["num_steps"][0]) >= int(jnp.max(ref.stats["num_accepted_steps"]))


def test_failures_stay_in_their_member(params, command, failing_batch, stroke_lpm):
    ps, y0, sol = failing_batch
    status = np.asarray(sol.status)
    t_end = np.asarray(sol.t_end)
    print("status", status, "t_end", t_end)
    np.testing.assert_array_equal(
        status, [STATUS_OK, STATUS_STROKE, STATUS_NONFINITE, STATUS_OK, STATUS_STROKE])
    assert t_end[0] == t_end[3] == pytest.approx(T)
    assert t_end[2] == 0.0 and t_end[4] == 0.0
    # the stroke crossing: as located by simulate's root finder, to ~ the tolerance in s
    single = ddts_jax.simulate(_member(ps, 1), command, T, throw=False)
    assert int(single.status) == STATUS_STROKE
    print(f"stroke member: t_end {t_end[1]:.7f} s, simulate's event {float(single.t_end):.7f} s")
    assert 0.05 < t_end[1] < T - 0.05
    assert abs(t_end[1] - float(single.t_end)) < 2e-5
    valid = np.asarray(sol.valid)
    np.testing.assert_array_equal(valid[1], np.asarray(sol.t[1]) <= t_end[1])
    l_p = np.asarray(sol.l_p)
    assert np.all(np.isnan(l_p[1][~valid[1]])) and np.all(np.isfinite(l_p[1][valid[1]]))
    assert np.all(np.isfinite(l_p[[0, 3]]))
    # before it failed it followed the per-member solution
    k = valid[1]
    assert np.abs(l_p[1][k] - np.asarray(single.l_p)[k]).max() < L_TOL
    # the healthy members: as in a batch of their own, and as simulated alone
    alone = simulate_batch(_member(ps, jnp.asarray([0, 3])), command, T)
    assert float(jnp.max(jnp.abs(alone.l_p - sol.l_p[jnp.asarray([0, 3])]))) < L_TOL
    for i in (0, 3):
        ref = ddts_jax.simulate(_member(ps, i), command, T, throw=False)
        assert float(jnp.max(jnp.abs(ref.l_p - sol.l_p[i]))) < L_TOL


def test_chunks_give_the_same_members(command, failing_batch):
    """chunk=2 splits the five members into three shared solves (the last padded): the same
    statuses and, within the tolerance, the same trajectories as one solve; the healthy
    members no longer share a solve with the stroke failure."""
    ps, y0, whole = failing_batch
    chunked = simulate_batch(ps, command, T, y0=y0, chunk=2)
    np.testing.assert_array_equal(np.asarray(chunked.status), np.asarray(whole.status))
    assert chunked.l_p.shape == whole.l_p.shape
    np.testing.assert_array_equal(np.asarray(chunked.valid), np.asarray(whole.valid))
    ok = np.asarray(whole.valid)
    assert np.abs(np.asarray(chunked.l_p - whole.l_p))[ok].max() < L_TOL
    assert abs(float(chunked.t_end[1]) - float(whole.t_end[1])) < 2e-5
    steps = np.asarray(chunked.stats["num_steps"])
    assert steps[0] == steps[1] and steps[2] == steps[3] and steps[0] != steps[2]
    with pytest.raises(ValueError, match="chunk must be a positive integer"):
        simulate_batch(ps, command, T, chunk=0)


def test_simulate_reports_a_start_outside_the_stroke(params, command):
    """(A diffrax event fires on a sign change only; `simulate` checks the start itself.)"""
    p = ddts_jax.set_value(params, "actuator.l_pm", 0.6)  # legs start at 2.802 > 2.2 + 0.6
    sol = ddts_jax.simulate(p, command, T, throw=False)
    assert int(sol.status) == STATUS_STROKE and float(sol.t_end) == 0.0
    assert not np.any(np.asarray(sol.valid)[1:])
    with pytest.raises(ddts_jax.SimulationError, match="stroke"):
        ddts_jax.simulate(p, command, T)


@pytest.mark.slow
def test_grad_through_the_batch_matches_central_differences(params, command):
    """d/d(beta_e_i) of a loss summed over members, reverse mode through the shared solve
    and the initial equilibria, against central differences (both at rtol 1e-10, steps
    2e-3 and 4e-3 with Richardson extrapolation, as in test_simulate)."""
    t1 = 0.2

    def loss(betas):
        ps = jax.vmap(lambda b: ddts_jax.set_value(params, "hydraulics.beta_e", b))(betas)
        sol = simulate_batch(ps, command, t1, rate=200.0, rtol=1e-10)
        err = jnp.mean((sol.l_p - sol.l_c) ** 2, axis=(1, 2))
        return jnp.sum(err * jnp.asarray([1.0, 2.0]))

    betas = jnp.asarray([6.9e8, 4.0e8])
    g = np.asarray(jax.jit(jax.grad(loss))(betas))
    f = jax.jit(loss)

    def central(i, h):
        return (float(f(betas.at[i].add(h))) - float(f(betas.at[i].add(-h)))) / (2 * h)

    fd = []
    for i in range(2):
        h = 2e-3 * float(betas[i])
        fd.append((4 * central(i, h) - central(i, 2 * h)) / 3)
    fd = np.asarray(fd)
    print("grad", g, "central differences", fd, "rel", np.abs(g - fd) / np.abs(fd))
    assert np.all(np.abs(g) * np.asarray(betas) > 1e-3 * float(f(betas)))  # each one matters
    np.testing.assert_allclose(g, fd, rtol=1e-4)


def test_bad_batches_are_rejected(params, command):
    with pytest.raises(ValueError, match="leading batch axis"):
        simulate_batch(params, command, T)  # not batched
    ps = jax.vmap(lambda b: ddts_jax.set_value(params, "hydraulics.beta_e", b))(
        jnp.asarray([6e8, 7e8]))
    y0 = jax.vmap(ddts_jax.initial_state, in_axes=(0, None))(
        _member(ps, jnp.asarray([0, 1, 1])), command)
    with pytest.raises(ValueError, match="y0 needs the leading batch axis 2"):
        simulate_batch(ps, command, T, y0=y0)
    with pytest.raises(ValueError, match="t1 must be greater"):
        simulate_batch(ps, command, 0.0)

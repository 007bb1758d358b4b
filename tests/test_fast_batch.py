"""`fixed_step_batch` (the lean fixed-step batch loop, ddts_jax.solving._fixed_batch) against
`jax.vmap(simulate)` at a tight tolerance: the same trajectories to the fixed step's own
accuracy, failures isolated to their member, metrics on the fly equal to those of the saved
history, and the gradient against central differences.  Short horizons."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax
from ddts_jax import State, Status
from ddts_jax.solving._fixed_batch import fixed_step_batch
from ddts_jax.solving._metrics import BUILTIN_METRICS as METRIC_NAMES
from ddts_jax.solving._metrics import MetricSet

STATUS_OK, STATUS_STROKE, STATUS_NONFINITE = Status.OK, Status.STROKE, Status.NONFINITE

T = 0.2
DT = 2e-3  # 100 steps; rk4 at 2 ms is well inside its stability limit (~4.6 ms)


@pytest.fixture(scope="module")
def batch(params):
    betas = jnp.asarray([6.0e8, 6.9e8, 7.8e8])
    return jax.vmap(lambda b: ddts_jax.set_value(params, "hydraulics.beta_e", b))(betas)


@pytest.fixture(scope="module")
def reference(batch, command):
    """jax.vmap(simulate) at rtol 1e-10, output every 2 ms."""
    run = jax.jit(jax.vmap(lambda p: ddts_jax.simulate(p, command, T, rate=1 / DT, rtol=1e-10,
                                                       throw=False)))  # fmt: skip
    return run(batch)


@pytest.mark.parametrize("method", ["rk4", "tsit5"])
def test_matches_vmap_simulate(batch, command, reference, method):
    res = jax.jit(lambda p: fixed_step_batch(p, command, T, DT, method=method,
                                             channels=("l_p", "l_c", "pose"),
                                             save_state=True))(batch)  # fmt: skip
    assert np.all(np.asarray(res.status) == STATUS_OK)
    np.testing.assert_allclose(np.asarray(res.t), np.asarray(reference.t[0]), atol=1e-12)
    err = np.max(np.abs(np.asarray(res.channels["l_p"]) - np.asarray(reference.l_p)))
    # the start-up transient sets the error: 1.0e-7 m for rk4 at 2 ms (9.4e-7 m at 3.6 ms
    # over 10 s, as the Numba RK4 baseline), 5.6e-8 m for tsit5
    assert err < {"rk4": 2e-7, "tsit5": 1e-7}[method], err
    np.testing.assert_allclose(np.asarray(res.channels["l_c"]), np.asarray(reference.l_c),
                               atol=1e-12)  # fmt: skip
    np.testing.assert_allclose(np.asarray(res.state.p1), np.asarray(reference.state.p1),
                               rtol=0, atol=1e3)  # Pa (of ~4e5; the start-up transient)


def test_metrics_on_the_fly(batch, command):
    res = jax.jit(lambda p: fixed_step_batch(p, command, T, DT, method="rk4", metrics=True,
                                             settle=0.05, save_state=True,
                                             channels=("l_p", "l_c", "pose", "cmd_pose",
                                                       "dp")))(batch)  # fmt: skip
    t = np.asarray(res.t)
    ch = {k: np.asarray(v) for k, v in res.channels.items()}
    after = t >= 0.05 - 1e-12
    err = np.abs(ch["l_p"] - ch["l_c"])[:, after]
    m = {k: np.asarray(v) for k, v in res.metrics.items()}
    assert set(m) == set(METRIC_NAMES)
    np.testing.assert_allclose(m["max_leg_error"], err.max(axis=(1, 2)), rtol=1e-12)
    np.testing.assert_allclose(m["rms_leg_error"], np.sqrt((err**2).mean(axis=(1, 2))),
                               rtol=1e-12)  # fmt: skip
    pe = np.abs(ch["pose"] - ch["cmd_pose"])[:, after].max(axis=1)
    np.testing.assert_allclose(m["max_pose_error_x_I"], pe[:, 0], rtol=1e-12)
    np.testing.assert_allclose(m["max_abs_dp"], np.abs(ch["dp"]).max(axis=(1, 2)), rtol=1e-12)


def test_dense_output_metrics_and_channels_at_given_times(batch, command, reference):
    """`metric_times` / `save_times`: Tsit5's dense output between 5 ms steps (2.5 output
    times per step) against the tight reference sampled at the same 2 ms grid: the
    metrics are those of the reference's samples (the same streaming definitions, folded
    over the `Solution`), to the step's accuracy."""

    ts = np.asarray(reference.t[0])
    settle = 0.05
    res = jax.jit(lambda p: fixed_step_batch(
        p, command, T, 5e-3, method="tsit5", save_every=None, metrics=True, settle=settle,
        metric_times=ts, save_times=ts[::5], channels=("l_p", "ldot_p", "dp")))(batch)
    assert res.n_steps == 40 and np.all(np.asarray(res.status) == STATUS_OK)
    np.testing.assert_array_equal(np.asarray(res.t), ts[::5])
    expect = jax.vmap(lambda p, s: MetricSet().of_solution(p, s, settle))(batch, reference)
    for name in METRIC_NAMES:
        got, want = np.asarray(res.metrics[name]), np.asarray(expect[name])
        # lengths to the step's error (5.2e-7 m over 10 s, benchmarks/matched_accuracy.json),
        # the pressure peak (2.4e6 Pa, in the start-up transient) to 1e-3, bending to 1 %
        tol = {"max_abs_dp": 1e-3 * np.abs(want).max(), "max_bending": 1e-2 * want.max()}
        np.testing.assert_allclose(got, want, rtol=0, atol=tol.get(name, 1e-6), err_msg=name)
    # the saved channels: the start-up transient (the pressures' fastest dynamics) is the
    # hardest part for a 5 ms step: dp is 5.7e3 Pa off at 10 ms, less than 1e3 Pa from 20 ms
    later = ts[::5] >= 0.02
    for ch, atol, atol_later in (("l_p", 1e-6, 1e-6), ("ldot_p", 2e-4, 5e-5), ("dp", 1e4, 1e3)):
        err = np.abs(np.asarray(res.channels[ch]) - np.asarray(getattr(reference, ch))[:, ::5])
        assert err.max() < atol and err[:, later].max() < atol_later, (ch, err.max(axis=(0, 2)))


def test_failures_isolated(params, command):
    T3 = 0.3  # as tests/test_batch.py: the longest leg crosses the short stroke at ~0.13 s
    sol = ddts_jax.simulate(params, command, T3, throw=False)
    lpm_short = float(np.nanmax(np.asarray(sol.l_p))) - float(params.actuator.l_0) - 0.005
    lpm = float(params.actuator.l_pm)
    ps = jax.vmap(lambda lp: ddts_jax.set_value(params, "actuator.l_pm", lp))(
        jnp.asarray([lpm, lpm_short, lpm]))
    y0 = jax.vmap(ddts_jax.initial_state, in_axes=(0, None))(ps, command)
    y0 = eqx.tree_at(lambda s: s.p1, y0, y0.p1.at[2, 0].set(jnp.nan))
    res = jax.jit(lambda p, y: fixed_step_batch(p, command, T3, DT, method="rk4", y0=y))(ps, y0)
    status = np.asarray(res.status)
    assert list(status) == [STATUS_OK, STATUS_STROKE, STATUS_NONFINITE]
    t_end = np.asarray(res.t_end)
    assert t_end[0] == pytest.approx(T3) and 0.05 < t_end[1] < T3 and t_end[2] == 0.0
    # member 0 is unaffected by its failing neighbours (elementwise across members)
    alone = jax.jit(lambda p: fixed_step_batch(p, command, T3, DT, method="rk4"))(
        jax.tree.map(lambda x: x[:1], ps))
    np.testing.assert_allclose(np.asarray(res.channels["l_p"][0]),
                               np.asarray(alone.channels["l_p"][0]), rtol=0, atol=1e-12)
    lp1 = np.asarray(res.channels["l_p"][1])
    assert np.all(np.isnan(lp1[np.asarray(res.t) > t_end[1]]))


def test_gradient_matches_finite_differences(params, command):
    """`jax.grad` (the default adjoint, reverse mode) against central differences, and
    `jax.jvp` with `adjoint=diffrax.ForwardMode()` (the stage loop of forward mode) against
    both."""
    import diffrax

    key = "hydraulics.beta_e"
    v0 = float(ddts_jax.get_value(params, key))

    def loss(v, **kw):
        p = jax.tree.map(lambda x: x[None] if eqx.is_array(x) else x,
                         ddts_jax.set_value(params, key, v))  # fmt: skip
        r = fixed_step_batch(p, command, 0.1, DT, method="rk4", channels=("l_p", "l_c"), **kw)
        return jnp.mean((r.channels["l_p"] - r.channels["l_c"]) ** 2)

    g = float(jax.jit(jax.grad(loss))(v0))
    # one compiled forward-mode program gives both the loss (for the differences) and its
    # forward-mode derivative (jax.jvp, what jax.jacfwd runs for a scalar)
    value_and_tangent = jax.jit(lambda v: jax.jvp(
        lambda x: loss(x, adjoint=diffrax.ForwardMode()), (v,), (jnp.ones_like(v),)))
    h = 1e-4 * v0
    v = jnp.asarray([v0 + h, v0 - h, v0])
    (Lp, _), (Lm, _), (_, gf) = (value_and_tangent(x) for x in v)
    fd = (float(Lp) - float(Lm)) / (2 * h)
    assert g == pytest.approx(fd, rel=1e-4)
    assert float(gf) == pytest.approx(g, rel=1e-8)
    # the default (reverse-mode) stage loop has no forward mode: JAX says so
    with pytest.raises(TypeError, match="forward-mode"):
        jax.jvp(loss, (jnp.asarray(v0),), (jnp.asarray(1.0),))


def test_step_table_is_the_measurement():
    """`STEP_TABLE` (used by `step_for_accuracy`) is the lean-loop accuracy measured by
    benchmarks/matched_accuracy.py, to the 3 digits it keeps: a copy that cannot drift."""
    import json
    from pathlib import Path

    from ddts_jax.solving._fixed_batch import STEP_TABLE

    data = Path(__file__).resolve().parents[1] / "benchmarks" / "matched_accuracy.json"
    rows = [r for r in json.loads(data.read_text())["accuracy"].values() if isinstance(r, dict)]
    measured = {(r["method"], r["dt"]): r["max_leg_error_m"]
                for r in rows if r.get("kind") == "lean"}  # fmt: skip
    for method, table in STEP_TABLE.items():
        for dt, err in table.items():
            got = measured[(method, dt)]
            assert (got == err == float("inf")) or abs(got - err) <= 5e-3 * err, (method, dt)


def test_error_estimate_is_diffrax_tsit5_embedded_error(batch, command):
    """`FixedStepResult.error` (dense output): over one 5 ms step the estimate is the local
    error of diffrax's own `Tsit5().step` (the embedded pair, `y_error`) on the same scaled
    vector field: its RMS norm and the leg-length change it makes, member by member."""
    import diffrax

    from ddts_jax.model._kinematics import leg_vectors, rotation_matrix
    from ddts_jax.model._state import State
    from ddts_jax.solving._fixed_batch import ERROR_NAMES

    h = 5e-3
    res = jax.jit(lambda p: fixed_step_batch(
        p, command, h, h, method="tsit5", save_every=None, metrics=True,
        metric_times=np.array([0.0, h])))(batch)  # fmt: skip
    assert set(res.error) == set(ERROR_NAMES) and res.n_steps == 1
    scale = State.typical_scale().to_flat()

    def one(p):
        def f(t, y, args):
            return ddts_jax.vector_field(t, State.from_flat(y * scale), (p, command)).to_flat() \
                / scale  # fmt: skip

        def legs(y):
            s = State.from_flat(y * scale)
            return jnp.sqrt(jnp.sum(leg_vectors(p.geometry, s.r_I, rotation_matrix(s.euler))
                                    ** 2, -1))  # fmt: skip

        y0 = ddts_jax.initial_state(p, command, 0.0).to_flat() / scale
        solver, term = diffrax.Tsit5(), diffrax.ODETerm(f)
        state = solver.init(term, 0.0, h, y0, None)
        y1, y_err, _, _, _ = solver.step(term, 0.0, h, y0, None, state, made_jump=False)
        return jnp.sqrt(jnp.mean(y_err**2)), jnp.max(jnp.abs(legs(y1) - legs(y1 - y_err)))

    rms, leg = jax.jit(jax.vmap(one))(batch)
    assert np.all(np.asarray(rms) > 0)
    np.testing.assert_allclose(res.error["max_local_error"], rms, rtol=1e-9)
    np.testing.assert_allclose(res.error["max_local_leg_error"], leg, rtol=1e-6, atol=1e-15)
    # one step: the sum over steps is that step's value
    np.testing.assert_array_equal(res.error["leg_error"], res.error["max_local_leg_error"])
    # the plain path (outputs at step ends) forms the same estimate with error=True
    plain = jax.jit(lambda p: fixed_step_batch(p, command, h, h, method="tsit5",
                                               error=True))(batch)  # fmt: skip
    assert set(plain.error) == set(ERROR_NAMES)
    np.testing.assert_allclose(plain.error["max_local_error"], rms, rtol=1e-9)
    np.testing.assert_allclose(plain.error["max_local_leg_error"], leg, rtol=1e-6, atol=1e-15)


def test_shared_parameter_leaves_give_the_same_results(params, command):
    """`param_axes` (leaves shared by every member kept unbatched, `_param_axes`): the same
    trajectories, metrics, error estimates and statuses as the batch with every leaf
    copied B times, on the plain path (rk4, saved channels, metrics) and on the dense path
    (tsit5, metrics at given times, the sweep's `--accuracy` chunk); the host-side
    `split_shared` finds exactly the varied keys."""
    from ddts_jax.solving._param_axes import split_shared, varied_axes

    keys = ("hydraulics.beta_e", "friction.F_f")
    vals = jnp.asarray([[6.0e8, 0.9], [6.9e8, 1.0], [7.8e8, 1.1]])

    def member(v):
        p = ddts_jax.set_value(params, keys[0], v[0])
        return ddts_jax.set_value(p, keys[1], v[1] * ddts_jax.get_value(params, keys[1]))

    full = jax.vmap(member)(vals)
    axes = varied_axes(params, keys)
    shared = jax.vmap(member, out_axes=axes)(vals)
    # only the two varied leaves keep the batch axis
    n_batched = sum(a == 0 for a in jax.tree.leaves(axes))
    assert n_batched == 2 and np.shape(shared.hydraulics.beta_e) == (3,)
    assert np.shape(shared.geometry.r_a) == np.shape(params.geometry.r_a)
    host, host_axes = split_shared(full)
    assert jax.tree.structure(host_axes) == jax.tree.structure(axes)
    assert jax.tree.leaves(host_axes) == jax.tree.leaves(axes)

    ts = np.linspace(0.0, T, 41)
    runs = {
        "plain": dict(method="rk4", channels=("l_p", "pose"), metrics=True, settle=0.05,
                      error=True),
        "dense": dict(method="tsit5", save_every=None, metrics=True, metric_times=ts,
                      save_times=ts[::4], channels=("l_p",)),
    }  # fmt: skip
    # the rounding level of the final state: the same run with beta_e one ulp larger
    full_ulp = jax.vmap(member)(vals * jnp.asarray([1.0 + 2.0**-52, 1.0]))
    sc = State.typical_scale().to_flat()
    for name, kw in runs.items():
        run = jax.jit(lambda p, kw=kw: fixed_step_batch(p, command, T, DT, **kw))
        ref = run(full)
        ulp = np.max(np.abs(np.asarray((run(full_ulp).y_end.to_flat() - ref.y_end.to_flat())
                                       / sc)))  # fmt: skip
        assert 0.0 < ulp < 1e-10, ulp
        for p, ax in ((shared, axes), (host, host_axes)):
            got = jax.jit(lambda p, kw=kw, ax=ax: fixed_step_batch(p, command, T, DT,
                                                                   param_axes=ax, **kw))(p)
            np.testing.assert_array_equal(np.asarray(got.status), np.asarray(ref.status))
            # rounding may differ (another operation order): within 1e-12 of the largest
            # value of each output, plus 1e-15 (SI units) for the metrics that are small
            # differences of order-1 values (leg and pose errors of ~1e-5 m, rad: their
            # rounding is absolute, ~1e-17); the error estimates are differences of leg
            # lengths of ~2.7 m (and of stage derivatives of order 1), so their rounding is
            # absolute too: within 1e-12 m (1e-12 in scaled units)
            pairs = [(x, y, None) for x, y in zip(
                jax.tree.leaves((got.channels, got.metrics)),
                jax.tree.leaves((ref.channels, ref.metrics)), strict=True)]
            pairs += [(got.error[k], ref.error[k], 1.0) for k in ref.error]
            # the final state in the integrator's own units (each state over its typical
            # magnitude), within 1e-12 or 4x the rounding level `ulp` (the fast servo and
            # bending rates carry the rounding of 100 steps through their stiff dynamics:
            # a one-ulp change of beta_e moves them by ~2e-12)
            pairs.append((got.y_end.to_flat() / sc, ref.y_end.to_flat() / sc,
                          max(1.0, 4e12 * ulp)))  # fmt: skip
            for a, b, scale in pairs:
                a, b = np.asarray(a), np.asarray(b)
                np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
                dev = np.nanmax(np.abs(a - b), initial=0.0)
                scale = np.nanmax(np.abs(b), initial=0.0) if scale is None else scale
                assert dev <= 1e-12 * scale + 1e-15, (name, dev, scale)
            assert not np.any(np.isnan(np.asarray(got.channels["l_p"])))

"""Integration tests of `simulate`: equilibrium, accuracy against scipy, vmap, grad, tracing,
failure reporting and the Solution channels.

Compile time dominates, so the horizons are short and shared: every default-tolerance run of
the sine command over T_SHORT uses one compiled solve (`throw` is checked in Python after it).
"""

from __future__ import annotations

import contextlib

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import ddts_jax
from ddts_jax import State, StaticCommand
from ddts_jax.solving._status import Status

STATUS_OK, STATUS_STROKE = Status.OK, Status.STROKE

T_SHORT = 0.3


def _rel_err(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return np.abs(a - b).max() / np.abs(b).max()


@contextlib.contextmanager
def count_compiles():
    """Count XLA backend compilations inside the block."""
    counter = {"n": 0}

    def listener(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            counter["n"] += 1

    jax.monitoring.register_event_duration_secs_listener(listener)
    try:
        yield counter
    finally:
        jax.monitoring.unregister_event_duration_listener(listener)


@pytest.fixture(scope="module")
def static_command(command):
    return StaticCommand(x0=command.pose(0.0), external=command.external)


@pytest.fixture(scope="module")
def short_run(params, command):
    """The reference facility and sine command over T_SHORT (throw=False)."""
    return ddts_jax.simulate(params, command, T_SHORT, throw=False)


# --------------------------------------------------------------------------- (a) equilibrium


def test_vector_field_zero_at_initial_state(params, static_command, y0):
    dy = ddts_jax.vector_field(0.0, y0, (params, static_command))
    hyd = params.hydraulics
    # pressure rates against the size of one term of eq 40 (the valve flow replacing leakage)
    V1 = hyd.V_01 + hyd.A_1 * (ddts_jax.actuator_lengths(params, y0.pose) - params.actuator.l_0)
    p_term = np.abs(np.asarray(hyd.beta_e / V1 * y0.Q0)).max()
    assert p_term > 1e6  # Pa/s: the terms themselves are large
    rel_p = max(np.abs(np.asarray(dy.p1)).max(), np.abs(np.asarray(dy.p2)).max()) / p_term
    acc = max(np.abs(np.asarray(dy.v_T)).max(), np.abs(np.asarray(dy.omega)).max())
    scaled = np.abs(np.asarray(dy.to_flat() / State.typical_scale().to_flat())).max()
    print(f"at y0: |pdot|/term = {rel_p:.2e}, |udot| = {acc:.2e}, max |dy/scale| = {scaled:.2e}")
    assert rel_p < 1e-9
    assert acc < 1e-10
    assert np.abs(np.asarray(dy.r_I)).max() == 0 and np.abs(np.asarray(dy.euler)).max() == 0
    assert scaled < 1e-6


def test_static_equilibrium_matches_reference(params, command, y0, ref):
    """l_p, p1 = -p2 of the closed-loop equilibrium against model-notes 5 (independent
    implementation), at the precision the notes print (tests/data/reference_values.toml)."""
    l_p = np.asarray(ddts_jax.actuator_lengths(params, y0.pose))
    print(f"equilibrium l_p = {np.round(l_p, 6).tolist()} m, p1 = {np.asarray(y0.p1).tolist()} Pa")
    ref["equilibrium_l_p"].check(l_p.mean())  # one figure for six legs (see the data file)
    ref["equilibrium_p1"].check(np.asarray(y0.p1), scale=1e6)
    ref["equilibrium_p1"].check(-np.asarray(y0.p2), scale=1e6)
    # the droop of the equilibrium itself (the static run below checks that it holds)
    ref["leakage_droop"].check(float(y0.pose[0] - command.pose(0.0)[0]), scale=1e-3)


def test_static_command_holds_table_still(params, static_command, y0, ref):
    sol = ddts_jax.simulate(params, static_command, 5.0)
    drift = np.abs(np.asarray(sol.pose) - np.asarray(y0.pose)).max()
    dl = np.abs(np.asarray(sol.l_p) - np.asarray(sol.l_p[0])).max()
    print(f"static 5 s: pose drift {drift:.2e}, leg drift {dl:.2e}, steps {int(sol.stats['num_steps'])}")
    assert int(sol.status) == STATUS_OK
    assert drift < 1e-9
    assert dl < 1e-9
    # the table sits below the command by the leakage droop (model-notes 4.8: 0.40 mm)
    droop = float(sol.pose[-1, 0] - static_command.x0[0])
    ref["leakage_droop"].check(droop, scale=1e-3)


# --------------------------------------------------------------- (b) accuracy against scipy


@pytest.mark.slow
def test_default_tolerance_against_scipy_dop853(params, command, y0):
    """3 s of the reference facility: `simulate` at its default tolerances against scipy
    DOP853 (rtol 1e-10, atol 1e-10 x typical scale) of the package's own vector field."""
    t1 = 3.0
    f = jax.jit(lambda t, y: ddts_jax.vector_field(t, State.from_flat(y), (params, command)).to_flat())
    atol = 1e-10 * np.asarray(State.typical_scale().to_flat())
    sol = ddts_jax.simulate(params, command, t1)
    ts = np.asarray(sol.t)
    ref = solve_ivp(lambda t, y: np.asarray(f(t, y)), (0.0, t1), np.asarray(y0.to_flat()),
                    method="DOP853", rtol=1e-10, atol=atol, t_eval=ts)  # fmt: skip
    assert ref.status == 0, ref.message
    l_ref = np.asarray(ddts_jax.actuator_lengths(params, ref.y.T[:, :6]))
    err = np.abs(np.asarray(sol.l_p) - l_ref).max()
    stroke = np.ptp(l_ref, axis=0).max()
    dp_err = np.abs(np.asarray(sol.dp) - (ref.y.T[:, 36:42] - ref.y.T[:, 42:48])).max()
    print(f"3 s sine: max |l_p - l_p(DOP853)| = {err:.3e} m (leg motion {stroke:.3f} m), "
          f"max |dp - dp(DOP853)| = {dp_err:.3e} Pa, steps {int(sol.stats['num_steps'])}, "
          f"scipy nfev {ref.nfev}")
    assert stroke > 0.05  # the legs really moved
    assert err < 1e-7


# ------------------------------------------------------------------------------- (c) vmap


def _stack(trees):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *trees)


@pytest.fixture(scope="module")
def vmapped_simulate(command):
    return jax.jit(jax.vmap(lambda p: ddts_jax.simulate(p, command, T_SHORT, throw=False)))


def _check_batch(members, batched_sol, command):
    """Each batch member against its own unbatched run.

    Batched and unbatched arithmetic differ in the last bit (the vector field by ~5e-15
    relative, e.g. in the bending accelerations), and the closed loop amplifies that: a 1e-14
    relative change of y0.p1 alone changes p1 by 1e-12 relative within 0.3 s.  Measured
    vmap-vs-loop differences: l_p and pose <= 5e-13 relative; p1, p2, ldot_p <= 6e-10
    relative; whole state <= 4e-8 of its typical scale.  The bounds below keep a >= 20x
    margin and are far below the solver tolerance (1e-6), so a member computed with another
    member's parameters or branch switches would fail by orders of magnitude.
    """
    scale = np.asarray(State.typical_scale().to_flat())
    worst = {}
    for i, p in enumerate(members):
        one = ddts_jax.simulate(p, command, T_SHORT, throw=False)
        assert int(one.status) == STATUS_OK
        assert int(batched_sol.status[i]) == STATUS_OK
        assert int(batched_sol.stats["num_steps"][i]) == int(one.stats["num_steps"])
        for name in ("l_p", "pose", "p1", "p2", "ldot_p"):
            err = _rel_err(getattr(batched_sol, name)[i], getattr(one, name))
            worst[name] = max(worst.get(name, 0.0), err)
        diff = np.asarray(batched_sol.state.to_flat()[i]) - np.asarray(one.state.to_flat())
        worst["state/scale"] = max(worst.get("state/scale", 0.0), np.abs(diff / scale).max())
    print("vmap vs loop, worst member:", {k: f"{v:.1e}" for k, v in worst.items()})
    assert worst["l_p"] < 1e-11 and worst["pose"] < 1e-11, worst
    for name in ("p1", "p2", "ldot_p"):
        assert worst[name] < 1e-8, worst
    assert worst["state/scale"] < 1e-6, worst


def test_vmap_over_parameter_sets_equals_loop(params, command, vmapped_simulate):
    members = [
        params,
        ddts_jax.set_value(ddts_jax.set_value(params, "hydraulics.beta_e", 5.5e8), "table.m_T", 10500.0),
        ddts_jax.set_value(params, "hydraulics.K_c", 4e-10),
    ]
    sol = vmapped_simulate(_stack(members))
    _check_batch(members, sol, command)
    # the members really differ
    assert np.abs(np.asarray(sol.l_p[0] - sol.l_p[1])).max() > 1e-6
    assert np.abs(np.asarray(sol.p1[0] - sol.p1[2])).max() > 1e3


def test_vmap_mixing_switched_branches_equals_loop(params, branches_off, command, vmapped_simulate):
    """beta, omega_v and omega_s switch servo elements on and off with jnp.where: one batch
    may hold members with the elements on, off, and mixed."""
    mixed = ddts_jax.set_value(branches_off, "servo.omega_s", 600.0)  # filter on, others off
    members = [params, branches_off, mixed]
    sol = vmapped_simulate(_stack(members))
    _check_batch(members, sol, command)
    assert np.abs(np.asarray(sol.l_p[0] - sol.l_p[1])).max() > 1e-6
    assert np.abs(np.asarray(sol.l_p[1] - sol.l_p[2])).max() > 1e-7


# ------------------------------------------------------------------------------- (d) grad

GRAD_KEYS = (
    "hydraulics.beta_e",
    "hydraulics.K_c",
    "friction.B_p",
    "friction.F_f",
    "servo.K_g",
    "table.m_T",
)


@pytest.mark.slow
def test_grad_matches_central_differences(params, command):
    """d(mean squared leg tracking error over 0.3 s)/d(parameter) for six parameters by
    reverse mode through the solver and the initial equilibrium (one jax.grad for the whole
    Params pytree), against central differences, both at rtol 1e-10.

    At rtol 1e-10 the loss carries solver noise ~1e-10 relative, which a relative step of
    1e-4 turns into up to ~5e-4 error for the weakly-acting parameters (B_p, F_f have
    elasticity ~0.01; measured).  So the differences use steps 2e-3 and 4e-3 with Richardson
    extrapolation (truncation O(h^4)); measured agreement <= 1e-5.
    """

    def loss(p):
        sol = ddts_jax.simulate(p, command, T_SHORT, rtol=1e-10, throw=False)
        return jnp.mean((sol.l_p - sol.l_c) ** 2)

    value_and_grad = jax.jit(jax.value_and_grad(loss))
    L0, grads = value_and_grad(params)
    L0 = float(L0)
    assert L0 > 0

    # the differences call `simulate` outside a trace: its one compiled solve (tolerances
    # are traced values) is the module's, already compiled by the tests before
    def central(key, x, h):
        Lp = float(loss(ddts_jax.set_value(params, key, x + h)))
        Lm = float(loss(ddts_jax.set_value(params, key, x - h)))
        return (Lp - Lm) / (2 * h)

    results = {}
    for key in GRAD_KEYS:
        x = float(ddts_jax.get_value(params, key))
        h = 2e-3 * abs(x)
        d1, d2 = central(key, x, h), central(key, x, 2 * h)
        fd = (4 * d1 - d2) / 3
        ad = float(ddts_jax.get_value(grads, key))
        results[key] = (x, ad, fd, abs(ad - fd) / abs(fd))
    for key, (x, ad, fd, rel) in results.items():
        print(f"d loss / d {key}: grad {ad:.8e}  FD {fd:.8e}  rel diff {rel:.1e}  "
              f"(elasticity {ad * x / L0:.3f})")
    for key, (x, ad, fd, rel) in results.items():
        assert np.isfinite(ad)
        # each parameter matters (elasticity > 1e-3), so the comparison is meaningful
        assert abs(fd * x) > 1e-3 * L0, key
        assert rel < 1e-4, (key, ad, fd, rel)
    # the other leaves of the gradient exist and are finite
    assert all(np.all(np.isfinite(np.asarray(g))) for g in jax.tree.leaves(grads))


# ------------------------------------------------------------------- (e) no recompilation


def test_no_retrace_when_only_values_change(params, command):
    @eqx.filter_jit
    @eqx.debug.assert_max_traces(max_traces=1)
    def run(p, cmd):
        return ddts_jax.simulate(p, cmd, 0.05, throw=False).l_p

    p2 = ddts_jax.set_value(ddts_jax.set_value(params, "hydraulics.beta_e", 6e8), "servo.K_g", 0.06)
    cmd2 = eqx.tree_at(
        lambda c: (c.delta, c.omega_c),
        command,
        (jnp.asarray([0.02, -0.01, 0.015, 0.01, 0.005, -0.02]), jnp.asarray(5.0, dtype=jnp.float64)),
    )
    l1 = run(params, command)
    with count_compiles() as n:
        l2 = run(p2, cmd2)
        l3 = run(p2, command)
        l4 = run(params, cmd2)
    assert n["n"] == 0, f"{n['n']} compilations after the first call"
    # the new values were used
    for other in (l2, l3, l4):
        assert np.abs(np.asarray(other - l1)).max() > 1e-7
    # control: a structurally different command does trace again (and the guard notices)
    with pytest.raises(Exception, match="traced"):
        run(params, StaticCommand(x0=command.x0, external=command.external))


def test_plain_simulate_does_not_recompile_for_new_values(params, command, short_run):
    """`simulate` itself (no user jit): new parameter and command values reuse the compiled
    solve (`short_run` compiled it) -- no XLA compilation at all."""
    p2 = ddts_jax.set_value(params, "friction.B_p", 3000.0)
    cmd2 = eqx.tree_at(lambda c: c.omega_c, command, jnp.asarray(4.0, dtype=jnp.float64))
    with count_compiles() as n:
        sol = ddts_jax.simulate(p2, cmd2, T_SHORT, throw=False)
        sol.l_p.block_until_ready()
    assert n["n"] == 0, f"{n['n']} compilations"
    assert np.abs(np.asarray(sol.l_p - short_run.l_p)).max() > 1e-7


# ------------------------------------------------------------------- (f) failure reporting


@pytest.fixture(scope="module")
def wild_command(command):
    """Heave of 1 m amplitude: the legs leave the stroke [2.2, 3.4] m within T_SHORT."""
    return eqx.tree_at(lambda c: c.delta, command, jnp.asarray([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))


def test_stroke_limit_reported_without_throw(params, wild_command):
    sol = ddts_jax.simulate(params, wild_command, T_SHORT, throw=False)
    t_end = float(sol.t_end)
    print(f"stroke failure: status {int(sol.status)} ({sol.reason()}), t_end = {t_end:.6f} s")
    assert int(sol.status) == STATUS_STROKE
    assert sol.reason() == "stroke limit exceeded"
    assert not bool(sol.ok)
    assert 0.0 < t_end < T_SHORT
    t = np.asarray(sol.t)
    valid = np.asarray(sol.valid)
    np.testing.assert_array_equal(valid, t <= t_end)
    assert valid.sum() > 10  # it ran for a while first
    l_p = np.asarray(sol.l_p)
    assert np.all(np.isnan(l_p[~valid])) and np.all(np.isfinite(l_p[valid]))
    act = params.actuator
    lo, hi = float(act.l_0), float(act.l_0 + act.l_pm)
    # The stroke margin is a real-valued event located by a root finder: every sample up to
    # t_end lies inside the stroke and t_end is the crossing time itself.  Extrapolate the
    # leg that is about to leave from the last valid sample with its rate and acceleration.
    assert l_p[valid].min() >= lo - 1e-9 and l_p[valid].max() <= hi + 1e-9
    k = int(np.flatnonzero(valid)[-1])
    leg = int(np.argmin(np.minimum(l_p[k] - lo, hi - l_p[k])))
    ldot = np.asarray(sol.ldot_p)[:, leg]
    lddot = (ldot[k] - ldot[k - 1]) / (t[k] - t[k - 1])
    target = lo if l_p[k, leg] - lo < hi - l_p[k, leg] else hi
    dt = np.roots([0.5 * lddot, ldot[k], l_p[k, leg] - target])
    dt = float(np.min(dt[(np.isreal(dt)) & (dt.real >= 0)].real))
    t_cross = t[k] + dt
    print(f"  crossing (extrapolated) at {t_cross:.7f} s, t_end - crossing = "
          f"{(t_end - t_cross) * 1e6:.2f} us")
    assert t[k] <= t_end < t[k] + (t[1] - t[0])
    assert abs(t_end - t_cross) < 2e-5


def test_stroke_limit_raises_with_throw(params, wild_command):
    with pytest.raises(ddts_jax.SimulationError, match="stroke") as info:
        ddts_jax.simulate(params, wild_command, T_SHORT)
    assert info.value.t is not None and 0.0 < info.value.t < T_SHORT


# ----------------------------------------------------------------------- (g) channels


def test_solution_channels(params, command, short_run):
    sol = short_run
    assert int(sol.status) == STATUS_OK and float(sol.t_end) == pytest.approx(T_SHORT)
    t = np.asarray(sol.t)
    np.testing.assert_allclose(t, np.arange(t.size) / 1000.0, rtol=0, atol=1e-12)
    assert t.size == 301 and np.all(np.asarray(sol.valid))
    # dp = p1 - p2 to round-off (computed inside the compiled solve, fused with the unscaling)
    np.testing.assert_allclose(np.asarray(sol.dp), np.asarray(sol.p1 - sol.p2), rtol=0,
                               atol=1e-15 * float(np.abs(np.asarray(sol.p1)).max()) * 4)
    np.testing.assert_array_equal(np.asarray(sol.p1), np.asarray(sol.state.p1))
    np.testing.assert_array_equal(np.asarray(sol.pose), np.asarray(sol.state.pose))
    cmd_pose = np.asarray(jax.vmap(command.pose)(sol.t))
    np.testing.assert_allclose(np.asarray(sol.cmd_pose), cmd_pose, rtol=0, atol=1e-14)
    l_c = np.asarray(ddts_jax.actuator_lengths(params, sol.cmd_pose))
    np.testing.assert_allclose(np.asarray(sol.l_c), l_c, rtol=0, atol=1e-13)
    l_p = np.asarray(ddts_jax.actuator_lengths(params, sol.pose))
    np.testing.assert_allclose(np.asarray(sol.l_p), l_p, rtol=0, atol=1e-13)
    # ldot_p is the time derivative of l_p (central differences at 1 kHz)
    l = np.asarray(sol.l_p)
    fd = (l[2:] - l[:-2]) / 2e-3
    ldot = np.asarray(sol.ldot_p)[1:-1]
    assert np.abs(fd - ldot).max() < 1e-3 * np.abs(ldot).max()
    # the table tracks the command (mm level)
    assert np.abs(np.asarray(sol.l_p - sol.l_c)).max() < 5e-3


# T_TRACK s sampled so that the output has as many samples as the T_SHORT runs at 1000 Hz:
# the solve compiled for `short_run` is reused (only the shape of the output times is static).
T_TRACK = 4.0
TRACK_RATE = round(T_SHORT * 1000) / T_TRACK  # 75 Hz; the maxima agree with 1 kHz to 1e-6 m


def _tracking(params, command, delta):
    cmd = eqx.tree_at(lambda c: c.delta, command, jnp.asarray(delta, dtype=jnp.float64))
    sol = ddts_jax.simulate(params, cmd, T_TRACK, rate=TRACK_RATE, throw=False)
    assert int(sol.status) == STATUS_OK
    late = np.asarray(sol.t) >= 2.0  # after the start-up transient
    leg = np.abs(np.asarray(sol.l_p - sol.l_c))[late].max()
    cg = np.linalg.norm(np.asarray(sol.pose[:, :3] - sol.cmd_pose[:, :3]), axis=1)[late].max()
    return sol, leg, cg


def test_tracking_errors_match_reference(params, branches_off, command, short_run, ref):
    """0.05 m / 0.5 Hz sines of one axis from the equilibrium (default tolerances): the
    largest leg error |l_p - l_c| and c.g. position error after 2 s, the common-mode
    pressure swing, against the independent implementation (model-notes 5)."""
    heave, lateral = [0.05, 0, 0, 0, 0, 0], [0, 0.05, 0, 0, 0, 0]
    sol, leg, cg = _tracking(params, command, heave)
    common = np.abs(np.asarray(sol.p1 + sol.p2)).max()
    _, leg_lat, _ = _tracking(params, command, lateral)
    _, leg_off, _ = _tracking(branches_off, command, heave)
    print(f"tracking after 2 s: heave leg {leg * 1e3:.4f} mm, c.g. {cg * 1e3:.4f} mm, "
          f"|p1 + p2| {common / 1e6:.3f} MPa; lateral leg {leg_lat * 1e3:.4f} mm; "
          f"branches off heave leg {leg_off * 1e3:.4f} mm")
    ref["tracking_heave_leg_error"].check(leg, scale=1e-3)
    ref["tracking_heave_cg_error"].check(cg, scale=1e-3)
    ref["tracking_lateral_leg_error"].check(leg_lat, scale=1e-3)
    ref["tracking_branches_off_heave_leg_error"].check(leg_off, scale=1e-3)
    ref["tracking_heave_common_mode_swing"].check(common, scale=1e6)
    # strokes: the default sine command (all four axes) spans the printed range
    full = ddts_jax.simulate(params, command, T_TRACK, rate=TRACK_RATE, throw=False)
    l_p = np.asarray(full.l_p)
    ref["tracking_stroke_range"].check([l_p.min(), l_p.max()])
    lo, hi = ref["tracking_stroke_range"].value
    assert lo < np.asarray(sol.l_p).min() and np.asarray(sol.l_p).max() < hi


def test_solver_failure_reported_and_raised(params, command):
    """A step budget too small for the horizon: status MAX_STEPS with its reason, and
    `SimulationError` (not an internal runtime error) when throw=True."""
    sol = ddts_jax.simulate(params, command, 0.5, max_steps=20, throw=False)
    assert int(sol.status) == Status.MAX_STEPS
    assert sol.reason() == "solver failure (max_steps reached)"
    assert 0.0 < float(sol.t_end) < 0.5
    assert np.all(np.isnan(np.asarray(sol.l_p)[~np.asarray(sol.valid)]))
    with pytest.raises(ddts_jax.SimulationError, match="solver failure.*at t = "):
        ddts_jax.simulate(params, command, 0.5, max_steps=20)


def test_fixed_step_option(params, command):
    """`dt=` takes exactly (t1 - t0)/dt fixed Tsit5 steps and agrees with the adaptive solve
    to well inside the 1e-6 m accuracy target (2 ms is inside Tsit5's stability limit)."""
    adaptive = ddts_jax.simulate(params, command, 0.3)
    fixed = ddts_jax.simulate(params, command, 0.3, dt=2e-3)
    assert int(fixed.stats["num_steps"]) == 150
    assert int(fixed.stats["num_rejected_steps"]) == 0
    np.testing.assert_allclose(np.asarray(fixed.l_p), np.asarray(adaptive.l_p), rtol=0, atol=1e-7)
    with pytest.raises(ValueError, match="dt must be positive"):
        ddts_jax.simulate(params, command, 0.3, dt=0.0)


def test_field_as_own_computation_equals_vector_field(params, command, y0):
    """`simulate` evaluates the field through a cond (a separate XLA computation, for
    speed) with the plain field's derivative rule: same values, same JVP, NaN for t = NaN."""
    from ddts_jax.solving._fast_field import field_own_computation as _field_own_computation

    rng = np.random.default_rng(3)
    y = jax.tree.map(lambda x: x * (1 + 1e-3 * rng.standard_normal(x.shape)), y0)
    args = (params, command)
    a = jax.jit(_field_own_computation)(0.37, y, args)
    b = jax.jit(ddts_jax.vector_field)(0.37, y, args)
    for u, v in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(u, v, rtol=1e-13, atol=0)
    dy = jax.tree.map(lambda x: 1e-4 * jnp.ones_like(x), y)
    _, ja = jax.jvp(lambda s: _field_own_computation(0.37, s, args), (y,), (dy,))
    _, jb = jax.jvp(lambda s: ddts_jax.vector_field(0.37, s, args), (y,), (dy,))
    for u, v in zip(jax.tree.leaves(ja), jax.tree.leaves(jb), strict=True):
        np.testing.assert_allclose(u, v, rtol=1e-12, atol=0)
    nan = _field_own_computation(jnp.nan, y, args)
    assert all(np.all(np.isnan(np.asarray(x))) for x in jax.tree.leaves(nan))

"""Servo electronics (seed eqs 22-29) element by element against scipy.signal.

Each element's ODE is built from the package function (as the right-hand side of
scipy.integrate.solve_ivp, or linearised with jax.jacfwd) and compared with the transfer
function the seed/model-notes give for it:

    position filter   X_s/L_p   = omega_s^2 / (s^2 + 2 zeta_s omega_s s + omega_s^2)
    pressure lag      A0/dP     = K_pf omega_pf1 / (s + omega_pf1)
    high-pass         A1/A0     = s / (s + omega_pf)                 (hp_form "consistent")
    lead-lag          E/Err     = beta (s/alpha + 1) / (s + beta)
    servo valve       Q0/e      = K_g omega_v^2 / (s^2 + 2 zeta_v omega_v s + omega_v^2)
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import signal
from scipy.integrate import solve_ivp

import ddts_jax
from ddts_jax.model._params import set_value
from ddts_jax.model._servo import (
    FilterOut,
    command_signal,
    lead_lag,
    position_filter,
    pressure_feedback,
    servo_valve,
)


# ---------------------------------------------------------------- element wrappers
# f(servo, x, u, ud, udd) -> (xdot, y): x has shape (nx, n), the inputs shape (n,).
def _filter_el(servo, x, u, ud, udd):
    fb = position_filter(servo, x[0], x[1], u, ud, udd)
    return jnp.stack([fb.dx_s, fb.dxdot_s]), fb.x_s


def _lag_el(servo, x, u, ud, udd):
    a0dot, a1dot = pressure_feedback(servo, "consistent", x[0], x[1], u, jnp.zeros_like(u))
    return jnp.stack([a0dot, a1dot]), x[0]


def _hp_el(servo, x, u, ud, udd):
    a0dot, a1dot = pressure_feedback(servo, "consistent", x[0], x[1], u, jnp.zeros_like(u))
    return jnp.stack([a0dot, a1dot]), x[1]


def _zero_fb(u):
    z = jnp.zeros_like(u)
    return FilterOut(z, z, z, z, z)


def _leadlag_el(servo, x, u, ud, udd):
    z = jnp.zeros_like(u)
    e, edot = lead_lag(servo, x[0], u, ud, z, z, _zero_fb(u))
    return edot[None], e


def _leadlag_xs_el(servo, x, u, ud, udd):
    """Lead-lag driven through the position feedback: x_s = u, xdot_s = ud, xddot_s = udd."""
    z = jnp.zeros_like(u)
    fb = FilterOut(u, ud, udd, z, z)
    e, edot = lead_lag(servo, x[0], z, z, z, z, fb)
    return edot[None], e


def _leadlag_a1_el(servo, x, u, ud, udd):
    """Lead-lag driven through the pressure feedback: a1 = u, a1dot = ud."""
    z = jnp.zeros_like(u)
    e, edot = lead_lag(servo, x[0], z, z, u, ud, _zero_fb(u))
    return edot[None], e


def _valve_el(servo, x, u, ud, udd):
    Q0, dQ0, dQdot0 = servo_valve(servo, x[0], x[1], u)
    return jnp.stack([dQ0, dQdot0]), Q0


ELEMENTS = {
    name: (jax.jit(f), nx)
    for name, f, nx in [
        ("filter", _filter_el, 2),
        ("lag", _lag_el, 2),
        ("hp", _hp_el, 2),
        ("leadlag", _leadlag_el, 1),
        ("leadlag_xs", _leadlag_xs_el, 1),
        ("leadlag_a1", _leadlag_a1_el, 1),
        ("valve", _valve_el, 2),
    ]
}


def _tf(name, s):
    """(num, den) of each element's reference transfer function, for Servo `s`."""
    f = lambda k: float(getattr(s, k))  # noqa: E731
    if name == "filter":
        w, z = f("omega_s"), f("zeta_s")
        return [w**2], [1.0, 2 * z * w, w**2]
    if name == "lag":
        return [f("K_pf") * f("omega_pf1")], [1.0, f("omega_pf1")]
    if name == "hp":
        return [f("K_pf") * f("omega_pf1"), 0.0], np.polymul(
            [1.0, f("omega_pf1")], [1.0, f("omega_pf")]
        )
    ll_num, ll_den = [f("beta") / f("alpha"), f("beta")], [1.0, f("beta")]
    if name == "leadlag":
        return ll_num, ll_den
    if name == "leadlag_xs":
        return np.polymul([-f("K_r"), -f("K_f")], ll_num), ll_den
    if name == "leadlag_a1":
        return [-c for c in ll_num], ll_den
    if name == "valve":
        w, z = f("omega_v"), f("zeta_v")
        return [f("K_g") * w**2], [1.0, 2 * z * w, w**2]
    raise KeyError(name)


def _servo(params, **changes):
    p = params
    for k, v in changes.items():
        p = set_value(p, f"servo.{k}", v)
    return p.servo


@pytest.fixture(scope="module")
def variants(params):
    """The reference servo and one with other corners / gains (K_r on, slower filters)."""
    return {
        "reference": params.servo,
        "modified": _servo(
            params,
            omega_s=80.0,
            zeta_s=0.3,
            omega_pf1=150.0,
            omega_pf=25.0,
            alpha=15.0,
            beta=40.0,
            omega_v=120.0,
            zeta_v=0.2,
            K_r=0.05,
        ),  # fmt: skip
        "boundary": _servo(
            params, omega_s=1.0, beta=1.0, omega_v=1.0, zeta_s=0.5, zeta_v=0.5, alpha=3.0, K_r=0.3
        ),  # fmt: skip
    }


# ---------------------------------------------------------------- frequency response
def _linearise(name, servo):
    f, nx = ELEMENTS[name]
    x0 = jnp.zeros((nx, 1))
    u0 = jnp.zeros(1)
    jac = jax.jacfwd(lambda *a: f(servo, *a), argnums=(0, 1, 2, 3))
    (Ax, Au, Aud, Audd), (Cx, Du, Dud, Dudd) = jac(x0, u0, u0, u0)
    A = np.asarray(Ax).reshape(nx, nx)
    B = [np.asarray(M).reshape(nx) for M in (Au, Aud, Audd)]
    C = np.asarray(Cx).reshape(nx)
    D = [float(np.asarray(M).reshape(())) for M in (Du, Dud, Dudd)]
    return A, B, C, D


def _freqresp_package(name, servo, w):
    A, B, C, D = _linearise(name, servo)
    H = []
    for wk in w:
        s = 1j * wk
        b = B[0] + s * B[1] + s**2 * B[2]
        H.append(C @ np.linalg.solve(s * np.eye(len(C)) - A, b) + D[0] + s * D[1] + s**2 * D[2])
    return np.array(H)


@pytest.mark.parametrize("variant", ["reference", "modified", "boundary"])
@pytest.mark.parametrize("name", list(ELEMENTS))
def test_frequency_response(name, variant, variants):
    servo = variants[variant]
    w = np.logspace(-1, 4, 60)
    num, den = _tf(name, servo)
    _, H_ref = signal.freqs(num, den, worN=w)
    H = _freqresp_package(name, servo, w)
    scale = np.max(np.abs(H_ref))
    np.testing.assert_allclose(H, H_ref, rtol=1e-9, atol=1e-12 * scale)


# ---------------------------------------------------------------- time domain
def _simulate_sine(name, servo, freqs, t_end, n):
    """solve_ivp of the package element, six sines at once (one per actuator), vs lsim."""
    f, nx = ELEMENTS[name]
    w = np.asarray(freqs, dtype=float)
    amp = AMPLITUDE.get(name, 1.0)

    def inputs(t):
        return amp * np.sin(w * t), amp * w * np.cos(w * t), -amp * w**2 * np.sin(w * t)

    def rhs(t, x):
        u, ud, udd = inputs(t)
        xdot, _ = f(
            servo, jnp.asarray(x.reshape(nx, -1)), jnp.asarray(u), jnp.asarray(ud), jnp.asarray(udd)
        )
        return np.asarray(xdot).ravel()

    T = np.linspace(0.0, t_end, n)
    sol = solve_ivp(rhs, (0.0, t_end), np.zeros(nx * len(w)), method="DOP853", t_eval=T,
                    rtol=1e-11, atol=1e-14)  # fmt: skip
    assert sol.success
    idx = np.arange(0, n, max(1, n // 400))
    Y = np.stack(
        [
            np.asarray(
                f(servo, jnp.asarray(sol.y[:, k].reshape(nx, -1)), *map(jnp.asarray, inputs(T[k])))[
                    1
                ]
            )
            for k in idx
        ]  # fmt: skip
    )
    num, den = _tf(name, servo)
    ref = np.stack([signal.lsim((num, den), amp * np.sin(wk * T), T)[1] for wk in w], axis=1)
    return Y, ref[idx]


AMPLITUDE = {"lag": 1e6, "hp": 1e6}  # Pa: realistic differential pressures (a0 ~ 1e-2 V)
CASES = {
    # name: (variant, freqs in rad/s, t_end, samples)
    "filter": ("reference", [30, 150, 400, 600, 900, 1500], 0.03, 7501),
    "lag": ("reference", [20, 100, 300, 600, 1000, 2000], 0.02, 5001),
    "hp": ("modified", [2, 10, 25, 60, 150, 400], 0.25, 6001),
    "leadlag": ("reference", [2, 10, 30, 60, 200, 600], 0.2, 5001),
    "leadlag_a1": ("modified", [2, 10, 30, 60, 200, 600], 0.2, 5001),
    "valve": ("reference", [50, 200, 500, 800, 1200, 2000], 0.03, 7501),
}


@pytest.mark.parametrize("name", list(CASES))
def test_sine_response_against_lsim(name, variants):
    variant, freqs, t_end, n = CASES[name]
    servo = variants[variant]
    Y, ref = _simulate_sine(name, servo, freqs, t_end, n)
    # lsim takes the input piecewise linear: relative error ~ (w dt)^2 / 12 (measured)
    wdt = max(freqs) * t_end / (n - 1)
    scale = np.max(np.abs(ref), axis=0)
    assert np.all(scale > 0)
    err = np.max(np.abs(Y - ref), axis=0) / scale
    assert np.all(err < 1e-8 + wdt**2 / 6), err


# ---------------------------------------------------------------- formulas
def test_command_signal_eq22(params):
    rng = np.random.default_rng(22)
    l, ld, ldd = (jnp.asarray(rng.normal(size=6)) for _ in range(3))
    s = params.servo
    d, dd = command_signal(s, l, ld, ldd)
    np.testing.assert_allclose(d, float(s.K_f) * l + float(s.K_rc) * ld, rtol=1e-15)
    np.testing.assert_allclose(dd, float(s.K_f) * ld + float(s.K_rc) * ldd, rtol=1e-15)


def test_seed_literal_high_pass(params):
    """hp_form = "seed_literal": a1dot = omega_pf (a0dot - a1), exactly as printed (eq 25b)."""
    rng = np.random.default_rng(25)
    s = params.servo
    a0, a1 = (jnp.asarray(rng.normal(scale=1e-2, size=6)) for _ in range(2))
    p1, p2 = (jnp.asarray(rng.normal(scale=1e6, size=6)) for _ in range(2))
    a0dot, a1dot = pressure_feedback(s, "seed_literal", a0, a1, p1, p2)
    a0_ref = float(s.omega_pf1) * (
        float(s.K_pf) * (np.asarray(p1) - np.asarray(p2)) - np.asarray(a0)
    )
    np.testing.assert_allclose(a0dot, a0_ref, rtol=1e-14)
    np.testing.assert_allclose(a1dot, float(s.omega_pf) * (a0_ref - np.asarray(a1)), rtol=1e-13)
    _, a1c = pressure_feedback(s, "consistent", a0, a1, p1, p2)
    np.testing.assert_allclose(a1c, a0_ref - float(s.omega_pf) * np.asarray(a1), rtol=1e-13)
    with pytest.raises(ValueError):
        pressure_feedback(s, "bogus", a0, a1, p1, p2)


# ---------------------------------------------------------------- branches switched off
def _rand(rng, scale=1.0):
    return jnp.asarray(rng.normal(scale=scale, size=6))


@pytest.mark.parametrize("value", [0.0, 0.5, 0.999999])
def test_filter_off(params, value):
    s = _servo(params, omega_s=value)
    rng = np.random.default_rng(23)
    x, xd, l, ld, ldd = (_rand(rng) for _ in range(5))
    fb = position_filter(s, x, xd, l, ld, ldd)
    np.testing.assert_array_equal(fb.x_s, l)
    np.testing.assert_array_equal(fb.xdot_s, ld)
    np.testing.assert_array_equal(fb.xddot_s, ldd)
    np.testing.assert_array_equal(fb.dx_s, 0.0)
    np.testing.assert_array_equal(fb.dxdot_s, 0.0)


def test_filter_on_at_threshold(params):
    """omega_s >= 1 means on (the seed's threshold, literally)."""
    s = _servo(params, omega_s=1.0, zeta_s=0.4)
    rng = np.random.default_rng(24)
    x, xd, l, ld, ldd = (_rand(rng) for _ in range(5))
    fb = position_filter(s, x, xd, l, ld, ldd)
    np.testing.assert_array_equal(fb.x_s, x)
    np.testing.assert_array_equal(fb.xdot_s, xd)
    np.testing.assert_allclose(
        fb.xddot_s, np.asarray(l) - 0.8 * np.asarray(xd) - np.asarray(x), rtol=1e-14
    )
    np.testing.assert_array_equal(fb.dx_s, xd)
    np.testing.assert_array_equal(fb.dxdot_s, fb.xddot_s)


@pytest.mark.parametrize("value", [0.0, 0.999999])
def test_lead_lag_off(params, value):
    s = _servo(params, beta=value, K_r=0.07)
    rng = np.random.default_rng(27)
    e, d, dd, a1, a1d = (_rand(rng) for _ in range(5))
    fb = FilterOut(*(_rand(rng) for _ in range(5)))
    e_out, edot = lead_lag(s, e, d, dd, a1, a1d, fb)
    ref = (
        np.asarray(d)
        - np.asarray(a1)
        - 0.07 * np.asarray(fb.xdot_s)
        - float(s.K_f) * np.asarray(fb.x_s)
    )
    np.testing.assert_allclose(e_out, ref, rtol=1e-14, atol=1e-14)
    np.testing.assert_array_equal(edot, 0.0)


@pytest.mark.parametrize("value", [0.0, 0.999999])
def test_valve_off(params, value):
    s = _servo(params, omega_v=value)
    rng = np.random.default_rng(29)
    Q0, Qd, e = (_rand(rng) for _ in range(3))
    Q, dQ, dQd = servo_valve(s, Q0, Qd, e)
    np.testing.assert_allclose(Q, float(s.K_g) * np.asarray(e), rtol=1e-15)
    np.testing.assert_array_equal(dQ, 0.0)
    np.testing.assert_array_equal(dQd, 0.0)


# ---------------------------------------------------------------- vmap over mixed batches
def _chain(servo, x, xd, e, Q0, Qd, a0, a1, l, ld, ldd, p1, p2, lc, lcd, lcdd):
    """The servo loop of one vector-field evaluation (same order as _vector_field)."""
    delta, deltadot = command_signal(servo, lc, lcd, lcdd)
    fb = position_filter(servo, x, xd, l, ld, ldd)
    a0dot, a1dot = pressure_feedback(servo, "consistent", a0, a1, p1, p2)
    e_used, edot = lead_lag(servo, e, delta, deltadot, a1, a1dot, fb)
    Q, dQ, dQd = servo_valve(servo, Q0, Qd, e_used)
    return jnp.stack([*fb, a0dot, a1dot, e_used, edot, Q, dQ, dQd])


_chain_jit = jax.jit(_chain)
_chain_vmap = jax.jit(jax.vmap(_chain, in_axes=(0,) + (None,) * 15))


def _chain_inputs(rng):
    sc = [1e-3, 1e-2, 1e-2, 1e-3, 1.0, 1e-2, 1e-2, 2.8, 0.05, 0.5, 1e6, 1e6, 2.8, 0.05, 0.5]
    return [jnp.asarray(rng.normal(scale=s, size=6)) for s in sc]


def _stack(servos):
    return jax.tree.map(lambda *xs: jnp.stack(xs), *servos)


@pytest.fixture(scope="module")
def mixed_servos(params, branches_off):
    on, off = params.servo, branches_off.servo
    return [
        on,
        off,
        _servo(params, omega_s=0.0),
        _servo(params, beta=0.0, K_r=0.05),
        _servo(params, omega_v=0.0),
        _servo(params, omega_s=0.0, omega_v=0.0),
        _servo(params, omega_s=1.0, beta=0.999, omega_v=1.0),
    ]


def test_vmap_mixed_batch_matches_individual(mixed_servos):
    rng = np.random.default_rng(90)
    inputs = _chain_inputs(rng)
    batch = np.asarray(_chain_vmap(_stack(mixed_servos), *inputs))
    for k, s in enumerate(mixed_servos):
        alone = np.asarray(_chain_jit(s, *inputs))
        np.testing.assert_allclose(batch[k], alone, rtol=1e-14, atol=1e-300)
    # the batch really does mix behaviours: member 1 (all off) has zero filter/valve rates
    # rows: x_s, xdot_s, xddot_s, dx_s, dxdot_s, a0dot, a1dot, e, edot, Q0, dQ0, dQdot0
    assert np.all(batch[1, 3:5] == 0) and np.all(batch[1, 8] == 0) and np.all(batch[1, 10:] == 0)
    assert np.all(batch[0, [3, 4, 8, 10, 11]] != 0)


def test_vmap_vector_field_mixed_batch(params, branches_off, y0, command):
    """The whole vector field, vmapped over Servo parameters mixing on and off members."""
    servos = [
        params.servo,
        branches_off.servo,
        _servo(params, beta=0.0),
        _servo(params, omega_s=0.0),
    ]

    def f(servo, y):
        p = eqx.tree_at(lambda q: q.servo, params, servo)
        return ddts_jax.vector_field(0.1, y, (p, command)).to_flat()

    # perturb the rest state so that every servo path is exercised
    rng = np.random.default_rng(5)
    y = ddts_jax.State.from_flat(
        y0.to_flat() + 1e-3 * rng.normal(size=90) * ddts_jax.State.typical_scale().to_flat()
    )
    batch = np.asarray(jax.jit(jax.vmap(f, in_axes=(0, None)))(_stack(servos), y))
    f1 = jax.jit(f)
    for k, s in enumerate(servos):
        np.testing.assert_allclose(batch[k], np.asarray(f1(s, y)), rtol=1e-12, atol=1e-300)
    assert not np.allclose(batch[0], batch[1])


def test_gradients_finite_for_switched_off(mixed_servos):
    rng = np.random.default_rng(91)
    inputs = _chain_inputs(rng)
    wts = jnp.asarray(rng.normal(size=(12, 6)))
    loss = jax.jit(jax.grad(lambda s: jnp.sum(wts * _chain(s, *inputs))))
    for s in mixed_servos:
        g = loss(s)
        for leaf in jax.tree.leaves(g):
            assert np.all(np.isfinite(np.asarray(leaf)))
    # exactly at zero corner frequency too, and through the whole batch
    gb = jax.jit(jax.vmap(jax.grad(lambda s: jnp.sum(wts * _chain(s, *inputs)))))(
        _stack(mixed_servos)
    )
    for leaf in jax.tree.leaves(gb):
        assert np.all(np.isfinite(np.asarray(leaf)))
    # a switched-off element's corner frequency has no influence
    g_off = loss(mixed_servos[1])
    assert float(g_off.omega_s) == 0.0 and float(g_off.omega_v) == 0.0 and float(g_off.beta) == 0.0
    assert float(g_off.zeta_s) == 0.0 and float(g_off.zeta_v) == 0.0 and float(g_off.alpha) == 0.0


def test_vector_field_gradient_finite_branches_off(branches_off, command):
    """d(vector field)/d(servo parameters) is finite with all three elements switched off
    (the unused branches' divisions by omega_s, omega_v must not leak NaN)."""
    y = ddts_jax.initial_state(branches_off, command)
    rng = np.random.default_rng(6)
    y = ddts_jax.State.from_flat(
        y.to_flat() + 1e-3 * rng.normal(size=90) * ddts_jax.State.typical_scale().to_flat()
    )

    def f(servo):
        p = eqx.tree_at(lambda q: q.servo, branches_off, servo)
        return ddts_jax.vector_field(0.1, y, (p, command)).to_flat()

    jac = jax.jit(jax.jacfwd(f))(branches_off.servo)
    for name in ddts_jax.numeric_keys():
        if name.startswith("servo."):
            leaf = getattr(jac, name.split(".")[1])
            assert np.all(np.isfinite(np.asarray(leaf))), name
    assert np.all(np.asarray(jac.omega_s) == 0) and np.all(np.asarray(jac.omega_v) == 0)
    assert np.any(np.asarray(jac.K_f) != 0)

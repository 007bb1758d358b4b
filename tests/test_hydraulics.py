"""Actuator hydraulics, friction, inertia and flexibility (seed eqs 30-43).

References: Merritt's oil-column stiffness k_h = beta_e (A_1^2/V_1 + A_2^2/V_2) and the
natural frequency sqrt(k_h/m) of a mass on it; the static leakage balance of model-notes
4.8; eq 43 literally; eq 35 in the unsimplified form derived in model-notes 4.3; eqs 30-33.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ddts_jax.model._actuator import (
    actuator_inertia,
    coulomb_coefficient,
    lateral_stiffness,
    oil_column_stiffness,
    piston_force,
    pressure_rates,
    volumes,
)

STROKES = np.array([2.2, 2.5, 2.8, 3.1, 3.4])  # l_0 ... l_0 + l_pm of the reference set


def _blocked(params):
    """Valve blocked: no valve flow-pressure coefficient, no leakage, no damping/friction."""
    hyd = eqx.tree_at(
        lambda h: (h.K_c, h.C_p), params.hydraulics, (jnp.asarray(0.0), jnp.asarray(0.0))
    )
    fr = eqx.tree_at(
        lambda f: (f.B_p, f.F_f), params.friction, (jnp.asarray(0.0), jnp.asarray(0.0))
    )
    return hyd, fr


def _merritt(params, l_p):
    h, a = params.hydraulics, params.actuator
    beta, A1, A2 = float(h.beta_e), float(h.A_1), float(h.A_2)
    V1 = float(h.V_01) + A1 * (l_p - float(a.l_0))
    V2 = float(h.V_02) - A2 * (l_p - float(a.l_0))
    return beta * (A1**2 / V1 + A2**2 / V2)


def test_volumes_eq39(params):
    V1, V2 = volumes(params.hydraulics, params.actuator, jnp.asarray(STROKES))
    h = params.hydraulics
    np.testing.assert_allclose(V1, float(h.V_01) + float(h.A_1) * (STROKES - 2.2), rtol=1e-14)
    np.testing.assert_allclose(V2, float(h.V_02) - float(h.A_2) * (STROKES - 2.2), rtol=1e-14)
    assert np.all(np.asarray(V2) > 0)


def test_oil_column_stiffness_linearised(params):
    """dF/dl at fixed oil mass = -k_h: jacfwd of F_p(p) along the pdot that a unit ldot makes."""
    hyd, fr = _blocked(params)
    act = params.actuator
    l = jnp.asarray(STROKES)
    z = jnp.zeros_like(l)

    def dF_dl(l):
        # d p / d l = pdot / ldot with ldot = 1 (pdot is linear in ldot with Q0 = 0)
        p1d, p2d = pressure_rates(hyd, act, l, jnp.ones_like(l), z, z, z)
        _, dF = jax.jvp(lambda p1, p2: piston_force(hyd, fr, z, p1, p2), (z, z), (p1d, p2d))
        return dF

    k_ref = _merritt(params, STROKES)
    np.testing.assert_allclose(-np.asarray(dF_dl(l)), k_ref, rtol=1e-13)
    np.testing.assert_allclose(oil_column_stiffness(hyd, act, l), k_ref, rtol=1e-13)


@pytest.mark.parametrize("l_mid", [2.3, 2.8, 3.3])
def test_oil_column_stiffness_integrated(params, l_mid):
    """Integrate dp/dl = pdot/ldot over a small stroke (nonlinear V(l)) and difference F(l)."""
    hyd, fr = _blocked(params)
    act = params.actuator
    f = jax.jit(
        lambda l, p: jnp.stack(
            pressure_rates(hyd, act, l, jnp.ones_like(l), p[0], p[1], jnp.zeros_like(l))
        )
    )
    rhs = lambda l, p: np.asarray(f(jnp.asarray([l]), jnp.asarray(p.reshape(2, 1)))).ravel()  # noqa: E731
    dl = 1e-4
    sol = solve_ivp(rhs, (l_mid - dl, l_mid + dl), np.zeros(2), method="DOP853",
                    rtol=1e-12, atol=1e-6, dense_output=True)  # fmt: skip
    F = lambda l: float(piston_force(hyd, fr, 0.0, *sol.sol(l)))  # noqa: E731
    h = 0.5e-4
    dF = (F(l_mid + h) - F(l_mid - h)) / (2 * h)
    assert dF == pytest.approx(-_merritt(params, l_mid), rel=1e-6)


@pytest.fixture(scope="module")
def mass_on_oil(params):
    hyd, fr = _blocked(params)
    act = params.actuator

    @jax.jit
    def rhs(y, m):
        l, ld, p1, p2 = y[0:1], y[1:2], y[2:3], y[3:4]
        p1d, p2d = pressure_rates(hyd, act, l, ld, p1, p2, jnp.zeros(1))
        F = piston_force(hyd, fr, ld, p1, p2)
        return jnp.concatenate([ld, F / m, p1d, p2d])

    return rhs


@pytest.mark.parametrize("l_eq, m", [(2.8, 1000.0), (2.4, 5000.0), (3.25, 300.0)])
def test_mass_on_oil_columns_frequency(params, mass_on_oil, l_eq, m):
    """m lddot = F_p(p1, p2, ldot), valve blocked: oscillates at sqrt(k_h/m)/(2 pi)."""
    f_ref = np.sqrt(_merritt(params, l_eq) / m) / (2 * np.pi)
    periods = 8
    t_end = periods / f_ref
    y0 = np.array([l_eq, 1e-4, 0.0, 0.0])  # at the oil's rest length, small velocity
    rhs = lambda t, y: np.asarray(mass_on_oil(jnp.asarray(y), m))  # noqa: E731
    # zero crossings of ldot: an event
    ev = lambda t, y: y[1]  # noqa: E731
    atol = [1e-12, 1e-12, 1e-3, 1e-3]
    sol = solve_ivp(rhs, (0, t_end), y0, method="DOP853", rtol=1e-11, atol=atol, events=ev)
    assert sol.success
    tc = sol.t_events[0]
    assert len(tc) >= 2 * periods - 1
    f_meas = (len(tc) - 1) / (2 * (tc[-1] - tc[0]))
    assert f_meas == pytest.approx(f_ref, rel=5e-3)  # the brief's 0.5 %
    assert f_meas == pytest.approx(f_ref, rel=1e-6)  # small amplitude: measured 2e-9
    # no damping anywhere: the amplitude of l stays constant
    assert np.max(np.abs(sol.y[1])) == pytest.approx(1e-4, rel=1e-6)


def test_static_leakage_balance(params):
    """Model-notes 4.8: Q0 = 2 (K_c + C_p) p1, p2 = -p1, ldot = 0 -> pdot = 0."""
    hyd, act = params.hydraulics, params.actuator
    rng = np.random.default_rng(48)
    p1 = jnp.asarray(rng.uniform(-2e6, 2e6, 6))
    l = jnp.asarray(rng.uniform(2.2, 3.4, 6))
    Q0 = 2 * (hyd.K_c + hyd.C_p) * p1
    p1d, p2d = pressure_rates(hyd, act, l, jnp.zeros(6), p1, -p1, Q0)
    scale = float(hyd.beta_e) / 1e-3 * np.abs(np.asarray(Q0)).max()  # size of one term
    np.testing.assert_allclose(p1d, 0.0, atol=1e-13 * scale)
    np.testing.assert_allclose(p2d, 0.0, atol=1e-13 * scale)
    # a different split leaves the piston-leakage imbalance C_p (2 - 1.9) p1
    p1d, _ = pressure_rates(hyd, act, l, jnp.zeros(6), p1, -0.9 * p1, Q0)
    V1, _ = volumes(hyd, act, l)
    np.testing.assert_allclose(p1d, hyd.beta_e / V1 * 0.1 * hyd.C_p * p1, rtol=1e-6)


def test_pressure_rates_eq40(params):
    """Eq 40 term by term with random inputs."""
    hyd, act = params.hydraulics, params.actuator
    rng = np.random.default_rng(40)
    l, ld = rng.uniform(2.2, 3.4, 6), rng.normal(scale=0.1, size=6)
    p1, p2 = rng.normal(scale=1e6, size=(2, 6))
    Q0 = rng.normal(scale=1e-3, size=6)
    got = pressure_rates(hyd, act, *(jnp.asarray(x) for x in (l, ld, p1, p2, Q0)))
    b, A1, A2, Kc, Cp = (float(x) for x in (hyd.beta_e, hyd.A_1, hyd.A_2, hyd.K_c, hyd.C_p))
    V1 = float(hyd.V_01) + A1 * (l - 2.2)
    V2 = float(hyd.V_02) - A2 * (l - 2.2)
    ref1 = b / V1 * (Q0 - 2 * Kc * p1 - Cp * (p1 - p2) - A1 * ld)
    ref2 = b / V2 * (-Q0 - 2 * Kc * p2 + Cp * (p1 - p2) + A2 * ld)
    np.testing.assert_allclose(got[0], ref1, rtol=1e-12)
    np.testing.assert_allclose(got[1], ref2, rtol=1e-12)


def test_coulomb_coefficient_eq43(params, ref):
    viscous = ref["coulomb_band_viscous"].value  # (`ref` is reused below for eq 43)
    fr = params.friction
    v_bw = float(fr.v_bw)
    v = np.array(
        [
            -1.0,
            -v_bw,
            -0.999 * v_bw,
            -0.3 * v_bw,
            0.0,
            0.3 * v_bw,
            0.999 * v_bw,
            v_bw,
            2 * v_bw,
            5.0,
        ]
    )
    ref = np.where(np.abs(v) >= v_bw, np.sign(v), v / v_bw)
    np.testing.assert_allclose(coulomb_coefficient(fr, jnp.asarray(v)), ref, rtol=1e-15, atol=0)
    # piston force eq 41 with friction
    hyd = params.hydraulics
    p1, p2 = 1.2e6, -0.4e6
    F = piston_force(hyd, fr, jnp.asarray(v), p1, p2)
    F_ref = float(hyd.A_1) * p1 - float(hyd.A_2) * p2 - float(fr.B_p) * v - ref * float(fr.F_f)
    np.testing.assert_allclose(F, F_ref, rtol=1e-14)
    # inside the band: viscous F_f / v_bw (model-notes 4.9: 8e4 N s/m)
    dF = jax.grad(lambda x: piston_force(hyd, fr, x, 0.0, 0.0))(0.0)
    assert float(dF) == pytest.approx(-(float(fr.B_p) + viscous), rel=1e-14)


def _k_e_unsimplified(params, l_p):
    """Eq 35 as derived in model-notes 4.3, with the printed denominator."""
    a = params.actuator
    EI, l_c, l_r = float(a.EI_r), float(a.l_c), float(a.l_r)
    l_r1 = l_p - l_c
    l_r2 = l_r - l_r1
    return 3 * EI * (l_r * l_c - l_r1 * (l_p - l_r)) ** 2 / (l_r1**2 * l_r2**2 * l_c**2 * l_r)


def _k_e_beam(params, l_p):
    """Independent: rod on pins at piston and table, seal load; chord from the rigid cylinder.

    The rod is a simply supported beam of length l_r (piston at x = l_p - l_r, table at
    x = l_p); its stiffness against a point load at the seal (distances a = l_r2 from the
    piston, b = l_r1 from the table) is 3 EI l_r / (a^2 b^2) (k_r, eq 34).  A seal
    displacement y_e rotates the rigid cylinder, moving the piston end by y_e (l_p - l_r)/l_c;
    the relative deflection d at the seal is y_e minus the chord there."""
    a = params.actuator
    EI, l_c, l_r = float(a.EI_r), float(a.l_c), float(a.l_r)
    b = l_p - l_c
    aa = l_r - b
    k_r = 3 * EI * l_r / (aa**2 * b**2)
    chord = ((l_p - l_r) / l_c) * (b / l_r)  # piston displacement, linearly to 0 at the table
    return k_r * (1.0 - chord) ** 2


def test_lateral_stiffness_eq35(params):
    l = np.linspace(2.2, 3.4, 13)
    k = np.asarray(lateral_stiffness(params.actuator, jnp.asarray(l)))
    np.testing.assert_allclose(k, _k_e_unsimplified(params, l), rtol=1e-12)
    np.testing.assert_allclose(k, _k_e_beam(params, l), rtol=1e-12)
    a = params.actuator
    k_r = 3 * float(a.EI_r) * float(a.l_r) / ((l - 1.9) ** 2 * (1.7 - (l - 1.9)) ** 2)  # eq 34
    assert np.all(k <= k_r * (1 + 1e-12))  # the cylinder's rotation relieves the rod


def test_bending_frequencies_listed_in_notes(params, ref):
    """f_e = sqrt(k_e/m_q)/(2 pi) = 112.8 / 64.1 / 47.8 / 39.7 / 34.9 Hz (model-notes 5)."""
    l = jnp.asarray(ref["bending_strokes"].value)
    k = lateral_stiffness(params.actuator, l)
    _, m_q = actuator_inertia(params.actuator, l)
    f_e = np.sqrt(np.asarray(k) / float(m_q)) / (2 * np.pi)
    print("f_e", np.round(f_e, 4).tolist(), "Hz")
    ref["bending_frequencies"].check(f_e)


def test_actuator_inertia_eqs30_33(params):
    a = params.actuator
    l = jnp.asarray(STROKES)
    I_A, m_q = actuator_inertia(a, l)
    m_p, l_r, I_Ac, l_c = 115.0, 1.7, 144.0, 1.9
    I_p = m_p * l_r**2 / 12  # eq 30
    np.testing.assert_allclose(
        I_A, I_Ac + I_p + m_p * (STROKES - l_r / 2) ** 2, rtol=1e-14
    )  # eq 31
    assert float(m_q) == pytest.approx(I_Ac / l_c**2 + m_p / 2, rel=1e-14)  # eq 33
    # reference values
    np.testing.assert_allclose(
        I_A, [381.28333333, 484.78333333, 608.98333333, 753.88333333, 919.48333333], rtol=1e-9
    )
    assert float(m_q) == pytest.approx(97.38919668, rel=1e-9)
    # model-notes 4.5: the mass matrix needs I_A > m_q l_c^2 over the stroke
    assert np.all(np.asarray(I_A) > float(m_q) * l_c**2)

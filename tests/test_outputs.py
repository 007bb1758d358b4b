"""Absolute chamber pressures, pressure-range and stroke-failure diagnostics (`_outputs`)."""

from __future__ import annotations

import types

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

import ddts_jax
from ddts_jax.solving._outputs import (
    absolute_pressures,
    format_pressure_excursions,
    format_stroke_failure,
    null_pressure,
    pressure_excursions,
    stroke_failure,
    supply_pressure,
)


def test_null_pressure_of_a_symmetric_four_way_valve_is_half_the_supply():
    """Orifice equations of a symmetric, slightly underlapped four-way spool valve (Merritt
    5.2), supply p_s, return 0: Q = c w (u +- x) sqrt(dp).  Port 1 (to the cap side) is fed
    from supply through (u + x) and drains to return through (u - x); port 2 the opposite.
    At x = 0 with the port blocked (Q1 = 0) the pressure is p_s / 2, and about it the flows
    take the seed's form (eq 38) Q1 = Q0 - k p1, Q2 = Q0 + k p2 with p = P - p_s / 2 and
    the same k (= 2 K_c) for both ports, Q0 = K_q x."""
    p_s, c, u = 21e6, 1e-6, 1e-5

    def q1(P, x):  # into chamber 1
        return c * (u + x) * np.sqrt(p_s - P) - c * (u - x) * np.sqrt(P)

    def q2(P, x):  # out of chamber 2
        return c * (u + x) * np.sqrt(P) - c * (u - x) * np.sqrt(p_s - P)

    P1 = brentq(lambda P: q1(P, 0.0), 0.0, p_s, xtol=1e-9)
    P2 = brentq(lambda P: q2(P, 0.0), 0.0, p_s, xtol=1e-9)
    assert abs(P1 / null_pressure(p_s) - 1) < 1e-12 and abs(P2 / null_pressure(p_s) - 1) < 1e-12
    h, P0 = 1.0, p_s / 2
    k1 = -(q1(P0 + h, 0) - q1(P0 - h, 0)) / (2 * h)
    k2 = (q2(P0 + h, 0) - q2(P0 - h, 0)) / (2 * h)
    kq1 = (q1(P0, 1e-9) - q1(P0, -1e-9)) / 2e-9
    kq2 = (q2(P0, 1e-9) - q2(P0, -1e-9)) / 2e-9
    assert k1 > 0 and abs(k1 / k2 - 1) < 1e-9 and abs(kq1 / kq2 - 1) < 1e-9


def _fake(p1, p2, t=None):
    p1, p2 = np.asarray(p1, float), np.asarray(p2, float)
    t = np.arange(p1.shape[0]) * 0.01 if t is None else t
    return types.SimpleNamespace(t=t, p1=p1, p2=p2, valid=np.ones(t.shape, bool))


def test_absolute_pressures_and_excursions():
    n = 50
    p1 = np.zeros((n, 6))
    p2 = np.zeros((n, 6))
    p1[10:20, 2] = -4.6e6  # leg 3: P1 = 3.5 - 4.6 < 0 at p_s = 7 MPa
    p2[30:33, 4] = 3.6e6  # leg 5: P2 = 7.1 > p_s
    sol = _fake(p1, p2)
    P1, P2 = absolute_pressures(sol, 7e6)
    np.testing.assert_allclose(P1[15, 2], -1.1e6)
    np.testing.assert_allclose(P2[0], 3.5e6)
    ex = pressure_excursions(sol, 7e6)
    assert [(e.leg, e.chamber, e.bound, e.n_samples) for e in ex] == [
        (3, "p1", "below 0", 10), (5, "p2", "above p_s", 3)]  # fmt: skip
    assert ex[0].t_first == pytest.approx(0.10) and ex[0].t_last == pytest.approx(0.19)
    assert ex[0].extreme == pytest.approx(-1.1e6)
    lines = format_pressure_excursions(ex, 7e6)
    assert lines[0] == ("leg 3 cap-side pressure p1 below 0 (down to -1.1 MPa absolute, "
                        "supply p_s = 7 MPa) at t = 0.1 .. 0.19 s (10 samples)")  # fmt: skip
    assert "deviations from the valve null pressure p_s/2 = 3.5 MPa" in lines[-1]
    assert pressure_excursions(sol, 21e6) == []


def test_supply_pressure_from_params_or_argument(params):
    with pytest.raises(ValueError, match="set hydraulics.p_s"):
        supply_pressure(params)  # the reference file has no p_s
    assert supply_pressure(params, 2.1e7) == 2.1e7
    with_ps = types.SimpleNamespace(hydraulics=types.SimpleNamespace(p_s=jnp.asarray(2.0e7)))
    assert supply_pressure(with_ps) == 2.0e7
    with pytest.raises(ValueError, match="must be a positive"):
        supply_pressure(None, -1.0)


def test_stroke_failure_synthetic_lower_end(params):
    lo = float(params.actuator.l_0)
    t = np.arange(5) * 1e-3
    l_p = np.full((5, 6), 2.8)
    l_p[:, 1] = lo + 1e-3 - 0.2 * t  # leg 2 retracting at 0.2 m/s
    ldot = np.zeros((5, 6))
    ldot[:, 1] = -0.2
    sol = types.SimpleNamespace(status=3, t=t, valid=np.ones(5, bool), l_p=l_p, ldot_p=ldot,
                                t_end=0.005)  # fmt: skip
    hits = stroke_failure(sol, params)
    assert [(h.leg, h.end) for h in hits] == [(2, "lower")]
    assert hits[0].l_p == pytest.approx(lo, abs=1e-9)
    assert format_stroke_failure(hits) == ("leg 2 reached the lower end of its stroke (fully "
                                           "retracted, l_0 = 2.2 m) at t = 0.005 s")  # fmt: skip
    assert stroke_failure(types.SimpleNamespace(status=0), params) == []


def test_stroke_failure_names_the_leg_of_a_real_run(params, command):
    """Heave up, sideways and a little along z: leg 6 is the first to reach l_0 + l_pm (the
    commanded leg lengths say so, kinematics alone), at about 0.37 s."""
    cmd = eqx.tree_at(lambda c: c.delta, command, jnp.array([-0.45, 0.5, 0.2, 0.0, 0.0, 0.0]))
    ts = np.linspace(0.0, 0.6, 601)
    l_c = np.asarray(jax.vmap(lambda t: ddts_jax.actuator_lengths(params, cmd.pose(t)))(ts))
    hi = float(params.actuator.l_0 + params.actuator.l_pm)
    first = np.argmax(np.any(l_c > hi, axis=0)[None] & (l_c > hi), axis=0)
    assert np.flatnonzero(np.any(l_c > hi, axis=0)).tolist() == [5] and 0.3 < ts[first[5]] < 0.45
    sol = ddts_jax.simulate(params, cmd, 0.6, rate=1000.0, throw=False)
    assert int(sol.status) == 3
    hits = stroke_failure(sol, params)
    assert [(h.leg, h.end) for h in hits] == [(6, "upper")]
    assert abs(hits[0].l_p - hi) < 1e-4 and 0.3 < hits[0].t < 0.5
    assert format_stroke_failure(hits).startswith("leg 6 reached the upper end of its stroke "
                                                  "(fully extended, l_0 + l_pm = 3.4 m) at t = ")

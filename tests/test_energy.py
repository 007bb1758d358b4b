"""Energy conservation of the full vector field (`simulate` with a custom initial State).

With the servo and hydraulics disconnected and no damping or friction the table is a
conservative mechanical system; with the valve blocked (Q0 = 0), no leakage and no damping
the oil columns are conservative springs.  Cases (bending off, 1 s, Tsit5 at rtol 1e-10):

1. massless actuators (m_p = I_Ac = 0), hydraulics disconnected (A_1 = A_2 = 0), weak
   gravity (potential -m_T g x_I): T + V conserved to integrator tolerance;
2. reference actuator masses, hydraulics disconnected: the seed's dropped velocity terms
   (model-notes 4.7) make the energy drift -- small but clearly nonzero;
3. massless actuators, oil springs (valve blocked), full gravity balanced by the static
   pressures: T - m_T g x_I + sum of the chambers' stored energies conserved.

Stored energy of a chamber with pdot = -beta Vdot / V (eq 40 with Q0 = K_c = C_p = 0):
p(V) = p0 - beta ln(V/V0); the oil does work p dV on the piston (A_1 p1 ldot = p1 Vdot_1,
-A_2 p2 ldot = p2 Vdot_2), so U(V) = -int_{V0}^{V} p dV
= -[p0 (V - V0) - beta (V ln(V/V0) - V + V0)] (checked on a 1-D oscillator below).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import ddts_jax
from ddts_jax.model._actuator import volumes
from ddts_jax.model._dynamics import table_block
from ddts_jax.model._kinematics import actuator_frames, rotation_matrix
from ddts_jax.model._params import ModelOptions

T1 = 1.0
RATE = 200.0
RTOL = 1e-10


def chamber_energy(p0, beta, V0, V):
    """Energy stored in an oil column compressed from (p0, V0) to V with pdot = -beta Vdot/V."""
    return -(p0 * (V - V0) - beta * (V * np.log(V / V0) - V + V0))


def test_chamber_energy_formula_on_a_1d_oscillator():
    """Sign check of `chamber_energy`: a mass on one oil column (m xddot = A p,
    pdot = -beta A xdot / V, V = V0 + A x) conserves 1/2 m xdot^2 + U(V)."""
    m, A, beta, V0, p0 = 50.0, 0.02, 7e8, 0.015, 2e5

    def f(t, y):
        x, xd, p = y
        return [xd, A * p / m, -beta * A * xd / (V0 + A * x)]

    sol = solve_ivp(f, (0, 0.5), [0.0, 0.8, p0], method="DOP853", rtol=1e-12, atol=1e-14,
                    dense_output=False, t_eval=np.linspace(0, 0.5, 501))  # fmt: skip
    x, xd, p = sol.y
    V = V0 + A * x
    E = 0.5 * m * xd**2 + chamber_energy(p0, beta, V0, V)
    T = 0.5 * m * xd**2
    assert np.ptp(x) > 1e-3  # real compression (nonlinear range of ln)
    assert np.abs(E - E[0]).max() < 1e-9 * T.max()
    # and the opposite sign is not conserved
    E_wrong = 0.5 * m * xd**2 - chamber_energy(p0, beta, V0, V)
    assert np.abs(E_wrong - E_wrong[0]).max() > 0.1 * T.max()
    # p follows p0 - beta ln(V/V0)
    np.testing.assert_allclose(p, p0 - beta * np.log(V / V0), rtol=0, atol=1e-6 * beta)


def _base(params, *, massless, hydraulics, g):
    p = eqx.tree_at(lambda q: q.model, params, ModelOptions(bending=False))
    changes = {
        "friction.B_p": 0.0,
        "friction.F_f": 0.0,
        "hydraulics.K_c": 0.0,
        "hydraulics.C_p": 0.0,
        "servo.K_g": 0.0,  # valve blocked: Q0'' = omega_v^2 (K_g e - ...) keeps Q0 = 0
        "table.g": g,
    }
    if massless:
        changes.update({"actuator.m_p": 0.0, "actuator.I_Ac": 0.0})
    if not hydraulics:
        changes.update({"hydraulics.A_1": 0.0, "hydraulics.A_2": 0.0})
    for key, value in changes.items():
        p = ddts_jax.set_value(p, key, value)
    return p


def _initial(pose, v_T, omega, p1=None, p2=None):
    y = ddts_jax.State.zeros()
    kw = dict(r_I=jnp.asarray(pose[:3]), euler=jnp.asarray(pose[3:]), v_T=jnp.asarray(v_T),
              omega=jnp.asarray(omega))  # fmt: skip
    if p1 is not None:
        kw.update(p1=jnp.asarray(p1), p2=jnp.asarray(p2))
    return eqx.tree_at(lambda s: [getattr(s, k) for k in kw], y, list(kw.values()))


def _energies(p, sol, p1_0=None, p2_0=None):
    """(kinetic, potential, hydraulic) at every sample, from the package's mass matrix."""
    st = sol.state

    def one(r, E, v, w):
        A = rotation_matrix(E)
        frames = actuator_frames(p, r, A)
        u = jnp.concatenate([v, w])
        return 0.5 * u @ table_block(p, frames) @ u

    T = np.asarray(jax.vmap(one)(st.r_I, st.euler, st.v_T, st.omega))
    V_g = -float(p.table.m_T * p.table.g) * np.asarray(st.r_I[:, 0])
    U = np.zeros_like(T)
    if p1_0 is not None:
        hyd, act = p.hydraulics, p.actuator
        V1, V2 = (np.asarray(v) for v in volumes(hyd, act, sol.l_p))
        V10, V20 = V1[0], V2[0]
        beta = float(hyd.beta_e)
        U = (chamber_energy(p1_0, beta, V10, V1) + chamber_energy(p2_0, beta, V20, V2)).sum(-1)
        # the integrated pressures follow the adiabatic law p = p0 - beta ln(V/V0)
        np.testing.assert_allclose(sol.p1, p1_0 - beta * np.log(V1 / V10), rtol=0, atol=1e-3)
        np.testing.assert_allclose(sol.p2, p2_0 - beta * np.log(V2 / V20), rtol=0, atol=1e-3)
    return T, V_g, U


def _run(p, command, y0):
    sol = ddts_jax.simulate(p, command, T1, rate=RATE, y0=y0, rtol=RTOL)
    assert int(sol.status) == 0
    l = np.asarray(sol.l_p)
    assert 2.3 < l.min() and l.max() < 3.3, (l.min(), l.max())  # inside the stroke
    return sol


POSE0 = np.array([-2.69, 0.0, 0.0, 0.0, 0.0, 0.0])
V0_FREE = np.array([-0.2, 0.05, -0.04])  # upward against weak gravity, returns by t = 1 s
W0_FREE = np.array([0.10, -0.08, 0.12])


@pytest.fixture(scope="module")
def static(command):
    return ddts_jax.StaticCommand(x0=jnp.asarray(POSE0), external=command.external)


@pytest.fixture(scope="module")
def free_massless(params, static):
    p = _base(params, massless=True, hydraulics=False, g=0.4)
    return p, _run(p, static, _initial(POSE0, V0_FREE, W0_FREE))


@pytest.fixture(scope="module")
def free_reference_actuators(params, static):
    p = _base(params, massless=False, hydraulics=False, g=0.4)
    return p, _run(p, static, _initial(POSE0, V0_FREE, W0_FREE))


def test_energy_conserved_massless_actuators(free_massless):
    p, sol = free_massless
    T, V_g, _ = _energies(p, sol)
    E = T + V_g
    drift = np.abs(E - E[0]).max() / T.max()
    print(f"massless, disconnected: max |E - E0| / max T = {drift:.3e}")
    # the table really moved and exchanged kinetic and potential energy
    assert np.ptp(np.asarray(sol.pose[:, 3:]), axis=0).min() > 0.05
    assert np.ptp(T) > 0.1 * T.max()
    assert drift < 1e-9


def test_energy_drift_with_reference_actuators_is_small_but_nonzero(free_reference_actuators):
    """Documents model-notes 4.7: the seed keeps only the table's velocity terms, so with
    massive actuators the energy is not conserved (there: ~1e-4 of the peak kinetic energy
    in 1 s); integrator error alone is < 1e-9 (massless case)."""
    p, sol = free_reference_actuators
    T, V_g, _ = _energies(p, sol)
    E = T + V_g
    drift = np.abs(E - E[0]).max() / T.max()
    print(f"reference actuators, disconnected: max |E - E0| / max T = {drift:.3e}")
    assert 1e-7 < drift < 1e-2


@pytest.fixture(scope="module")
def oil_springs(params, static):
    p = _base(params, massless=True, hydraulics=True, g=float(params.table.g))
    # static pressures at POSE0: sum F_i J_i = -gravity, p1 = F / (A_1 + A_2), p2 = -p1
    from ddts_jax.model._equilibrium import static_pressures

    _, p1 = static_pressures(p, static, jnp.asarray(POSE0), 0.0)
    p1 = np.asarray(p1)
    y0 = _initial(POSE0, [0.15, -0.2, 0.1], [0.4, -0.3, 0.5], p1, -p1)
    return p, _run(p, static, y0), p1, -p1


def test_energy_conserved_oil_springs(oil_springs):
    p, sol, p1_0, p2_0 = oil_springs
    T, V_g, U = _energies(p, sol, p1_0, p2_0)
    E = T + V_g + U
    drift = np.abs(E - E[0]).max() / T.max()
    print(f"oil springs: max |E - E0| / max T = {drift:.3e}; max U / max T = {U.max() / T.max():.3f}")
    assert np.ptp(np.asarray(sol.dp)) > 1e5  # the springs were really loaded
    assert U.max() > 0.3 * T.max()  # and took up a large part of the energy
    assert drift < 1e-8

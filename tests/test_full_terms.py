"""`velocity_terms = "full"`: the exact Lagrangian velocity terms (model-notes 4.7).

1. Energy conservation (servo and hydraulics disconnected, no damping or friction, weak
   gravity; table velocities, bending displacements and bending rates nonzero; 1 s, Tsit5 at
   rtol 1e-10), bending on and off: the full mode conserves T + V_b - m_T g x_I to 1e-9 of the
   peak kinetic energy; the seed mode drifts.
2. Massless actuators (bending off): the extra terms vanish, full = seed.
3. An independent check of the extra terms at a random state: the classical Lagrange
   equations in the coordinates q = (r_I, Euler angles, q_e), every derivative a finite
   difference of the scalar energies (no autodiff), must hold with the full-mode
   accelerations and miss by exactly B^T extra with the seed-mode ones (u = B(q) qdot).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax
from ddts_jax.model._full_terms import (
    bending_energy,
    extra_forces,
    generalized_velocity,
    kinetic_energy,
)
from ddts_jax.model._kinematics import body_rates, euler_rates, rotation_matrix
from ddts_jax.model._params import ModelOptions
from ddts_jax.model._vector_field import evaluate

POSE0 = np.array([-2.69, 0.0, 0.0, 0.0, 0.0, 0.0])
V0 = np.array([-0.2, 0.05, -0.04])
W0 = np.array([0.10, -0.08, 0.12])
QE0 = 1e-3 * np.array([[1, -0.5], [0.3, 0.8], [-0.7, 0.2], [0.5, 0.5], [-0.2, -0.9], [0.9, -0.1]])
QEDOT0 = -60.0 * QE0[::-1]  # m/s; bending energy up to ~6 % of the kinetic energy


def _conservative(params, *, bending, velocity_terms, g=0.4):
    """Servo and hydraulics disconnected, no damping or friction (as tests/test_energy.py)."""
    p = eqx.tree_at(lambda q: q.model, params,
                    ModelOptions(bending=bending, velocity_terms=velocity_terms))  # fmt: skip
    changes = {"friction.B_p": 0.0, "friction.F_f": 0.0, "hydraulics.K_c": 0.0,
               "hydraulics.C_p": 0.0, "servo.K_g": 0.0, "hydraulics.A_1": 0.0,
               "hydraulics.A_2": 0.0, "actuator.zeta_e": 0.0, "table.g": g}  # fmt: skip
    for key, value in changes.items():
        p = ddts_jax.set_value(p, key, value)
    return p


def _state(pose, v, w, q_e, qdot_e):
    fields = lambda s: [s.r_I, s.euler, s.v_T, s.omega, s.q_e, s.qdot_e]  # noqa: E731
    values = [pose[:3], pose[3:], v, w, q_e, qdot_e]
    return eqx.tree_at(fields, ddts_jax.State.zeros(), [jnp.asarray(x) for x in values])


def _drift(p, command, y0):
    """max |E - E0| / max T over 1 s, E = T + V_b - m_T g x_I."""
    sol = ddts_jax.simulate(p, command, 1.0, rate=200.0, y0=y0, rtol=1e-10)
    assert int(sol.status) == 0

    def energies(s):
        A = rotation_matrix(s.euler)
        T = kinetic_energy(p, s.r_I, A, generalized_velocity(p, s))
        return T, bending_energy(p, s.r_I, A, s.q_e) - p.table.m_T * p.table.g * s.r_I[0]

    T, V = (np.asarray(x) for x in jax.vmap(energies)(sol.state))
    E = T + V
    return np.abs(E - E[0]).max() / T.max(), sol


@pytest.fixture(scope="module")
def static(command):
    return ddts_jax.StaticCommand(x0=jnp.asarray(POSE0), external=command.external)


@pytest.mark.parametrize("bending", [False, True], ids=["rigid", "bending"])
def test_energy_conserved_full_drifts_seed(params, static, bending):
    y0 = _state(POSE0, V0, W0, QE0, QEDOT0) if bending else _state(POSE0, V0, W0, 0 * QE0, 0 * QE0)
    full, sol = _drift(_conservative(params, bending=bending, velocity_terms="full"), static, y0)
    seed, _ = _drift(_conservative(params, bending=bending, velocity_terms="seed"), static, y0)
    print(f"bending={bending}: max |E - E0| / max T over 1 s: seed {seed:.2e}, full {full:.2e}")
    assert np.ptp(np.asarray(sol.pose[:, 3:]), axis=0).min() > 0.05  # the table really moved
    if bending:
        assert np.ptp(np.asarray(sol.state.q_e)) > 1e-3  # and the actuators really bent
    assert full < 1e-9
    assert seed > 1e-7


def _random_state(seed):
    rng = np.random.default_rng(seed)
    pose = POSE0 + 0.05 * rng.normal(size=6)
    return pose, _state(pose, 0.3 * rng.normal(size=3), 0.3 * rng.normal(size=3),
                        1e-3 * rng.normal(size=(6, 2)), 0.1 * rng.normal(size=(6, 2)))  # fmt: skip


def test_full_reduces_to_seed_for_massless_actuators(params):
    _, y = _random_state(1)
    tab = params.table
    kept = np.concatenate([tab.m_T * np.cross(y.omega, y.v_T),
                           np.cross(y.omega, tab.I_T @ y.omega)])  # fmt: skip
    p = _conservative(params, bending=False, velocity_terms="full")
    extra_ref = np.asarray(extra_forces(p, y)[0])
    for key in ("actuator.m_p", "actuator.I_Ac"):
        p = ddts_jax.set_value(p, key, 1e-9)
    extra = np.asarray(extra_forces(p, y)[0])
    assert np.abs(extra_ref).max() > 1e-2 * np.abs(kept).max()  # reference actuators: O(1)
    assert np.abs(extra).max() < 1e-9 * np.abs(kept).max()
    static = ddts_jax.StaticCommand(x0=y.pose, external=ddts_jax.load_command().external)
    seed = eqx.tree_at(lambda q: q.model, p, ModelOptions(bending=False, velocity_terms="seed"))
    d_full, d_seed = evaluate(0.0, y, p, static)[0], evaluate(0.0, y, seed, static)[0]
    np.testing.assert_allclose(d_full.v_T, d_seed.v_T, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(d_full.omega, d_seed.omega, rtol=1e-9, atol=1e-12)


def _d(f, x, dx, h=1e-3):
    """d/ds f(x + s dx) at s = 0 by the 4-point central stencil (error O(h^4)); f batched."""
    s = np.array([-2.0, -1.0, 1.0, 2.0]) * h
    fs = np.asarray(f(x[None] + s[:, None] * dx[None]))
    return (fs[0] - 8 * fs[1] + 8 * fs[2] - fs[3]) / (12 * h)


def test_extra_terms_match_finite_difference_lagrangian(params):
    """Classical Lagrange equations in q = (r_I, theta, psi, phi, q_e) by finite differences:
    R_q = d/dt dT/dqdot - dT/dq + dV_b/dq (no forces, g = 0) vanishes for the exact dynamics.
    With u = B(q) qdot, R_q = B^T (M udot - C_exact): 0 for full, -B^T extra for seed."""
    pose, y = _random_state(5)
    pf = _conservative(params, bending=True, velocity_terms="full", g=0.0)
    ps = eqx.tree_at(lambda q: q.model, pf, ModelOptions(bending=True, velocity_terms="seed"))
    static = ddts_jax.StaticCommand(x0=jnp.asarray(pose), external=ddts_jax.load_command().external)
    n = 18

    def u_of(q, qd):  # eq 1 inverted, eq 18
        A = rotation_matrix(q[3:6])
        return jnp.concatenate([A.T @ qd[:3], body_rates(q[3:6], qd[3:6]), qd[6:]])

    def qdot_of(x):  # x = (q, u): eqs 1 and 3
        q, u = x[:n], x[n:]
        A = rotation_matrix(q[3:6])
        return jnp.concatenate([A @ u[:3], euler_rates(q[3:6], u[3:6]), u[6:]])

    def T_q(x):  # x = (q, qdot)
        q = x[:n]
        return kinetic_energy(pf, q[:3], rotation_matrix(q[3:6]), u_of(q, x[n:]))

    def V_q(q):
        return bending_energy(pf, q[:3], rotation_matrix(q[3:6]), q[6:].reshape(6, 2))

    T_b, V_b, qdot_b = (jax.jit(jax.vmap(f)) for f in (T_q, V_q, qdot_of))
    eye = np.eye(n)

    def p_q(xs):  # dT/dqdot; T is quadratic in qdot, so a unit central difference is exact
        plus = xs[:, None, :] + np.concatenate([0 * eye, eye], axis=1)[None]
        minus = xs[:, None, :] - np.concatenate([0 * eye, eye], axis=1)[None]
        both = np.concatenate([plus, minus]).reshape(-1, 2 * n)
        T = np.asarray(T_b(both)).reshape(2, len(xs), n)
        return (T[0] - T[1]) / 2

    q = np.concatenate([pose, np.asarray(y.q_e).ravel()])
    u = np.asarray(generalized_velocity(pf, y))
    qd = np.asarray(qdot_of(np.concatenate([q, u])))
    B = np.asarray(jax.vmap(lambda e: u_of(q, e))(eye)).T  # u = B qdot (linear: exact)
    x = np.concatenate([q, qd])
    dT_dq = np.array([_d(T_b, x, np.concatenate([eye[j], 0 * eye[j]])) for j in range(n)])
    dV_dq = np.array([_d(V_b, q, eye[j]) for j in range(n)])
    e6, e_e = extra_forces(pf, y)
    BT_extra = B.T @ np.concatenate([e6, np.asarray(e_e).ravel()])
    residual = {}
    for name, p in (("full", pf), ("seed", ps)):
        dy = evaluate(0.0, y, p, static)[0]
        udot = np.concatenate([dy.v_T, dy.omega, np.asarray(dy.qdot_e).ravel()])
        qdd = _d(qdot_b, np.concatenate([q, u]), np.concatenate([qd, udot]))
        residual[name] = _d(p_q, x, np.concatenate([qd, qdd])) - dT_dq + dV_dq
    scale = np.abs(BT_extra).max()
    print(f"|B^T extra| = {scale:.3g}; |R_q| full {np.abs(residual['full']).max():.2e}, "
          f"seed + B^T extra {np.abs(residual['seed'] + BT_extra).max():.2e}")
    assert scale > 1.0  # the extra terms are not small at this state (N, N m)
    assert np.abs(residual["full"]).max() < 1e-7 * scale
    assert np.abs(residual["seed"] + BT_extra).max() < 1e-7 * scale

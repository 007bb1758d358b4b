"""Rigid table against MuJoCo: the package's table dynamics (eqs 1, 3, 44 with the {C} column
of model-notes 4.6) for a rigid table with massless actuators, driven by prescribed leg forces
F_p(t), compared with a MuJoCo free body driven by the same six forces along the legs.

The ddts side is built from the package's own pieces (`actuator_frames`, `table_forces`,
`accelerations` with bending off and m_p = I_Ac = 0, so M = diag(m_T, I_T); `rotation_matrix`
and `euler_rates` for the pose) and integrated with scipy DOP853.  The MuJoCo side knows only
the mass, the full inertia tensor, gravity (+x world, x_I points down), the attachment points
and the floor joints; it computes the leg directions from its own pose each RK4 stage.

A hexapod with prescribed (state-independent) leg forces is open-loop unstable (growth rates
up to ~3 1/s here), so F_p(t) is chosen by inverse dynamics of a smooth reference motion with
large rotations (0.3-0.4 rad) and translations (0.1-0.2 m): both integrations then stay near
that motion for the whole 2.5 s, and their difference measures the dynamics, not the
instability.  The forces are just a function of time shared by both sides.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import ddts_jax
from ddts_jax.model._dynamics import accelerations, table_forces
from ddts_jax.model._kinematics import (
    actuator_frames,
    body_accelerations,
    body_rates,
    cross,
    euler_rates,
    rotation_matrix,
)
from ddts_jax.model._params import ModelOptions

mujoco = pytest.importorskip("mujoco")

T_END = 2.5  # s
DT_OUT = 0.01  # comparison sample spacing, s
DT_MJ = 2e-4  # MuJoCo RK4 step, s
TOL = 1e-7  # agreement required (m, -, m/s, rad/s); measured <= 1e-9

# Reference motion: pose(t) = P0 + sum_k a_k sin(w_k t + phase_k), one term per component.
P0 = np.array([-2.69, 0.0, 0.0, 0.0, 0.0, 0.0])
AMP = np.array([0.10, 0.20, -0.15, 0.30, 0.25, 0.40])
OMEGA = 2 * np.pi * np.array([0.9, 0.7, 0.55, 0.8, 0.6, 0.5])
PHASE = np.array([0.3, 1.0, 2.0, 0.5, 1.5, 2.5])


def _rigid_params(params):
    """Reference facility, rigid massless actuators: M = diag(m_T, I_T)."""
    p = eqx.tree_at(lambda q: q.model, params, ModelOptions(bending=False))
    p = ddts_jax.set_value(p, "actuator.m_p", 0.0)
    return ddts_jax.set_value(p, "actuator.I_Ac", 0.0)


def _reference(t):
    s, c = jnp.sin(OMEGA * t + PHASE), jnp.cos(OMEGA * t + PHASE)
    return P0 + AMP * s, AMP * OMEGA * c, -AMP * OMEGA**2 * s


def _inverse_dynamics_forces(p, t):
    """Leg forces that make the reference motion a solution of the rigid-body equations
    m (vdot + w x v) = sum F J_v + m g A^T e_x, I wdot + w x I w = sum F J_w (own formulas)."""
    pose, rate, acc = _reference(t)
    r, E = pose[:3], pose[3:]
    A = rotation_matrix(E)
    w = body_rates(E, rate[3:])
    wd = body_accelerations(E, rate[3:], acc[3:])
    v = A.T @ rate[:3]
    vd = A.T @ acc[:3] - cross(w, v)
    tab = p.table
    I_T = tab.I_T
    force = tab.m_T * (vd + cross(w, v)) - tab.m_T * tab.g * A.T @ jnp.array([1.0, 0.0, 0.0])
    moment = I_T @ wd + cross(w, I_T @ w)
    J = actuator_frames(p, r, A).J
    return jnp.linalg.solve(J.T, jnp.concatenate([force, moment]))


def _initial_condition(p):
    pose, rate, _ = (np.asarray(x) for x in _reference(0.0))
    A = np.asarray(rotation_matrix(jnp.asarray(pose[3:])))
    w = np.asarray(body_rates(jnp.asarray(pose[3:]), jnp.asarray(rate[3:])))
    return pose, A.T @ rate[:3], w, rate[:3]


@pytest.fixture(scope="module")
def rigid(params):
    return _rigid_params(params)


@pytest.fixture(scope="module")
def ddts_run(rigid):
    """Integrate the package's rigid-table equations with DOP853 (tight tolerance)."""
    p = rigid

    @jax.jit
    def rhs(t, y):
        r, E, v, w = y[:3], y[3:6], y[6:9], y[9:12]
        A = rotation_matrix(E)
        frames = actuator_frames(p, r, A)
        F_p = _inverse_dynamics_forces(p, t)
        zero3 = jnp.zeros(3)
        C6 = table_forces(p, frames, A, v, w, F_p, zero3, zero3)
        udot, _ = accelerations(p, frames, C6, jnp.zeros((6, 2)))
        return jnp.concatenate([A @ v, euler_rates(E, w), udot])

    pose, v0, w0, _ = _initial_condition(p)
    ts = np.arange(int(round(T_END / DT_OUT)) + 1) * DT_OUT
    sol = solve_ivp(
        lambda t, y: np.asarray(rhs(t, y)),
        (0.0, T_END),
        np.concatenate([pose, v0, w0]),
        method="DOP853",
        rtol=1e-12,
        atol=1e-12,
        t_eval=ts,
    )
    assert sol.status == 0, sol.message
    return ts, sol.y.T


def _mujoco_xml(p, inertia, dt):
    tab = p.table
    I = np.asarray(inertia)
    full = " ".join(repr(float(x)) for x in (I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]))
    return f"""
<mujoco model="ddts_rigid_table">
  <option gravity="{float(tab.g)!r} 0 0" integrator="RK4" timestep="{dt!r}">
    <flag contact="disable"/>
  </option>
  <worldbody>
    <body name="table">
      <freejoint/>
      <inertial pos="0 0 0" mass="{float(tab.m_T)!r}" fullinertia="{full}"/>
    </body>
  </worldbody>
</mujoco>"""


def _run_mujoco(p, ts, inertia=None, dt=DT_MJ):
    """MuJoCo free body, the six leg forces along floor joint -> table joint (current pose)
    applied through xfrc_applied (force + moment about the c.o.m., world frame) in the control
    callback, i.e. at every RK4 stage.  Returns time, position, A (body -> world), body-frame
    linear velocity and body-frame angular velocity at `ts`."""
    model = mujoco.MjModel.from_xml_string(
        _mujoco_xml(p, p.table.I_T if inertia is None else inertia, dt)
    )
    data = mujoco.MjData(model)
    body = model.body("table").id
    r_a = np.asarray(p.geometry.r_a)
    floor = np.asarray(p.geometry.floor_joints)

    # F_p(t) on the grid of RK4 stage times (t_n, t_n + dt/2, t_n + dt).
    n_half = int(round(ts[-1] / (dt / 2))) + 1
    t_half = np.arange(n_half) * (dt / 2)
    F_tab = np.asarray(jax.jit(jax.vmap(lambda t: _inverse_dynamics_forces(p, t)))(t_half))

    pose, _, w0, rdot0 = _initial_condition(p)
    A0 = np.asarray(rotation_matrix(jnp.asarray(pose[3:])))
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, A0.ravel())
    data.qpos[:3] = pose[:3]
    data.qpos[3:7] = quat
    data.qvel[:3] = rdot0  # free joint: linear velocity in world axes
    data.qvel[3:] = w0  # angular velocity in body (local) axes
    Abuf = np.zeros(9)
    off_grid = [0.0]

    def control(m, d):
        k = int(round(d.time / (dt / 2)))
        off_grid.append(abs(k * dt / 2 - d.time))  # must be a stage time on the grid
        mujoco.mju_quat2Mat(Abuf, d.qpos[3:7])
        A = Abuf.reshape(3, 3)
        arm = r_a @ A.T  # c.o.m. -> table joint, world axes
        leg = d.qpos[:3] + arm - floor  # floor joint -> table joint
        F = F_tab[k][:, None] * leg / np.linalg.norm(leg, axis=1, keepdims=True)
        d.xfrc_applied[body, :3] = F.sum(axis=0)
        d.xfrc_applied[body, 3:] = np.cross(arm, F).sum(axis=0)

    out = {"t": [], "r": [], "A": [], "v": [], "w": []}
    steps = int(round(DT_OUT / dt))
    mujoco.set_mjcb_control(control)
    try:
        for i in range(len(ts)):
            if i:
                for _ in range(steps):
                    mujoco.mj_step(model, data)
            mujoco.mju_quat2Mat(Abuf, data.qpos[3:7])
            A = Abuf.reshape(3, 3).copy()
            out["t"].append(data.time)
            out["r"].append(data.qpos[:3].copy())
            out["A"].append(A)
            out["v"].append(A.T @ data.qvel[:3])
            out["w"].append(data.qvel[3:].copy())
    finally:
        mujoco.set_mjcb_control(None)
    assert max(off_grid) < 1e-6 * dt, max(off_grid)
    return {k: np.asarray(v) for k, v in out.items()}


@pytest.fixture(scope="module")
def mujoco_run(rigid, ddts_run):
    return _run_mujoco(rigid, ddts_run[0])


def _errors(ddts, mj):
    ts, Y = ddts
    A_dd = np.asarray(jax.vmap(rotation_matrix)(jnp.asarray(Y[:, 3:6])))
    return {
        "A": np.linalg.norm(A_dd - mj["A"], axis=(1, 2)).max(),
        "r": np.linalg.norm(Y[:, :3] - mj["r"], axis=1).max(),
        "v": np.linalg.norm(Y[:, 6:9] - mj["v"], axis=1).max(),
        "w": np.linalg.norm(Y[:, 9:12] - mj["w"], axis=1).max(),
    }


def test_motion_is_large_and_legs_non_degenerate(rigid, ddts_run):
    """The comparison exercises real 3-D motion: rotation spans > 0.45 rad about every axis,
    translations > 0.1 m, legs well away from zero length and from the floor plane."""
    ts, Y = ddts_run
    span = Y[:, :6].max(axis=0) - Y[:, :6].min(axis=0)
    assert np.all(span[:3] > 0.15), span
    assert np.all(span[3:] > 0.45), span
    l = np.asarray(ddts_jax.actuator_lengths(rigid, Y[:, :6]))
    assert 1.5 < l.min() and l.max() < 4.5, (l.min(), l.max())
    # the integration stayed on the reference motion (the forces came from it)
    ref = np.asarray(jax.vmap(lambda t: _reference(t)[0])(ts))
    assert np.abs(Y[:, :6] - ref).max() < 1e-6


def test_rigid_table_matches_mujoco_free_body(ddts_run, mujoco_run):
    assert np.abs(mujoco_run["t"] - ddts_run[0]).max() < 1e-9
    err = _errors(ddts_run, mujoco_run)
    print("max |ddts - mujoco| over 2.5 s:", err)
    for key, value in err.items():
        assert value < TOL, (key, value)


def test_comparison_detects_wrong_product_of_inertia_sign(rigid, ddts_run):
    """Control: a MuJoCo body whose products of inertia have the opposite sign (+I_xy in the
    tensor) disagrees far beyond the tolerance, so the comparison resolves the convention."""
    I_wrong = np.asarray(rigid.table.I_T) * (2 * np.eye(3) - 1)  # flip off-diagonal signs
    err = _errors(ddts_run, _run_mujoco(rigid, ddts_run[0], inertia=I_wrong, dt=1e-3))
    print("wrong product-of-inertia sign:", err)
    assert max(err.values()) > 1e3 * TOL, err

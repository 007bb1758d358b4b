"""Equations of motion M(q) udot = C (seed section 6, eqs 44-110).

u = (v_T, omega, qdot_e) (eq 49).  The mass matrix (missing Figure 6-1) and the {C} column
(missing eqs 109-110) follow model-notes 4.5 and 4.6:

    M[0:6, 0:6]   = diag(m_T 1, I_T) + sum_i [ m_p J_i^T J_i + (I_A_i/l_p_i^2)(Gy_i^T Gy_i + Gz_i^T Gz_i) ]
    M[0:6, 6+2i]  = (m_q l_c / l_p_i) Gy_i^T,   M[0:6, 7+2i] = (m_q l_c / l_p_i) Gz_i^T
    M[bending]    = m_q 1                        (diagonal)
    C[0:6]        = sum_i F_p_i J_i^T + [A^T (m_T g, 0, 0) ; 0] + [F_ext ; M_ext]
                    - [m_T w x v ; w x (I_T w)]
    C[6+2i, 7+2i] = -k_e_i q_e_i - 2 zeta_e omega_e_i m_q qdot_e_i

The solve uses the structure: the bending block is m_q times the identity, so the bending
accelerations are eliminated (Schur complement) and only a 6x6 system is solved.
"""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._actuator import actuator_inertia, lateral_stiffness
from ._kinematics import ActuatorFrames, cross
from ._linalg import (
    cho_solve_spd,
    components,
    entries,
    gram,
    matvec,
    rows_dot,
    rows_weighted_sum,
    small_sum,
)
from ._params import Params

A6 = Float[Array, "6"]


def table_block(params: Params, frames: ActuatorFrames) -> Float[Array, "6 6"]:
    """M[0:6, 0:6] (eqs 80, 89 with the velocity terms dropped)."""
    act = params.actuator
    I_A, _ = actuator_inertia(act, frames.l_p)
    m_L = I_A / frames.l_p**2  # eq 32
    m_p = jnp.full((6,), act.m_p)
    return _rigid_block(params) + gram(m_p, frames.J) + gram(m_L, frames.Gy) + gram(m_L, frames.Gz)


def mass_matrix(params: Params, frames: ActuatorFrames) -> Float[Array, "n n"]:
    """The coupled mass matrix: 18x18 with bending, the 6x6 table block without."""
    M66 = table_block(params, frames)
    if not params.model.bending:
        return M66
    _, m_q = actuator_inertia(params.actuator, frames.l_p)
    c = m_q * params.actuator.l_c / frames.l_p  # (6,)
    B = jnp.stack([frames.Gy * c[:, None], frames.Gz * c[:, None]], axis=1)  # (6 act, 2, 6)
    B = B.reshape(12, 6).T  # (6, 12), column 2i = y_e_i, 2i+1 = z_e_i (eq 49 order)
    top = jnp.concatenate([M66, B], axis=1)
    bottom = jnp.concatenate([B.T, m_q * jnp.eye(12)], axis=1)
    return jnp.concatenate([top, bottom], axis=0)


def table_forces(
    params: Params,
    frames: ActuatorFrames,
    A: Float[Array, "3 3"],
    v_T: Float[Array, "3"],
    omega: Float[Array, "3"],
    F_p: A6,
    F_ext: Float[Array, "3"],
    M_ext: Float[Array, "3"],
) -> A6:
    """C[0:6]: actuator forces (eqs 102, 107, 108), gravity (+x_I down), external load and
    the kept velocity terms m_T w x v and w x (I_T w) (eqs 80-81)."""
    tab = params.table
    gravity = tab.m_T * tab.g * components(A)[0]  # A^T (m_T g, 0, 0): first row of A
    F_J = rows_weighted_sum(F_p, frames.J)  # sum_i F_p_i J_i
    F_J3, M_J3 = jnp.split(F_J, [3])
    force = F_J3 + gravity + F_ext - tab.m_T * cross(omega, v_T)
    moment = M_J3 + M_ext - cross(omega, matvec(tab.I_T, omega))
    return jnp.concatenate([force, moment])


def bending_forces(
    params: Params, l_p: A6, q_e: Float[Array, "6 2"], qdot_e: Float[Array, "6 2"]
) -> Float[Array, "6 2"]:
    """C[6:18]: bending stiffness and damping, -k_e q_e - 2 zeta_e omega_e m_q qdot_e
    (omega_e^2 = k_e/m_q, eq 36)."""
    act = params.actuator
    k_e = lateral_stiffness(act, l_p)
    _, m_q = actuator_inertia(act, l_p)
    c_e = 2.0 * act.zeta_e * jnp.sqrt(k_e * m_q)  # = 2 zeta_e omega_e m_q
    return -k_e[:, None] * q_e - c_e[:, None] * qdot_e


def _weighted_gram_lower(rigid, terms):
    """Lower triangle (nested lists of scalars) of rigid + sum_(w, G) sum_i w_i G_i^T G_i.

    Written per entry (each a sum over the six actuators, as additions), so nothing of
    trailing size 6 is formed and the arithmetic vectorises across a `vmap` batch.
    """
    cols = [components(G, 1) for _, G in terms]
    rigid = entries(rigid)
    S = [[None] * 6 for _ in range(6)]
    for j in range(6):
        for k in range(j + 1):
            acc = sum(w * c[j] * c[k] for (w, _), c in zip(terms, cols, strict=True))
            S[j][k] = rigid[j][k] + small_sum(acc, 0)
    return S


def _rigid_block(params: Params) -> Float[Array, "6 6"]:
    tab = params.table
    return jnp.zeros((6, 6)).at[:3, :3].set(tab.m_T * jnp.eye(3)).at[3:, 3:].set(tab.I_T)


def accelerations(
    params: Params, frames: ActuatorFrames, C6: A6, C_e: Float[Array, "6 2"]
) -> tuple[A6, Float[Array, "6 2"]]:
    """Solve eq 44 for (udot6, qddot_e) using the diagonal bending block.

    With b_i = l_c/l_p_i the bending rows read m_q qddot_e_i + m_q b_i G_i udot6 = C_e_i, so
    qddot_e_i = C_e_i/m_q - b_i G_i . udot6 and
    [M66 - sum m_q b_i^2 (Gy^T Gy + Gz^T Gz)] udot6 = C6 - sum b_i (Gy C_ey + Gz C_ez).
    The Schur matrix equals diag(m_T, I_T) + sum [m_p J^T J + (I_A - m_q l_c^2)/l_p^2 (...)],
    positive definite when I_A > m_q l_c^2 (checked when parameters are loaded); it is
    solved by an unrolled Cholesky factorisation.
    """
    act = params.actuator
    l_p = frames.l_p
    I_A, m_q = actuator_inertia(act, l_p)
    m_p = jnp.full((6,), act.m_p)
    rigid = _rigid_block(params)
    if not params.model.bending:
        m_L = I_A / l_p**2
        terms = ((m_p, frames.J), (m_L, frames.Gy), (m_L, frames.Gz))
        S = _weighted_gram_lower(rigid, terms)
        return cho_solve_spd(S, C6), jnp.zeros((6, 2))
    b = act.l_c / l_p
    m_S = (I_A - m_q * act.l_c**2) / l_p**2
    S = _weighted_gram_lower(rigid, ((m_p, frames.J), (m_S, frames.Gy), (m_S, frames.Gz)))
    C_ey, C_ez = components(C_e, 1)
    rhs = C6 - rows_weighted_sum(b * C_ey, frames.Gy) - rows_weighted_sum(b * C_ez, frames.Gz)
    udot6 = cho_solve_spd(S, rhs)
    G_u = jnp.stack([rows_dot(frames.Gy, udot6), rows_dot(frames.Gz, udot6)], axis=-1)
    qddot_e = C_e / m_q - b[:, None] * G_u
    return udot6, qddot_e

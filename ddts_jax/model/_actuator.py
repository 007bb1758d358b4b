"""Actuator properties, hydraulics and forces (seed section 5, eqs 30-43)."""

from __future__ import annotations

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._params import Actuator, Friction, Hydraulics

A6 = Float[Array, "6"]


def actuator_inertia(act: Actuator, l_p: A6) -> tuple[A6, Array]:
    """(I_A, m_q): assembly inertia about the floor pivot (eqs 30-31) and the bending
    generalized mass lumped at the seal (eq 33).  m_L = I_A / l_p^2 (eq 32) is what the
    mass matrix uses."""
    I_p = act.m_p * act.l_r**2 / 12.0
    I_A = act.I_Ac + I_p + act.m_p * (l_p - act.l_r / 2.0) ** 2
    m_q = act.I_Ac / act.l_c**2 + act.m_p / 2.0
    return I_A, m_q


def lateral_stiffness(act: Actuator, l_p: A6) -> A6:
    """Effective lateral stiffness k_e of an actuator with a rigid cylinder (eqs 34-35).

    Eq 35 as derived in model-notes 4.3,
    k_e = 3 (EI)_r (l_r l_c - l_r1 (l_p - l_r))^2 / (l_r1^2 l_r2^2 l_c^2 l_r), l_r1 = l_p - l_c,
    l_r2 = l_r - l_r1, whose bracket equals l_p l_r2; the cancelled form
    k_e = 3 (EI)_r l_p^2 / (l_r1^2 l_c^2 l_r) is used (no 0/0 as l_r2 -> 0).
    """
    l_r1 = l_p - act.l_c
    return 3.0 * act.EI_r * l_p**2 / (l_r1**2 * act.l_c**2 * act.l_r)


def volumes(hyd: Hydraulics, act: Actuator, l_p: A6) -> tuple[A6, A6]:
    """Push and pull volumes (eq 39, corrected): V_1 = V_01 + A_1 (l_p - l_0),
    V_2 = V_02 - A_2 (l_p - l_0)."""
    stroke = l_p - act.l_0
    return hyd.V_01 + hyd.A_1 * stroke, hyd.V_02 - hyd.A_2 * stroke


def pressure_rates(
    hyd: Hydraulics, act: Actuator, l_p: A6, ldot_p: A6, p1: A6, p2: A6, Q0: A6
) -> tuple[A6, A6]:
    """Hydraulic flow equations (eq 40 from eqs 37-39; rod-seal leakage neglected).

    p1dot = beta_e/V_1 [ Q0 - 2 K_c p1 - C_p (p1 - p2) - A_1 ldot_p ]
    p2dot = beta_e/V_2 [-Q0 - 2 K_c p2 + C_p (p1 - p2) + A_2 ldot_p ]
    """
    V1, V2 = volumes(hyd, act, l_p)
    leak = hyd.C_p * (p1 - p2)
    p1dot = hyd.beta_e / V1 * (Q0 - 2.0 * hyd.K_c * p1 - leak - hyd.A_1 * ldot_p)
    p2dot = hyd.beta_e / V2 * (-Q0 - 2.0 * hyd.K_c * p2 + leak + hyd.A_2 * ldot_p)
    return p1dot, p2dot


def coulomb_coefficient(fr: Friction, ldot_p: A6) -> A6:
    """C_F (eq 43): sign(ldot_p) outside the velocity band, ldot_p/v_bw inside it."""
    return jnp.clip(ldot_p / fr.v_bw, -1.0, 1.0)


def piston_force(hyd: Hydraulics, fr: Friction, ldot_p: A6, p1: A6, p2: A6) -> A6:
    """Net piston force F_p = A_1 p1 - A_2 p2 - B_p ldot_p - C_F F_f (eqs 41-43).

    F_p > 0 extends the actuator (pushes the table away from the floor).
    """
    return hyd.A_1 * p1 - hyd.A_2 * p2 - fr.B_p * ldot_p - coulomb_coefficient(fr, ldot_p) * fr.F_f


def oil_column_stiffness(hyd: Hydraulics, act: Actuator, l_p: A6) -> A6:
    """Merritt's hydraulic spring k_h = beta_e (A_1^2/V_1 + A_2^2/V_2) (valve blocked)."""
    V1, V2 = volumes(hyd, act, l_p)
    return hyd.beta_e * (hyd.A_1**2 / V1 + hyd.A_2**2 / V2)

"""The whole right-hand side dy/dt = f(t, y, (params, command)), assembled from the pieces.

Order of evaluation (no algebraic loop, model-notes 4.4): kinematics of the current state ->
leg commands -> piston forces -> accelerations (eq 44) -> exact actuator acceleration ->
servo electronics -> hydraulic pressure rates.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._actuator import piston_force, pressure_rates
from ._commands import AbstractCommand
from ._dynamics import accelerations, bending_forces, table_forces
from ._full_terms import extra_forces
from ._kinematics import (
    ActuatorFrames,
    actuator_frames,
    cross_components,
    euler_rates,
    leg_commands,
    rotation_matrix,
)
from ._linalg import components, entries, matvec, rows_dot
from ._params import Params
from ._servo import command_signal, lead_lag, position_filter, pressure_feedback, servo_valve
from ._state import State

A6 = Float[Array, "6"]


def leg_accelerations(
    frames: ActuatorFrames,
    A: Float[Array, "3 3"],
    r_a: Float[Array, "6 3"],
    v_T: Float[Array, "3"],
    omega: Float[Array, "3"],
    udot6: A6,
    ldot_p: A6,
) -> A6:
    """Exact actuator acceleration lddot_p, second derivative of eq 114 (model-notes 4.4).

    a_a = vdot + w x v + wdot x r_a + w x (w x r_a) (table axes),
    lddot_p = (|v + w x r_a|^2 + r_s . a_a - ldot_p^2) / l_p.
    """
    u = components(udot6)
    vdot, wdot = u[:3], u[3:]
    ra, om, v = components(r_a, 1), components(omega), components(v_T)
    w_x_r = cross_components(om, ra)
    rdot_a = tuple(v[k] + w_x_r[k] for k in range(3))
    w_x_v = cross_components(om, v)
    wd_x_r, w_x_wxr = cross_components(wdot, ra), cross_components(om, w_x_r)
    a_a = tuple(vdot[k] + w_x_v[k] + wd_x_r[k] + w_x_wxr[k] for k in range(3))
    r_s, Ae = components(frames.r_s, 1), entries(A)
    r_s_T = tuple(sum(r_s[m] * Ae[m][k] for m in range(3)) for k in range(3))  # A^T r_s
    num = sum(rdot_a[k] ** 2 + r_s_T[k] * a_a[k] for k in range(3)) - ldot_p**2
    return num / frames.l_p


class Derived(NamedTuple):
    """Intermediate quantities of one vector-field evaluation (for outputs and checks)."""

    l_p: A6
    ldot_p: A6
    lddot_p: A6
    l_c: A6
    ldot_c: A6
    lddot_c: A6
    F_p: A6
    Q0: A6  # no-load flow used by the hydraulics
    e: A6  # lead-lag output used by the valve


def evaluate(t, y: State, params: Params, command: AbstractCommand) -> tuple[State, Derived]:
    """The time derivative of `y` and the intermediate quantities."""
    bending = params.model.bending
    A = rotation_matrix(y.euler)
    frames = actuator_frames(params, y.r_I, A)
    ldot_p = rows_dot(frames.J, components(y.v_T) + components(y.omega))  # eqs 111-112

    pose_c, rate_c, acc_c = command.trajectory(t)
    l_c, ldot_c, lddot_c = leg_commands(params, pose_c, rate_c, acc_c)
    F_ext, M_ext = command.external(t)

    F_p = piston_force(params.hydraulics, params.friction, ldot_p, y.p1, y.p2)
    C6 = table_forces(params, frames, A, y.v_T, y.omega, F_p, F_ext, M_ext)
    if bending:
        C_e = bending_forces(params, frames.l_p, y.q_e, y.qdot_e)
    else:
        C_e = jnp.zeros((6, 2))
    if params.model.velocity_terms == "full":  # the exact Lagrangian terms (model-notes 4.7)
        extra6, extra_e = extra_forces(params, y)
        C6, C_e = C6 + extra6, C_e + extra_e
    udot6, qddot_e = accelerations(params, frames, C6, C_e)
    vdot, wdot = jnp.split(udot6, [3])
    lddot_p = leg_accelerations(frames, A, params.geometry.r_a, y.v_T, y.omega, udot6, ldot_p)

    servo = params.servo
    delta, deltadot = command_signal(servo, l_c, ldot_c, lddot_c)
    fb = position_filter(servo, y.x_s, y.xdot_s, frames.l_p, ldot_p, lddot_p)
    a0dot, a1dot = pressure_feedback(servo, params.model.hp_form, y.a0, y.a1, y.p1, y.p2)
    e, edot = lead_lag(servo, y.e, delta, deltadot, y.a1, a1dot, fb)
    Q0, dQ0, dQdot0 = servo_valve(servo, y.Q0, y.Qdot0, e)
    p1dot, p2dot = pressure_rates(
        params.hydraulics, params.actuator, frames.l_p, ldot_p, y.p1, y.p2, Q0
    )

    dy = State(
        r_I=matvec(A, y.v_T),  # eq 1
        euler=euler_rates(y.euler, y.omega),  # eq 3
        v_T=vdot,
        omega=wdot,
        q_e=y.qdot_e if bending else jnp.zeros((6, 2)),
        qdot_e=qddot_e,
        p1=p1dot,
        p2=p2dot,
        x_s=fb.dx_s,
        xdot_s=fb.dxdot_s,
        a0=a0dot,
        a1=a1dot,
        e=edot,
        Q0=dQ0,
        Qdot0=dQdot0,
    )
    derived = Derived(frames.l_p, ldot_p, lddot_p, l_c, ldot_c, lddot_c, F_p, Q0, e)
    return dy, derived


def vector_field(t, y: State, args: tuple[Params, AbstractCommand]) -> State:
    """dy/dt with diffrax's signature `f(t, y, args)`, `args = (params, command)`."""
    params, command = args
    return evaluate(t, y, params, command)[0]

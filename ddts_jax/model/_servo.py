"""Servo electronics (seed section 4, eqs 22-29), one function per element.

Each optional element switches off exactly as the seed says (beta < 1, omega_v < 1,
omega_s < 1).  The switch is a `jnp.where` on the parameter value, so one `vmap`ped batch may
hold members with the element on and off; a switched-off element's states get a zero
derivative and the seed's algebraic value is used instead.  Denominators of the unused branch
are made safe so that gradients stay finite.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jaxtyping import Array, Float

from ._params import Servo

A6 = Float[Array, "6"]


def _safe(x: Array, on: Array) -> Array:
    return jnp.where(on, x, 1.0)


def command_signal(servo: Servo, l_c: A6, ldot_c: A6, lddot_c: A6) -> tuple[A6, A6]:
    """Total actuator command delta and its rate (eq 22, corrected)."""
    delta = servo.K_f * l_c + servo.K_rc * ldot_c
    deltadot = servo.K_f * ldot_c + servo.K_rc * lddot_c
    return delta, deltadot


class FilterOut(NamedTuple):
    x_s: A6  # position feedback used by the loop
    xdot_s: A6  # its rate
    xddot_s: A6  # its second derivative
    dx_s: A6  # derivative of the state x_s (zero when the filter is off)
    dxdot_s: A6  # derivative of the state xdot_s


def position_filter(
    servo: Servo, x_s: A6, xdot_s: A6, l_p: A6, ldot_p: A6, lddot_p: A6
) -> FilterOut:
    """Second-order position-feedback filter (eqs 23-24, corrected).

    omega_s >= 1: xddot_s = omega_s^2 (l_p - 2 zeta_s/omega_s xdot_s - x_s).
    omega_s < 1: x_s = l_p, xdot_s = ldot_p, xddot_s = lddot_p (exact actuator acceleration).
    """
    on = servo.omega_s >= 1.0
    w = _safe(servo.omega_s, on)
    xddot_f = w**2 * (l_p - 2.0 * servo.zeta_s / w * xdot_s - x_s)
    return FilterOut(
        jnp.where(on, x_s, l_p),
        jnp.where(on, xdot_s, ldot_p),
        jnp.where(on, xddot_f, lddot_p),
        jnp.where(on, xdot_s, 0.0),
        jnp.where(on, xddot_f, 0.0),
    )


def pressure_feedback(
    servo: Servo, hp_form: str, a0: A6, a1: A6, p1: A6, p2: A6
) -> tuple[A6, A6]:
    """Differential-pressure feedback: first-order lag and high-pass (eq 25).

    a0dot = omega_pf1 (K_pf (p1 - p2) - a0).  High-pass: `hp_form="consistent"` (default,
    dimensionally consistent, s/(s + omega_pf)): a1dot = a0dot - omega_pf a1;
    `"seed_literal"` (as printed): a1dot = omega_pf (a0dot - a1).
    """
    a0dot = servo.omega_pf1 * (servo.K_pf * (p1 - p2) - a0)
    if hp_form == "consistent":
        a1dot = a0dot - servo.omega_pf * a1
    elif hp_form == "seed_literal":
        a1dot = servo.omega_pf * (a0dot - a1)
    else:
        raise ValueError(f"unknown hp_form {hp_form!r}")
    return a0dot, a1dot


def lead_lag(
    servo: Servo,
    e: A6,
    delta: A6,
    deltadot: A6,
    a1: A6,
    a1dot: A6,
    fb: FilterOut,
) -> tuple[A6, A6]:
    """Forward-loop lead-lag network (eqs 26-27); returns (e used by the valve, edot).

    beta >= 1: edot = beta [ (1/alpha)(deltadot - a1dot - K_r xddot_s - K_f xdot_s)
                             + (delta - a1 - K_r xdot_s - K_f x_s) - e ]
    (transfer function beta (s/alpha + 1)/(s + beta), DC gain 1);
    beta < 1: e = delta - a1 - K_r xdot_s - K_f x_s (eq 27 corrected), edot = 0.
    """
    on = servo.beta >= 1.0
    err = delta - a1 - servo.K_r * fb.xdot_s - servo.K_f * fb.x_s
    err_dot = deltadot - a1dot - servo.K_r * fb.xddot_s - servo.K_f * fb.xdot_s
    edot = servo.beta * (err_dot / servo.alpha + err - e)
    return jnp.where(on, e, err), jnp.where(on, edot, 0.0)


def servo_valve(servo: Servo, Q0: A6, Qdot0: A6, e: A6) -> tuple[A6, A6, A6]:
    """Servo valve (eqs 28-29); returns (no-load flow used, dQ0, dQdot0).

    omega_v >= 1: Q0ddot = omega_v^2 (K_g e - 2 zeta_v/omega_v Qdot0 - Q0);
    omega_v < 1: Q0 = K_g e and both state derivatives are zero.
    """
    on = servo.omega_v >= 1.0
    w = _safe(servo.omega_v, on)
    Qddot = w**2 * (servo.K_g * e - 2.0 * servo.zeta_v / w * Qdot0 - Q0)
    return (
        jnp.where(on, Q0, servo.K_g * e),
        jnp.where(on, Qdot0, 0.0),
        jnp.where(on, Qddot, 0.0),
    )

"""Coordinates and transforms (seed eqs 1-14, 17-21, 111-114).

Conventions (model-notes section 2): x_I and x_T point down; the Euler angles are applied in
the order theta (about y), psi (about z), phi (about x), so A = Ry(theta) Rz(psi) Rx(phi) maps
table to inertial axes.  Euler-angle vectors are ordered (theta, psi, phi) like the state.
All actuator quantities are computed for the six actuators at once (leading axis 6).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._linalg import matmul, matvec
from ._params import Geometry, Params

V3 = Float[Array, "3"]


def rotation_matrix(euler: V3) -> Float[Array, "3 3"]:
    """Table-to-inertial transformation A (eq 4); `euler` = (theta, psi, phi)."""
    theta, psi, phi = euler[0], euler[1], euler[2]
    ct, st = jnp.cos(theta), jnp.sin(theta)
    cs, ss = jnp.cos(psi), jnp.sin(psi)
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    return jnp.stack(
        [
            jnp.stack([ct * cs, -cf * ct * ss + st * sf, sf * ct * ss + cf * st]),
            jnp.stack([ss, cf * cs, -sf * cs]),
            jnp.stack([-st * cs, cf * st * ss + sf * ct, -sf * st * ss + cf * ct]),
        ]
    )


def euler_rates(euler: V3, omega: V3) -> V3:
    """Euler-angle rates (thetadot, psidot, phidot) from body rates (eq 3, corrected).

    Row 3 of the printed matrix has tan(phi) where tan(psi) belongs (model-notes 4.1).
    """
    psi, phi = euler[1], euler[2]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    cs, tps = jnp.cos(psi), jnp.tan(psi)
    wx, wy, wz = omega[0], omega[1], omega[2]
    return jnp.stack(
        [(cf * wy - sf * wz) / cs, sf * wy + cf * wz, wx - cf * tps * wy + sf * tps * wz]
    )


def body_rates(euler: V3, euler_dot: V3) -> V3:
    """Body rates (w_x, w_y, w_z) from Euler-angle rates (eq 18)."""
    psi, phi = euler[1], euler[2]
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    cs, ss = jnp.cos(psi), jnp.sin(psi)
    thd, psd, phd = euler_dot[0], euler_dot[1], euler_dot[2]
    return jnp.stack([phd + ss * thd, sf * psd + cs * cf * thd, cf * psd - cs * sf * thd])


def body_accelerations(euler: V3, euler_dot: V3, euler_ddot: V3) -> V3:
    """d/dt of eq 18: H(E) Eddot + Hdot(E, Edot) Edot (model-notes 4.2)."""
    rate, rate_dot = jax.jvp(lambda E: body_rates(E, euler_dot), (euler,), (euler_dot,))
    del rate
    return body_rates(euler, euler_ddot) + rate_dot


def cross(a: Array, b: Array) -> Array:
    """Cross product over the last axis (written out: jnp.cross splits XLA fusions)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def leg_vectors(geometry: Geometry, r_I: V3, A: Float[Array, "3 3"]) -> Float[Array, "6 3"]:
    """Floor joint -> table joint vectors r_s in inertial axes (eqs 19, 113)."""
    return r_I + matvec(A, geometry.r_a) - geometry.floor_joints


class ActuatorFrames(NamedTuple):
    """Per-actuator geometry at one pose (eqs 5-14)."""

    r_s: Float[Array, "6 3"]  # inertial leg vectors
    l_p: Float[Array, "6"]  # actuator lengths (eq 114)
    T: Float[Array, "6 3 3"]  # T_i: table -> actuator axes (eq 14); row k = axis k in table axes
    J: Float[Array, "6 6"]  # J_i = [T_i1 ; r_a x T_i1]: ldot_p = J_i . u6 (eqs 46, 82-84)
    Gy: Float[Array, "6 6"]  # [T_i2 ; r_a x T_i2] (C_y coefficients, eqs 85, 87, 88)
    Gz: Float[Array, "6 6"]  # [T_i3 ; r_a x T_i3] (C_z coefficients, eq 86)


def actuator_frames(params: Params, r_I: V3, A: Float[Array, "3 3"]) -> ActuatorFrames:
    """Actuator axes and the rows of the table->actuator velocity map (eqs 5-14, 82-88).

    TI (eq 10, corrected) has columns x_s = r_s/l_p (floor -> table), y_s horizontal and
    z_s "up"; T_i = TI_i^T A.
    """
    r_a = params.geometry.r_a
    r_s = leg_vectors(params.geometry, r_I, A)
    rx, ry, rz = r_s[:, 0], r_s[:, 1], r_s[:, 2]
    rho = jnp.sqrt(ry**2 + rz**2)
    l_p = jnp.sqrt(rx**2 + ry**2 + rz**2)
    # sin(theta_A) = -r_sx/l_p, cos(theta_A) = rho/l_p, sin(beta_A) = r_sy/rho, cos = r_sz/rho
    zero = jnp.zeros_like(rx)
    x_s = jnp.stack([rx / l_p, ry / l_p, rz / l_p], axis=-1)
    y_s = jnp.stack([zero, rz / rho, -ry / rho], axis=-1)
    z_s = jnp.stack([-rho / l_p, rx * ry / (l_p * rho), rx * rz / (l_p * rho)], axis=-1)
    TI_T = jnp.stack([x_s, y_s, z_s], axis=1)  # (6, 3 axes, 3 inertial comps) = TI^T
    T = matmul(TI_T, A)  # (6, 3, 3): T_i = TI_i^T A
    T1, T2, T3 = T[:, 0], T[:, 1], T[:, 2]
    J = jnp.concatenate([T1, cross(r_a, T1)], axis=-1)
    Gy = jnp.concatenate([T2, cross(r_a, T2)], axis=-1)
    Gz = jnp.concatenate([T3, cross(r_a, T3)], axis=-1)
    return ActuatorFrames(r_s, l_p, T, J, Gy, Gz)


def actuator_lengths(params: Params, pose: Float[Array, "*b 6"]) -> Float[Array, "*b 6"]:
    """Actuator lengths l_p for a pose (x_I, y_I, z_I, theta, psi, phi) (eqs 113-114).

    Works on a single pose or on a leading batch of poses.
    """
    pose = jnp.asarray(pose, dtype=jnp.float64)
    if pose.shape[-1] != 6:
        raise ValueError(f"a pose has 6 components, got shape {pose.shape}")

    def one(p):
        r_s = leg_vectors(params.geometry, p[:3], rotation_matrix(p[3:]))
        return jnp.sqrt(jnp.sum(r_s**2, axis=-1))

    flat = pose.reshape(-1, 6)
    return jax.vmap(one)(flat).reshape(pose.shape[:-1] + (6,))


def leg_commands(
    params: Params, pose: Float[Array, "6"], rate: Float[Array, "6"], acc: Float[Array, "6"]
) -> tuple[Float[Array, "6"], Float[Array, "6"], Float[Array, "6"]]:
    """Commanded leg length, velocity and acceleration (eqs 17-21, model-notes 4.2).

    `pose`, `rate`, `acc` are the commanded (x_I, y_I, z_I, theta, psi, phi) and their first
    and second time derivatives.  rdot_s = rdot_Ic + A_c (omega_c x r_a) (eq 17 corrected),
    rddot_s = rddot_Ic + A_c (omegadot_c x r_a + omega_c x (omega_c x r_a)).
    """
    r_a = params.geometry.r_a
    E, Ed, Edd = pose[3:], rate[3:], acc[3:]
    A_c = rotation_matrix(E)
    w = body_rates(E, Ed)
    wd = body_accelerations(E, Ed, Edd)
    r_s = leg_vectors(params.geometry, pose[:3], A_c)
    w_x_r = cross(w, r_a)
    rdot_s = rate[:3] + matvec(A_c, w_x_r)
    rddot_s = acc[:3] + matvec(A_c, cross(wd, r_a) + cross(w, w_x_r))
    l_c = jnp.sqrt(jnp.sum(r_s**2, axis=-1))
    ldot_c = jnp.sum(r_s * rdot_s, axis=-1) / l_c
    lddot_c = (jnp.sum(rdot_s**2, axis=-1) + jnp.sum(r_s * rddot_s, axis=-1) - ldot_c**2) / l_c
    return l_c, ldot_c, lddot_c

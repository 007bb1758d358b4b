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

from ._linalg import components, entries
from ._params import Geometry, Params

V3 = Float[Array, "3"]


def rotation_matrix(euler: V3) -> Float[Array, "3 3"]:
    """Table-to-inertial transformation A (eq 4); `euler` = (theta, psi, phi)."""
    theta, psi, phi = components(euler)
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
    _, psi, phi = components(euler)
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    cs, tps = jnp.cos(psi), jnp.tan(psi)
    wx, wy, wz = components(omega)
    return jnp.stack(
        [(cf * wy - sf * wz) / cs, sf * wy + cf * wz, wx - cf * tps * wy + sf * tps * wz]
    )


def body_rates(euler: V3, euler_dot: V3) -> V3:
    """Body rates (w_x, w_y, w_z) from Euler-angle rates (eq 18)."""
    _, psi, phi = components(euler)
    cf, sf = jnp.cos(phi), jnp.sin(phi)
    cs, ss = jnp.cos(psi), jnp.sin(psi)
    thd, psd, phd = components(euler_dot)
    return jnp.stack([phd + ss * thd, sf * psd + cs * cf * thd, cf * psd - cs * sf * thd])


def body_accelerations(euler: V3, euler_dot: V3, euler_ddot: V3) -> V3:
    """d/dt of eq 18: H(E) Eddot + Hdot(E, Edot) Edot (model-notes 4.2)."""
    rate, rate_dot = jax.jvp(lambda E: body_rates(E, euler_dot), (euler,), (euler_dot,))
    del rate
    return body_rates(euler, euler_ddot) + rate_dot


def cross(a: Array, b: Array) -> Array:
    """Cross product over the last axis (written out: jnp.cross splits XLA fusions)."""
    a0, a1, a2 = components(a, -1)
    b0, b1, b2 = components(b, -1)
    return jnp.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def leg_vectors(geometry: Geometry, r_I: V3, A: Float[Array, "3 3"]) -> Float[Array, "6 3"]:
    """Floor joint -> table joint vectors r_s in inertial axes (eqs 19, 113)."""
    return jnp.stack(_leg_components(geometry, r_I, A), axis=-1)


class ActuatorFrames(NamedTuple):
    """Per-actuator geometry at one pose (eqs 5-14)."""

    r_s: Float[Array, "6 3"]  # inertial leg vectors
    l_p: Float[Array, "6"]  # actuator lengths (eq 114)
    T: Float[Array, "6 3 3"]  # T_i: table -> actuator axes (eq 14); row k = axis k in table axes
    J: Float[Array, "6 6"]  # J_i = [T_i1 ; r_a x T_i1]: ldot_p = J_i . u6 (eqs 46, 82-84)
    Gy: Float[Array, "6 6"]  # [T_i2 ; r_a x T_i2] (C_y coefficients, eqs 85, 87, 88)
    Gz: Float[Array, "6 6"]  # [T_i3 ; r_a x T_i3] (C_z coefficients, eq 86)


def _leg_components(geometry: Geometry, r_I: V3, A: Float[Array, "3 3"]):
    """(r_sx, r_sy, r_sz): components of the leg vectors, each of shape (6,).

    Written per component (no trailing axis of length 3): under `vmap` every quantity is
    then a (batch, 6) array and the arithmetic vectorises across the batch.
    """
    ra = components(geometry.r_a, 1)
    f = (0.0, geometry.y_f, geometry.z_f)
    r, Ae = components(r_I), entries(A)
    return tuple(r[i] + Ae[i][0] * ra[0] + Ae[i][1] * ra[1] + Ae[i][2] * ra[2] - f[i]
                 for i in range(3))  # fmt: skip


def cross_components(a, b):
    """a x b for vectors given as 3 components (arrays of any matching shape, or scalars),
    or as arrays with the components along the first axis."""
    a, b = components(a), components(b)
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def actuator_frames(params: Params, r_I: V3, A: Float[Array, "3 3"]) -> ActuatorFrames:
    """Actuator axes and the rows of the table->actuator velocity map (eqs 5-14, 82-88).

    TI (eq 10, corrected) has columns x_s = r_s/l_p (floor -> table), y_s horizontal and
    z_s "up"; T_i = TI_i^T A, so row k of T_i is A^T (axis k).
    """
    g = params.geometry
    rx, ry, rz = _leg_components(g, r_I, A)
    rho = jnp.sqrt(ry**2 + rz**2)
    l_p = jnp.sqrt(rx**2 + ry**2 + rz**2)
    # sin(theta_A) = -r_sx/l_p, cos(theta_A) = rho/l_p, sin(beta_A) = r_sy/rho, cos = r_sz/rho
    inv_l, inv_rho = 1.0 / l_p, 1.0 / rho
    axes = (
        (rx * inv_l, ry * inv_l, rz * inv_l),  # x_s
        (None, rz * inv_rho, -ry * inv_rho),  # y_s (horizontal)
        (-rho * inv_l, rx * ry * inv_l * inv_rho, rx * rz * inv_l * inv_rho),  # z_s (up)
    )
    ra, Ae = components(g.r_a, 1), entries(A)
    rows = []
    for ax in axes:  # T_ik = sum_m ax_m A[m, k]
        rows.append(tuple(sum(ax[m] * Ae[m][k] for m in range(3) if ax[m] is not None)
                          for k in range(3)))  # fmt: skip
    G = [jnp.stack(row + cross_components(ra, row), axis=-1) for row in rows]
    T = jnp.stack([jnp.stack(row, axis=-1) for row in rows], axis=1)
    r_s = jnp.stack([rx, ry, rz], axis=-1)
    return ActuatorFrames(r_s, l_p, T, G[0], G[1], G[2])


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
    g = params.geometry
    P, R, Acc = components(pose), components(rate), components(acc)
    E, Ed, Edd = P[3:], R[3:], Acc[3:]
    A_c = rotation_matrix(E)
    w = body_rates(E, Ed)
    wd = body_accelerations(E, Ed, Edd)
    ra = components(g.r_a, 1)
    r_s = _leg_components(g, P[:3], A_c)
    Ae = entries(A_c)
    w_x_r = cross_components(w, ra)
    a_rel = tuple(p + q for p, q in zip(cross_components(wd, ra), cross_components(w, w_x_r), strict=True))
    rdot_s = tuple(R[i] + sum(Ae[i][k] * w_x_r[k] for k in range(3)) for i in range(3))
    rddot_s = tuple(Acc[i] + sum(Ae[i][k] * a_rel[k] for k in range(3)) for i in range(3))
    l_c = jnp.sqrt(sum(x * x for x in r_s))
    ldot_c = sum(x * v for x, v in zip(r_s, rdot_s, strict=True)) / l_c
    num = sum(v * v for v in rdot_s) + sum(x * a for x, a in zip(r_s, rddot_s, strict=True))
    return l_c, ldot_c, (num - ldot_c**2) / l_c

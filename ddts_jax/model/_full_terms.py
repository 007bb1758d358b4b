"""The velocity terms the seed drops: `velocity_terms = "full"` (model-notes 4.7).

The seed (section 6.1, eqs 67-79 and 80-81) keeps only the table's m_T w x v and w x I_T w.
The exact Lagrangian equations for the body velocities u = (v, w, qdot_e) on SE(3) x R^12
(Euler-Poincare / Hamel form, model-notes 4.7) are, with p = M(q) u,

    M udot = Q + dT/dg|_u - Mdot u - [w x p_v ; w x p_w + v x p_v ; 0] - dV_b/dg,

T = 1/2 u^T M(pose) u (eq 45, model-notes 4.5) and V_b = 1/2 sum_i k_e(l_p_i)(y_e_i^2 + z_e_i^2)
(eqs 34-36).  `extra_forces` returns what this adds to the seed's {C} (model-notes 4.6):
the full right-hand side minus the seed's, i.e.

    extra = dT/dg - Mdot u - [bracket of p] + [m_T w x v ; w x I_T w ; 0] - dV_b/dg.

Nothing is derived by hand: M and k_e depend on the configuration only through the pose (the
actuator frames and lengths l_p), and every derivative is taken by automatic differentiation.

* dT/dg, dV_b/dg: gradient with respect to a body-frame twist xi = (dx, dtheta) of the pose,
  r_I -> r_I + A dx, A -> A exp([dtheta x]) (only the first derivative at xi = 0 is used, so
  A (1 + [dtheta x]) gives the same result).
* Mdot u: forward-mode derivative of M(pose(t)) u along the motion, the pose rates being
  rdot_I = A v (eq 1) and the Euler rates of eq 3.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

from ._actuator import lateral_stiffness
from ._dynamics import mass_matrix
from ._kinematics import actuator_frames, cross, euler_rates, rotation_matrix
from ._params import Params
from ._state import State


def _hat(a: Float[Array, "3"]) -> Float[Array, "3 3"]:
    """[a x], the cross-product matrix."""
    z = jnp.zeros_like(a[0])
    return jnp.stack([jnp.stack([z, -a[2], a[1]]), jnp.stack([a[2], z, -a[0]]),
                      jnp.stack([-a[1], a[0], z])])  # fmt: skip


def generalized_velocity(params: Params, y: State) -> Float[Array, " n"]:
    """u = (v_T, omega[, qdot_e]) of eq 49 (18 entries with bending, 6 without)."""
    u6 = jnp.concatenate([y.v_T, y.omega])
    return jnp.concatenate([u6, y.qdot_e.reshape(12)]) if params.model.bending else u6


def kinetic_energy(params: Params, r_I, A, u) -> Array:
    """T = 1/2 u^T M(pose) u (eq 45; M from `_dynamics.mass_matrix`)."""
    return 0.5 * u @ (mass_matrix(params, actuator_frames(params, r_I, A)) @ u)


def bending_energy(params: Params, r_I, A, q_e: Float[Array, "6 2"]) -> Array:
    """V_b = 1/2 sum_i k_e(l_p_i) (y_e_i^2 + z_e_i^2) (eqs 34-36); 0 without bending."""
    if not params.model.bending:
        return jnp.zeros(())
    l_p = actuator_frames(params, r_I, A).l_p
    return 0.5 * jnp.sum(lateral_stiffness(params.actuator, l_p) * jnp.sum(q_e**2, axis=1))


def extra_forces(params: Params, y: State) -> tuple[Float[Array, "6"], Float[Array, "6 2"]]:
    """(extra6, extra_e): the generalized forces `velocity_terms = "full"` adds to C[0:6]
    and C[6:18] (model-notes 4.7; zero at rest with zero bending)."""
    A = rotation_matrix(y.euler)
    u = generalized_velocity(params, y)
    v, w = y.v_T, y.omega

    def lagrangian_along_twist(xi):  # T - V_b at the pose moved by the body twist xi
        r, Ax = y.r_I + A @ xi[:3], A @ (jnp.eye(3) + _hat(xi[3:]))
        return kinetic_energy(params, r, Ax, u) - bending_energy(params, r, Ax, y.q_e)

    dL_dg = jax.grad(lagrangian_along_twist)(jnp.zeros(6))  # dT/dg - dV_b/dg

    def momentum(r_I, euler):  # p = M(pose) u at fixed u
        return mass_matrix(params, actuator_frames(params, r_I, rotation_matrix(euler))) @ u

    p, Mdot_u = jax.jvp(momentum, (y.r_I, y.euler), (A @ v, euler_rates(y.euler, w)))
    p_v, p_w = p[:3], p[3:6]
    tab = params.table
    bracket = jnp.concatenate([cross(w, p_v), cross(w, p_w) + cross(v, p_v)])
    seed_kept = jnp.concatenate([tab.m_T * cross(w, v), cross(w, tab.I_T @ w)])
    extra6 = dL_dg - Mdot_u[:6] - bracket + seed_kept
    extra_e = -Mdot_u[6:].reshape(6, 2) if params.model.bending else jnp.zeros((6, 2))
    return extra6, extra_e

"""The closed-loop static equilibrium used as initial state (model-notes 4.8)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike, Bool, Float

from .._errors import SimulationError
from ._commands import AbstractCommand
from ._dynamics import table_forces
from ._kinematics import actuator_frames, actuator_lengths, rotation_matrix
from ._params import Params
from ._state import State

A6 = Float[Array, "6"]


def static_pressures(
    params: Params, command: AbstractCommand, pose: Float[Array, "6"], t0: ArrayLike
) -> tuple[A6, A6]:
    """(l_p, p1) at rest at `pose`: leg forces balancing gravity and the external load.

    sum_i F_i J_i = -(gravity + external); at rest eq 40 gives p2 = -p1, so p1 = F/(A_1+A_2)
    (no friction: C_F = 0 at zero velocity).
    """
    A = rotation_matrix(pose[3:])
    frames = actuator_frames(params, pose[:3], A)
    F_ext, M_ext = command.external(t0)
    zero3 = jnp.zeros(3)
    load = table_forces(params, frames, A, zero3, zero3, jnp.zeros(6), F_ext, M_ext)
    F = jnp.linalg.solve(frames.J.T, -load)
    return frames.l_p, F / (params.hydraulics.A_1 + params.hydraulics.A_2)


#: `SimulationError` reason when the closed-loop equilibrium is not found
NO_EQUILIBRIUM = "invalid parameters: no closed-loop static equilibrium found (initial state)"


def initial_state(
    params: Params,
    command: AbstractCommand,
    t0: ArrayLike = 0.0,
    *,
    mode: str = "equilibrium",
    throw: bool = True,
) -> State:
    """The closed-loop static equilibrium for the command frozen at `t0` with zero rate.

    At rest: v = omega = 0, bending zero, p1 = -p2 balancing gravity and the external load,
    valve flow Q0 = 2 (K_c + C_p) p1 replacing the leakage, filters at DC (x_s = l_p,
    xdot_s = 0, a0 = K_pf (p1 - p2), a1 = 0, e = Q0/K_g, Qdot0 = 0).

    **Arguments:**
    - `mode`: `"equilibrium"` (default) also solves the pose (Newton, optimistix) so that
      K_f (l_c(t0) - l_p) = Q0/K_g for every leg: the table sits below the command by the
      leakage droop and the vector field of the frozen command is zero to round-off.
      `"command_pose"` puts the table exactly on the commanded pose (not an equilibrium).
    - `throw`: when the root find fails, raise `SimulationError` (outside `jit`/`vmap`).
      Under a transformation, or with `throw=False`, a failed member's state is NaN (a
      simulation from it then ends at t0 with a non-finite-state status).

    **Returns:** a `State`.  Differentiable with respect to `params` (implicit function
    theorem through the root find).
    """
    if mode not in ("equilibrium", "command_pose"):
        raise ValueError(f"mode must be 'equilibrium' or 'command_pose', got {mode!r}")
    y0, ok = _initial_state_jit(params, command, t0, mode)
    if throw and not isinstance(ok, jax.core.Tracer) and np.ndim(ok) == 0 and not bool(ok):
        raise SimulationError(NO_EQUILIBRIUM, float(t0))
    return y0


@eqx.filter_jit
def _initial_state_jit(params, command, t0, mode):
    y0, ok = equilibrium(params, command, t0, mode=mode)
    return jax.tree.map(lambda x: jnp.where(ok, x, jnp.nan), y0), ok


def _pose_residual(pose, inputs):
    """K_f (l_c - l_p) - Q0 / K_g per leg at rest at `pose` (zero at the equilibrium)."""
    params, command, t0 = inputs
    servo, hyd = params.servo, params.hydraulics
    l_c = actuator_lengths(params, command.pose(t0))
    l_p, p1 = static_pressures(params, command, pose, t0)
    return servo.K_f * (l_c - l_p) - 2.0 * (hyd.K_c + hyd.C_p) * p1 / servo.K_g


@eqx.filter_custom_jvp
def _equilibrium_pose(inputs):
    """(pose, converged) of the equilibrium: Newton's method (optimistix), not throwing.

    Differentiated by the implicit function theorem written here (a 6x6 `jnp.linalg.solve`)
    rather than optimistix's, whose linear solve throws (an `eqx.error_if`, a host callback
    in every derivative, which keeps the compiled computation out of the persistent cache)."""
    params, command, t0 = inputs
    sol = optx.root_find(_pose_residual, optx.Newton(rtol=1e-13, atol=1e-13),
                         command.pose(t0), args=inputs, max_steps=64, throw=False)  # fmt: skip
    pose = sol.value
    return pose, (sol.result == optx.RESULTS.successful) & jnp.all(jnp.isfinite(pose))


@_equilibrium_pose.def_jvp
def _equilibrium_pose_jvp(primals, tangents):
    (inputs,), (t_inputs,) = primals, tangents
    pose, ok = _equilibrium_pose(inputs)
    # residual(pose(p), p) = 0  =>  dpose = -(d residual / d pose)^-1 (d residual / d p) dp
    _, r_dot = eqx.filter_jvp(lambda i: _pose_residual(pose, i), (inputs,), (t_inputs,))
    if r_dot is None:  # no tangent reaches the residual (e.g. only beta_e varies)
        return (pose, ok), (jnp.zeros_like(pose), None)
    jac = jax.jacfwd(_pose_residual)(pose, inputs)
    return (pose, ok), (-jnp.linalg.solve(jac, r_dot), None)


def equilibrium(
    params: Params,
    command: AbstractCommand,
    t0: ArrayLike = 0.0,
    *,
    mode: str = "equilibrium",
) -> tuple[State, Bool[Array, ""]]:
    """`initial_state` without its checks, for use inside a compiled solve: (the state,
    whether the root find succeeded).  No host callback (the root find does not throw)."""
    t0 = jnp.asarray(t0, dtype=jnp.float64)
    pose_c = command.pose(t0)
    servo, hyd = params.servo, params.hydraulics
    leak = 2.0 * (hyd.K_c + hyd.C_p)
    if mode not in ("equilibrium", "command_pose"):
        raise ValueError(f"mode must be 'equilibrium' or 'command_pose', got {mode!r}")

    if mode == "equilibrium":
        pose, ok = _equilibrium_pose((params, command, t0))
    elif mode == "command_pose":
        pose = pose_c
        ok = jnp.asarray(True)
    else:
        raise ValueError(f"mode must be 'equilibrium' or 'command_pose', got {mode!r}")

    l_p, p1 = static_pressures(params, command, pose, t0)
    Q0 = leak * p1
    zero6 = jnp.zeros(6)
    state = State(
        r_I=pose[:3],
        euler=pose[3:],
        v_T=jnp.zeros(3),
        omega=jnp.zeros(3),
        q_e=jnp.zeros((6, 2)),
        qdot_e=jnp.zeros((6, 2)),
        p1=p1,
        p2=-p1,
        x_s=l_p,
        xdot_s=zero6,
        a0=servo.K_pf * 2.0 * p1,
        a1=zero6,
        e=Q0 / servo.K_g,
        Q0=Q0,
        Qdot0=zero6,
    )
    return state, ok & jnp.all(jnp.isfinite(p1))

"""`simulate`: integrate the model with diffrax and return a `Solution`."""

from __future__ import annotations

from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, Bool, Float, Int

from ._commands import AbstractCommand
from ._equilibrium import initial_state
from ._errors import SimulationError
from ._kinematics import actuator_frames, leg_commands, leg_vectors, rotation_matrix
from ._linalg import rows_dot
from ._params import Params
from ._state import State
from ._vector_field import vector_field

#: `Solution.status` codes.
STATUS_OK, STATUS_SOLVER, STATUS_NONFINITE, STATUS_STROKE = 0, 1, 2, 3
STATUS_TEXT = {
    STATUS_OK: "ok",
    STATUS_SOLVER: "solver failure",
    STATUS_NONFINITE: "non-finite state",
    STATUS_STROKE: "stroke limit exceeded",
}

DEFAULT_MAX_STEPS = 100_000
#: the diffrax statistics kept in `Solution.stats`
STATS_KEYS = ("num_steps", "num_accepted_steps", "num_rejected_steps")


class Solution(eqx.Module):
    """Result of `simulate`, sampled at `t` (fields carry a leading time axis).

    Channels: `pose` (x_I, y_I, z_I, theta, psi, phi), `cmd_pose` (the command),
    `l_p` / `ldot_p` (actuator lengths and rates, eqs 111-114), `l_c` (commanded lengths,
    eq 20), `p1`, `p2` and `dp = p1 - p2` (Pa), and the full `state`.  Samples after a
    terminating failure are NaN.  `status` is 0 (ok), 1 (solver failure), 2 (non-finite
    state) or 3 (a leg left its stroke [l_0, l_0 + l_pm]); `t_end` is the time reached
    (the failure time when `status != 0`).  `result` is diffrax's RESULTS and `stats` its
    statistics (`num_steps`, `num_accepted_steps`, `num_rejected_steps`).
    """

    t: Float[Array, " time"]
    pose: Float[Array, "time 6"]
    cmd_pose: Float[Array, "time 6"]
    l_p: Float[Array, "time 6"]
    ldot_p: Float[Array, "time 6"]
    l_c: Float[Array, "time 6"]
    p1: Float[Array, "time 6"]
    p2: Float[Array, "time 6"]
    dp: Float[Array, "time 6"]
    state: State
    valid: Bool[Array, " time"]
    status: Int[Array, ""]
    t_end: Float[Array, ""]
    result: diffrax.RESULTS
    stats: dict[str, Any]

    @property
    def ok(self) -> Bool[Array, ""]:
        return self.status == STATUS_OK

    def reason(self) -> str:
        """Human-readable status of a single (unbatched) solution."""
        code = int(self.status)
        if code == STATUS_SOLVER:  # diffrax's own explanation, e.g. max_steps reached
            return f"{STATUS_TEXT[code]}: {diffrax.RESULTS[self.result]}"
        return STATUS_TEXT[code]


def default_solver() -> diffrax.AbstractSolver:
    """The default integrator: diffrax `Tsit5` with a PI step controller (see docs)."""
    return diffrax.Tsit5()


def sample_times(t0: float, t1: float, rate: float) -> np.ndarray:
    """Output times t0, t0 + 1/rate, ... <= t1, plus t1 itself when it is not on the grid."""
    n = int(np.floor((t1 - t0) * rate * (1 + 1e-12))) + 1
    ts = t0 + np.arange(n) / rate
    if t1 - ts[-1] > 1e-9 / rate:
        ts = np.append(ts, t1)
    return ts


def _outputs(params: Params, command: AbstractCommand, t, y: State):
    A = rotation_matrix(y.euler)
    frames = actuator_frames(params, y.r_I, A)
    ldot_p = rows_dot(frames.J, jnp.concatenate([y.v_T, y.omega]))
    pose_c, rate_c, acc_c = command.trajectory(t)
    l_c = leg_commands(params, pose_c, rate_c, acc_c)[0]
    return frames.l_p, ldot_p, pose_c, l_c


def stroke_margin(params: Params, y: State) -> Array:
    """Smallest distance of any leg to either end of its stroke [l_0, l_0 + l_pm], m
    (negative when a leg is outside)."""
    r_s = leg_vectors(params.geometry, y.r_I, rotation_matrix(y.euler))
    l_p = jnp.sqrt(jnp.sum(r_s**2, axis=-1))
    act = params.actuator
    return jnp.min(jnp.minimum(l_p - act.l_0, act.l_0 + act.l_pm - l_p))


def _nan_field(t, y: State, args) -> State:
    return jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), y)


@jax.custom_jvp
def _field_own_computation(t, y: State, args) -> State:
    """`vector_field`, evaluated as a separate XLA computation (see `_solve`)."""
    return jax.lax.cond(jnp.isfinite(t), vector_field, _nan_field, t, y, args)


@_field_own_computation.defjvp
def _field_own_computation_jvp(primals, tangents):
    return jax.jvp(vector_field, primals, tangents)


@eqx.filter_jit
def _solve(
    params: Params,
    command: AbstractCommand,
    y0: State,
    ts: Array,
    solver: diffrax.AbstractSolver,
    rtol: float,
    atol: float,
    max_steps: int | None,
    adjoint: diffrax.AbstractAdjoint,
    progress: bool,
    dt0: float | None,
    fixed_step: bool,
) -> Solution:
    # The solver integrates the flat 90-vector divided by each state's typical magnitude:
    # one array instead of 15 pytree leaves (every Runge-Kutta stage combination is then
    # one kernel, not fifteen) and per-state absolute tolerances atol * magnitude.
    scale = State.typical_scale().to_flat()

    def unscale(yh):
        return State.from_flat(yh * scale)

    def scaled_field(t, yh, args):
        # The vector field runs as its own XLA computation, a branch of a `cond` that is
        # taken for every finite t (the other branch gives NaN, as the field itself would):
        # all its buffers are then State leaves of <= 512 bytes, which XLA's CPU runtime
        # executes kernel after kernel on the calling thread, instead of scheduling them
        # across its thread pool as it does for computations with larger buffers (the
        # 720-byte flat state).  About 20 % off a single trajectory, 13 % in a process pinned
        # to one core (benchmarks/README.md); under
        # vmap the predicate is batched, the cond becomes a select and changes nothing.
        # Derivatives use the plain field (the transposed cond made jax.grad 25 % slower).
        return _field_own_computation(t, unscale(yh), args).to_flat() / scale

    # (diffrax calls event functions with keywords t, y, args)
    def stroke(t, y, args, **kwargs):  # real-valued: the root finder locates the crossing
        return stroke_margin(args[0], unscale(y))

    def nonfinite(t, y, args, **kwargs):
        return jnp.logical_not(jnp.all(jnp.isfinite(y)))

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(scaled_field),
        solver,
        ts[0],
        ts[-1],
        dt0,
        y0.to_flat() / scale,
        args=(params, command),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=(
            diffrax.PIDController(rtol=rtol, atol=atol) if dt0 is None or not fixed_step
            else diffrax.ConstantStepSize()
        ),
        adjoint=adjoint,
        event=diffrax.Event(
            (stroke, nonfinite), root_finder=optx.Newton(rtol=1e-10, atol=1e-10)
        ),
        max_steps=max_steps,
        throw=False,  # failures are data (status); `simulate` raises if asked
        progress_meter=diffrax.TqdmProgressMeter() if progress else diffrax.NoProgressMeter(),
    )
    # The second SubSaveAt holds the time the solve actually reached (the event time when
    # one terminated it; diffrax's `sol.t1` is the requested end time).
    t_end = sol.ts[1][-1]
    # diffrax reports a real-valued event on a sign change only: a start outside the
    # stroke is a failure at t0.
    outside0 = stroke_margin(params, y0) <= 0.0
    t_end = jnp.where(outside0, ts[0], t_end)
    valid = ts <= t_end
    ys = unscale(jnp.where(valid[:, None], sol.ys[0], jnp.nan))
    l_p, ldot_p, cmd_pose, l_c = jax.vmap(lambda t, y: _outputs(params, command, t, y))(ts, ys)
    stroke_hit, nonfinite_hit = sol.event_mask
    status = jnp.where(
        (sol.result == diffrax.RESULTS.event_occurred) | outside0,
        jnp.where(nonfinite_hit & ~outside0, STATUS_NONFINITE, STATUS_STROKE),
        jnp.where(sol.result == diffrax.RESULTS.successful, STATUS_OK, STATUS_SOLVER),
    )
    return _solution(ts, ys, (l_p, ldot_p, cmd_pose, l_c), valid, status, t_end, sol.result,
                     {k: sol.stats[k] for k in STATS_KEYS})  # fmt: skip


def _solution(ts, ys: State, outputs, valid, status, t_end, result, stats) -> Solution:
    """A `Solution` from the sampled states, the `_outputs` channels and the status (shared
    by `simulate` and `simulate_batch`; fields may carry a leading batch axis)."""
    l_p, ldot_p, cmd_pose, l_c = outputs
    return Solution(
        t=ts,
        pose=ys.pose,
        cmd_pose=cmd_pose,
        l_p=l_p,
        ldot_p=ldot_p,
        l_c=l_c,
        p1=ys.p1,
        p2=ys.p2,
        dp=ys.p1 - ys.p2,
        state=ys,
        valid=valid,
        status=status.astype(jnp.int32),
        t_end=t_end,
        result=result,
        stats=stats,
    )


def simulate(
    params: Params,
    command: AbstractCommand,
    t1: float,
    *,
    t0: float = 0.0,
    rate: float = 1000.0,
    y0: State | None = None,
    rtol: float = 1e-6,
    atol: float | None = None,
    solver: diffrax.AbstractSolver | None = None,
    max_steps: int | None = DEFAULT_MAX_STEPS,
    throw: bool = True,
    adjoint: diffrax.AbstractAdjoint | None = None,
    progress: bool = False,
    dt0: float | None = None,
    dt: float | None = None,
) -> Solution:
    """Simulate the DDTS table from `t0` to `t1` under `command`.

    **Arguments:**
    - `params`, `command`: the facility (`load_params`) and the command (`load_command`).
    - `t1`, `t0`: time span, s.  `rate`: output sample rate, Hz (outputs at t0 + k/rate).
    - `y0`: initial `State`; default `initial_state(params, command, t0)` (closed-loop
      equilibrium of the command frozen at t0).
    - `rtol`, `atol`: step-size control.  Each state is measured relative to its typical
      magnitude (`State.typical_scale()`: 1 m, 1 MPa, ...), so `atol` is relative to that
      magnitude; default `atol = rtol`.
    - `solver`: a diffrax solver; default `Tsit5` (chosen by measurement, docs/model.md).
    - `max_steps`: step budget (a tight one bounds the cost of a failing batch member).
    - `throw`: raise on failure (solver failure, non-finite state, stroke limit).  Outside
      `jit`/`vmap` this raises `SimulationError` with the reason and the time; under a
      transformation (the status is traced) an `equinox` runtime error is raised when any
      member failed.  Pass `throw=False` for batches and inspect `Solution.status`.
    - `adjoint`: diffrax adjoint; default `RecursiveCheckpointAdjoint` (reverse mode, for
      `jax.grad`); use `diffrax.ForwardMode()` for `jax.jacfwd`.
    - `progress`: show a tqdm progress bar.
    - `dt0`: first step of the adaptive solver (default: chosen by diffrax).
    - `dt`: take fixed steps of `dt` seconds instead of adaptive ones (`rtol`/`atol` are then
      unused).  Under `vmap` adaptive members run in lock-step until the slowest finishes;
      fixed steps cost the same for every member.  The accuracy is then the user's
      responsibility: `benchmarks/solver_choice.py` measures it for the default command
      (Tsit5 is stable up to about dt = 5 ms for the reference facility).

    **Returns:** a `Solution`.  Works under `jax.vmap` over `params` and `command` and is
    differentiable with respect to every numeric parameter.
    """
    if not t1 > t0:
        raise ValueError(f"t1 must be greater than t0, got t0={t0}, t1={t1}")
    if not rate > 0:
        raise ValueError(f"rate must be positive, got {rate}")
    if dt is not None and not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    ts = jnp.asarray(sample_times(float(t0), float(t1), float(rate)))
    if y0 is None:
        y0 = initial_state(params, command, t0)
    sol = _solve(
        params,
        command,
        y0,
        ts,
        default_solver() if solver is None else solver,
        float(rtol),
        float(rtol if atol is None else atol),
        max_steps,
        diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        bool(progress),
        dt0 if dt is None else float(dt),
        dt is not None,
    )
    if not throw:
        return sol
    if isinstance(sol.status, jax.core.Tracer) or np.ndim(sol.status) != 0:
        failed = jnp.any(sol.status != STATUS_OK)
        return eqx.error_if(sol, failed, "ddts_jax.simulate: simulation failed (solver failure, "
                            "non-finite state or stroke limit); pass throw=False and read "
                            "Solution.status / Solution.t_end")  # fmt: skip
    if int(sol.status) != STATUS_OK:
        raise SimulationError(sol.reason(), float(sol.t_end))
    return sol

"""`simulate_batch`: many parameter sets as one system with one shared step size.

`jax.vmap(simulate)` gives every member its own adaptive step; on the CPU the vmapped
while-loop then pays the step-control, saving and event bookkeeping once per member and
per step (``benchmarks/README.md``, "Where the time goes").  `simulate_batch` integrates the
B members as one (B, 91) system: the B vector fields are evaluated together (one vmapped
`vector_field`), one step size serves every member and the step is accepted only when the
*worst* member meets the tolerance (a max-over-members error norm), so every member is at
least as accurate as it would be alone.

A failing member must not stop or spoil the others.  There is no terminating event;
instead each member's derivative is switched off (frozen) while its state is outside the
stroke [l_0, l_0 + l_pm] or its vector field is not finite, and a 91st state per member, the
"dead time", grows at rate 1 while it is frozen.  The switch is a kink in that state, so the
error control shrinks the steps around it and locates the failure time as an event finder
would (to about the absolute tolerance, in seconds); afterwards the frozen member costs
nothing in the error norm.  The failure time is then ``t_end = t1 - dead time``, and the
status is the stroke limit when the frozen state lies outside the stroke, otherwise a
non-finite state.
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ._commands import AbstractCommand
from ._equilibrium import initial_state
from ._params import Params
from ._simulate import (
    DEFAULT_MAX_STEPS,
    STATS_KEYS,
    STATUS_NONFINITE,
    STATUS_OK,
    STATUS_SOLVER,
    STATUS_STROKE,
    Solution,
    _outputs,
    _solution,
    default_solver,
    sample_times,
    stroke_margin,
)
from ._state import N_STATES, State
from ._vector_field import vector_field

#: members per shared solve (`simulate_batch(chunk=...)`)
DEFAULT_CHUNK = 64


def _batch_size(params: Params) -> int:
    leaves = jax.tree.leaves(eqx.filter(params, eqx.is_array))
    sizes = {x.shape[0] if x.ndim else None for x in leaves}
    if len(sizes) != 1 or None in sizes:
        raise ValueError(
            "simulate_batch: every numeric leaf of `params` needs the same leading batch axis "
            "(build the batch with jax.vmap(lambda v: set_value(params, key, v))(values) or "
            f"jax.tree.map(lambda *x: jnp.stack(x), *list_of_params)); got leading sizes {sizes}"
        )
    return int(sizes.pop())


def _worst_member_rms(scaled_error):
    """The step controller's norm: the largest member RMS.  A member whose error is not
    finite (only possible from a non-finite initial state) is frozen and ignored."""
    ms = jnp.mean(scaled_error**2, axis=-1)
    return jnp.sqrt(jnp.max(jnp.where(jnp.isfinite(ms), ms, 0.0)))


def _chunk_plan(B: int, chunk: int | None) -> tuple[int, int]:
    """(number of chunks, members per chunk): as few chunks of at most `chunk` members as
    possible, balanced (the last is padded with copies of the last member)."""
    if chunk is None or chunk >= B:
        return 1, B
    n = -(-B // chunk)
    return n, -(-B // n)


def _split(tree, B: int, n: int, c: int):
    """Leaves with leading axis B -> (n, c, ...), padding with the last member."""

    def one(x):
        if n * c > B:
            x = jnp.concatenate([x, jnp.repeat(x[-1:], n * c - B, axis=0)])
        return x.reshape((n, c) + x.shape[1:])

    return jax.tree.map(one, tree)


@eqx.filter_jit
def _solve_batch(
    params: Params,
    command: AbstractCommand,
    batched_command: bool,
    y0: State,
    ts,
    solver: diffrax.AbstractSolver,
    rtol: float,
    atol: float,
    max_steps: int | None,
    adjoint: diffrax.AbstractAdjoint,
    progress: bool,
    dt0: float | None,
    chunk: int | None,
) -> Solution:
    B = y0.p1.shape[0]
    n, c = _chunk_plan(B, chunk)
    solve = lambda p, cmd, y: _solve_one_batch(  # noqa: E731
        p, cmd, batched_command, y, ts, solver, rtol, atol, max_steps, adjoint, progress, dt0)
    if n == 1:
        return solve(params, command, y0)
    # Chunks one after another (lax.map): each chunk's arrays stay in cache, and a stiff or
    # failing member shares its small steps with its chunk only.
    ps, ys = _split(params, B, n, c), _split(y0, B, n, c)
    if batched_command:
        cs = _split(command, B, n, c)
        out = jax.lax.map(lambda a: solve(*a), (ps, cs, ys))
    else:
        out = jax.lax.map(lambda a: solve(a[0], command, a[1]), (ps, ys))
    return jax.tree.map(lambda x: x.reshape((n * c,) + x.shape[2:])[:B], out)


def _solve_one_batch(
    params: Params,
    command: AbstractCommand,
    batched_command: bool,
    y0: State,
    ts,
    solver: diffrax.AbstractSolver,
    rtol: float,
    atol: float,
    max_steps: int | None,
    adjoint: diffrax.AbstractAdjoint,
    progress: bool,
    dt0: float | None,
) -> Solution:
    scale = State.typical_scale().to_flat()
    cax = 0 if batched_command else None

    def member_field(t, yh, p, c):
        y = State.from_flat(yh[:N_STATES] * scale)
        dy = vector_field(t, y, (p, c)).to_flat() / scale
        alive = jnp.all(jnp.isfinite(dy)) & (stroke_margin(p, y) > 0.0)
        dy = jnp.where(alive, dy, 0.0)  # frozen: no motion, no error contribution
        return jnp.concatenate([dy, jnp.where(alive, 0.0, 1.0)[None]])  # + dead time

    def field(t, Y, args):
        ps, c = args
        return jax.vmap(member_field, in_axes=(None, 0, 0, cax))(t, Y, ps, c)

    B = y0.p1.shape[0]
    Y0 = jnp.concatenate([y0.to_flat() / scale, jnp.zeros((B, 1))], axis=-1)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field),
        solver,
        ts[0],
        ts[-1],
        dt0,
        Y0,
        args=(params, command),
        saveat=diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=ts), diffrax.SubSaveAt(t1=True)]),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol, norm=_worst_member_rms),
        adjoint=adjoint,
        max_steps=max_steps,
        throw=False,
        progress_meter=diffrax.TqdmProgressMeter() if progress else diffrax.NoProgressMeter(),
    )
    t_reached = sol.ts[1][-1]  # the requested t1, or where the step budget ran out
    Y_end = sol.ys[1][-1]
    dead_time = Y_end[:, N_STATES]
    failed = dead_time > 0.0
    dead_at_start = field(ts[0], Y0, (params, command))[:, N_STATES] > 0.0
    t_end = jnp.where(failed, jnp.clip(t_reached - dead_time, ts[0], t_reached), t_reached)
    t_end = jnp.where(dead_at_start, ts[0], t_end)
    y_end = State.from_flat(Y_end[:, :N_STATES] * scale)
    outside = jax.vmap(stroke_margin, in_axes=(0, 0))(params, y_end) <= 0.0
    solver_ok = sol.result == diffrax.RESULTS.successful
    status = jnp.where(
        failed,
        jnp.where(outside, STATUS_STROKE, STATUS_NONFINITE),
        jnp.where(solver_ok, STATUS_OK, STATUS_SOLVER),
    )
    valid = ts[None, :] <= t_end[:, None]  # (B, T)
    ys_flat = jnp.swapaxes(sol.ys[0][:, :, :N_STATES], 0, 1)  # (B, T, 90)
    ys = State.from_flat(jnp.where(valid[..., None], ys_flat, jnp.nan) * scale)

    def outputs(p, c, y):
        return jax.vmap(lambda t, yt: _outputs(p, c, t, yt))(ts, y)

    result = jax.vmap(
        lambda f: diffrax.RESULTS.where(f, diffrax.RESULTS.event_occurred, sol.result)
    )(failed)
    return _solution(
        jnp.broadcast_to(ts, (B,) + ts.shape), ys,
        jax.vmap(outputs, in_axes=(0, cax, 0))(params, command, ys), valid, status, t_end,
        result, {k: jnp.broadcast_to(sol.stats[k], (B,)) for k in STATS_KEYS},
    )  # fmt: skip


def simulate_batch(
    params: Params,
    command: AbstractCommand,
    t1: float,
    *,
    t0: float = 0.0,
    rate: float = 1000.0,
    y0: State | None = None,
    batched_command: bool = False,
    rtol: float = 1e-6,
    atol: float | None = None,
    solver: diffrax.AbstractSolver | None = None,
    max_steps: int | None = DEFAULT_MAX_STEPS,
    adjoint: diffrax.AbstractAdjoint | None = None,
    progress: bool = False,
    dt0: float | None = None,
    chunk: int | None = DEFAULT_CHUNK,
) -> Solution:
    """Simulate B facilities together, with one shared adaptive step (see module docs).

    The batched counterpart of `jax.vmap(simulate)` for Monte-Carlo work on the CPU: the
    same model, solver and tolerances, 1.4-1.6x its throughput on one core
    (`benchmarks/README.md`).

    **Arguments:**
    - `params`: a batch of B facilities: every numeric leaf carries a leading axis of size
      B, e.g. `jax.vmap(lambda v: set_value(params, "hydraulics.beta_e", v))(values)`.
    - `command`: one command shared by all members, or (with `batched_command=True`) a
      batch of B commands built the same way.
    - `y0`: a `State` with leading axis B; default the closed-loop equilibrium of each
      member (`initial_state`, vmapped).
    - `t1`, `t0`, `rate`, `rtol`, `atol`, `solver`, `max_steps`, `adjoint`, `progress`,
      `dt0`: as for `simulate`.  The tolerance holds for every member (the step is accepted
      only when the worst member's error norm is <= 1).  `max_steps` counts the shared
      steps.
    - `chunk`: members per shared solve (default 64).  A larger batch is split into
      balanced chunks solved one after another: each chunk's arrays stay in the caches
      (B = 1024 on one core: 190 sim-s/s in one solve, 228-239 in chunks of 32-64), and
      members share steps (and a failing member's small steps) within their chunk only.
      `None`: the whole batch in one solve.

    **Returns:** a `Solution` whose fields carry the leading batch axis (as from
    `jax.vmap(simulate)`): `status`, `t_end`, `valid` per member; `stats` are the shared
    solve's counts.  A member that leaves its stroke or turns non-finite is frozen at that
    time (`t_end`, located by the step control to about `atol` seconds; samples after it
    are NaN) and the others go on unaffected.  Differentiable like `simulate`.

    Differences from `jax.vmap(simulate)`: the results of a member depend (within the
    tolerance) on the other members, since they share the steps; a failure is found by
    the step control, not by a root finder, so `t_end` is accurate to about `atol`
    seconds rather than to round-off.  No `throw`: read `Solution.status`.
    """
    if not t1 > t0:
        raise ValueError(f"t1 must be greater than t0, got t0={t0}, t1={t1}")
    if not rate > 0:
        raise ValueError(f"rate must be positive, got {rate}")
    if chunk is not None and not (isinstance(chunk, int) and chunk >= 1):
        raise ValueError(f"chunk must be a positive integer or None, got {chunk!r}")
    B = _batch_size(params)
    ts = jnp.asarray(sample_times(float(t0), float(t1), float(rate)))
    cax = 0 if batched_command else None
    if y0 is None:
        y0 = jax.vmap(initial_state, in_axes=(0, cax, None))(params, command, t0)
    lead = {x.shape[0] for x in jax.tree.leaves(y0)}
    if lead != {B}:
        raise ValueError(f"simulate_batch: y0 needs the leading batch axis {B}, got {lead}")
    return _solve_batch(
        params,
        command,
        bool(batched_command),
        y0,
        ts,
        default_solver() if solver is None else solver,
        float(rtol),
        float(rtol if atol is None else atol),
        max_steps,
        diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        bool(progress),
        dt0,
        chunk,
    )


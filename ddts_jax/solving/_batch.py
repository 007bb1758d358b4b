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
import numpy as np

from ..model._commands import AbstractCommand
from ..model._params import Params
from ..model._state import N_STATES, State
from ..model._vector_field import vector_field
from . import _segments
from ._fast_field import from_scaled, state_scale, to_scaled
from ._options import UNSET, SolverOptions, resolve_options
from ._simulate import (
    STATS_KEYS,
    Solution,
    _f64,
    _solution,
    _start,
    _traced,
    channels,
    check_grid,
    host_solution,
    stroke_margin,
    trim,
)
from ._status import Status, from_diffrax

#: members per shared solve (`SolverOptions.chunk`)
DEFAULT_CHUNK = SolverOptions().chunk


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


def _one_batch(params, command, cax, Y0, t_start, rel, options: SolverOptions, numbers):
    """One shared solve of a (c, 91) batch over `t_start + rel` (traced, padded; tolerances
    `numbers`, as `_simulate._segment`): per-member results."""
    scale = state_scale()

    def member_field(t, yh, p, c):
        y = State.from_flat(yh[:N_STATES] * scale)
        dy = vector_field(t, y, (p, c)).to_flat() / scale
        alive = jnp.all(jnp.isfinite(dy)) & (stroke_margin(p, y) > 0.0)
        dy = jnp.where(alive, dy, 0.0)  # frozen: no motion, no error contribution
        return jnp.concatenate([dy, jnp.where(alive, 0.0, 1.0)[None]])  # + dead time

    def field(tau, Y, args):
        ps, c, ts0 = args
        return jax.vmap(member_field, in_axes=(None, 0, 0, cax))(ts0 + tau, Y, ps, c)

    sol = options.solve(diffrax.ODETerm(field), rel, Y0, (params, command, t_start),
                        norm=_worst_member_rms, numbers=numbers)  # fmt: skip
    tau_reached = sol.ts[1][-1]  # the segment's end, or where the step budget ran out
    Y_end = sol.ys[1][-1]
    dead_time = Y_end[:, N_STATES]
    failed = dead_time > 0.0
    # relative failure time (negative: failed in an earlier segment)
    tau_death = jnp.where(failed, tau_reached - dead_time, tau_reached)
    valid = rel[None, :] <= tau_death[:, None]  # (c, K+1)
    yh = jnp.where(valid[..., None], jnp.swapaxes(sol.ys[0][:, :, :N_STATES], 0, 1), jnp.nan)
    yh = yh.at[:, 0].set(Y0[:, :N_STATES])
    y_end = from_scaled(Y_end[:, :N_STATES])
    outside = ~(jax.vmap(stroke_margin)(params, y_end) > 0.0)
    status = jnp.where(failed, jnp.where(outside, Status.STROKE, Status.NONFINITE),
                       from_diffrax(sol.result)).astype(jnp.int32)  # fmt: skip
    t = t_start + rel
    outputs = jax.vmap(lambda p, c, y, v: channels(p, c, t, y, v), in_axes=(0, cax, 0, 0))(
        params, command, from_scaled(yh), valid)
    c = Y0.shape[0]
    return dict(
        yh=yh, valid=valid, status=status, Y_end=Y_end, outputs=outputs,
        tau_reached=jnp.broadcast_to(tau_reached, (c,)), tau_death=tau_death,
        stats={k: jnp.broadcast_to(sol.stats[k], (c,)) for k in STATS_KEYS},
    )  # fmt: skip


def _batch_segment(params, command, batched_command: bool, Y0, t_start, rel,
                   options: SolverOptions, numbers):  # fmt: skip
    """`_one_batch` over the whole batch, in chunks of `options.chunk` one after another
    (lax.map): each chunk's arrays stay in cache, and a stiff or failing member shares its
    small steps with its chunk only."""
    cax = 0 if batched_command else None
    B = Y0.shape[0]
    n, c = _chunk_plan(B, options.chunk)
    if n == 1:
        return _one_batch(params, command, cax, Y0, t_start, rel, options, numbers)
    ps, Ys = _split(params, B, n, c), _split(Y0, B, n, c)
    if batched_command:
        cs = _split(command, B, n, c)
        out = jax.lax.map(lambda a: _one_batch(a[0], a[1], 0, a[2], t_start, rel, options,
                                               numbers),
                          (ps, cs, Ys))  # fmt: skip
    else:
        out = jax.lax.map(lambda a: _one_batch(a[0], command, None, a[1], t_start, rel,
                                               options, numbers),
                          (ps, Ys))  # fmt: skip
    return jax.tree.map(lambda x: x.reshape((n * c,) + x.shape[2:])[:B], out)


def _batch_start(params, command, batched_command, y0, t0):
    cax = 0 if batched_command else None
    yax = None if y0 is None else 0
    y0, status0 = jax.vmap(lambda p, c, y: _start(p, c, y, t0), in_axes=(0, cax, yax))(
        params, command, y0)
    B = status0.shape[0]
    return jnp.concatenate([to_scaled(y0), jnp.zeros((B, 1))], axis=-1), status0


def _finish(seg, status0, t0, t_start, t1):
    """Per-member status and end time after the last segment."""
    status = jnp.where(status0 != Status.OK, status0, seg["status"])
    t_end = jnp.where(
        status0 != Status.OK, t0,
        jnp.where(status == Status.OK, t1,
                  t_start + jnp.clip(seg["tau_death"], t0 - t_start, seg["tau_reached"])),
    )  # fmt: skip
    return status, t_end


@eqx.filter_jit
def _batch_whole(params, command, batched_command: bool, y0, t0, rel, t1, options, numbers):
    """Initial states and the whole shared solve: the one compiled computation (`t0`, `t1`,
    the padded relative grid `rel` and the solver `numbers` traced, as `_simulate_whole`)."""
    Y0, status0 = _batch_start(params, command, batched_command, y0, t0)
    seg = _batch_segment(params, command, batched_command, Y0, t0, rel, options, numbers)
    status, t_end = _finish(seg, status0, t0, t0, t1)
    B = Y0.shape[0]
    return _solution(jnp.broadcast_to(t0 + rel, (B,) + rel.shape), from_scaled(seg["yh"]),
                     seg["outputs"], seg["valid"], status, t_end, seg["stats"])  # fmt: skip


_batch_start_jit = eqx.filter_jit(_batch_start)
_batch_segment_jit = eqx.filter_jit(_batch_segment)


def _batch_segments(params, command, batched_command, y0, ts, rate, options) -> Solution:
    """`simulate_batch` with a progress bar (segments, as `simulate`)."""
    t0, t1 = float(ts[0]), float(ts[-1])
    structure, numbers = options.split_numbers()
    Y, status0 = _batch_start_jit(params, command, batched_command, y0, _f64(t0))
    status0 = np.asarray(status0)
    pieces, stats = [], None
    solver_failed = False
    bar = _segments.Bar(t0, t1, "ddts simulate_batch")
    segments = _segments.n_segments(t0, t1)
    size = _segments.segment_size(ts, segments)
    try:
        for k, (a, b) in enumerate(_segments.plan(ts, segments)):
            rel = _segments.relative_grid(ts, a, b, rate, size)
            seg = jax.device_get(_batch_segment_jit(params, command, batched_command, Y,
                                                    _f64(ts[a]), _f64(rel), structure,
                                                    numbers))  # fmt: skip
            m = b - a + 1  # without the padded samples
            for key in ("yh", "valid"):
                seg[key] = seg[key][:, :m]
            seg["outputs"] = tuple(x[:, :m] for x in seg["outputs"])
            stats = seg["stats"] if stats is None else {
                key: (stats[key] + seg["stats"][key]).astype(seg["stats"][key].dtype)
                for key in STATS_KEYS}  # fmt: skip
            cut = 0 if k == 0 else 1
            pieces.append((seg["yh"][:, cut:], seg["valid"][:, cut:],
                           tuple(x[:, cut:] for x in seg["outputs"])))  # fmt: skip
            t_start, Y = float(ts[a]), seg["Y_end"]
            solver = seg["status"][seg["tau_death"] >= seg["tau_reached"]]
            budget = options.max_steps
            over = budget is not None and int(np.max(stats["num_steps"])) > budget
            if over:  # the step budget is checked at segment ends
                ok = seg["status"] == Status.OK
                seg["status"] = np.where(ok, Status.MAX_STEPS, seg["status"])
            if over or np.any(solver != Status.OK) or np.all(status0 != Status.OK):
                solver_failed = True
                break
            bar.reached(float(ts[b]))
    finally:
        bar.close(failed=solver_failed)
    status, t_end = (np.asarray(x) for x in _finish(seg, status0, t0, t_start, t1))
    n = len(ts)
    B = status.shape[0]

    def cat(parts, fill):
        x = np.concatenate(parts, axis=1)
        pad = np.full((B, n - x.shape[1]) + x.shape[2:], fill, dtype=x.dtype)
        return np.concatenate([x, pad], axis=1)

    yh = cat([p[0] for p in pieces], np.nan)
    valid = cat([p[1] for p in pieces], False)
    outputs = tuple(cat([p[2][j] for p in pieces], np.nan) for j in range(4))
    return host_solution(ts, yh, outputs, valid, status, t_end, stats)


def simulate_batch(
    params: Params,
    command: AbstractCommand,
    t1: float,
    *,
    t0: float = 0.0,
    rate: float = 1000.0,
    y0: State | None = None,
    batched_command: bool = False,
    options: SolverOptions | None = None,
    rtol: float = UNSET,
    atol: float | None = UNSET,
    solver: diffrax.AbstractSolver | None = UNSET,
    max_steps: int | None = UNSET,
    adjoint: diffrax.AbstractAdjoint | None = UNSET,
    progress: bool = UNSET,
    dt0: float | None = UNSET,
    chunk: int | None = UNSET,
) -> Solution:
    """Simulate B facilities together, with one shared adaptive step (see module docs).

    The batched counterpart of `jax.vmap(simulate)` for Monte-Carlo work on the CPU: the
    same model, solver and tolerances, and more throughput (`benchmarks/results.json`,
    section `batch`; `benchmarks/README.md`).

    **Arguments:**
    - `params`: a batch of B facilities: every numeric leaf carries a leading axis of size
      B, e.g. `jax.vmap(lambda v: set_value(params, "hydraulics.beta_e", v))(values)`.
    - `command`: one command shared by all members, or (with `batched_command=True`) a
      batch of B commands built the same way.
    - `y0`: a `State` with leading axis B; default the closed-loop equilibrium of each
      member (computed in the same compiled computation; a member without one gets the
      status `INVALID_PARAMS`).
    - `t1`, `t0`, `rate`, `options` and its overrides `rtol`, `atol`, `solver`,
      `max_steps`, `adjoint`, `progress`, `dt0`: as for `simulate` (no fixed step `dt`).
      The tolerance holds for every member (the step is accepted only when the worst
      member's error norm is <= 1).  `max_steps` counts the shared steps.
    - `chunk` (`SolverOptions.chunk`): members per shared solve (default 64).  A larger
      batch is split into balanced chunks solved one after another: each chunk's arrays
      stay in the caches, and members share steps (and a failing member's small steps)
      within their chunk only.  `None`: the whole batch in one solve.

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
    bad_chunk = isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1
    if chunk is not UNSET and chunk is not None and bad_chunk:
        raise ValueError(f"chunk must be a positive integer or None, got {chunk!r}")
    options = resolve_options(options, rtol=rtol, atol=atol, solver=solver,
                              max_steps=max_steps, adjoint=adjoint, progress=progress,
                              dt0=dt0, chunk=chunk)  # fmt: skip
    if options.dt is not None:
        raise ValueError("simulate_batch: fixed steps (dt) are not supported; "
                         "use jax.vmap(simulate)")
    ts = check_grid(t0, t1, rate)
    B = _batch_size(params)
    if y0 is not None:
        lead = {x.shape[0] for x in jax.tree.leaves(y0)}
        if lead != {B}:
            raise ValueError(f"simulate_batch: y0 needs the leading batch axis {B}, got {lead}")
    batched_command = bool(batched_command)
    if options.progress and not _traced((params, command, y0)):
        return _batch_segments(params, command, batched_command, y0, ts, float(rate), options)
    traced = _traced((params, command, y0))
    size = len(ts) if traced else _segments.bucket(len(ts))  # padded: as `simulate`
    rel = _segments.relative_grid(ts, 0, len(ts) - 1, float(rate), size)
    structure, numbers = options.replace(progress=False).split_numbers()
    sol = _batch_whole(params, command, batched_command, y0, _f64(ts[0]), _f64(rel),
                       _f64(ts[-1]), structure, numbers)  # fmt: skip
    return trim(sol, ts, axis=1)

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

from .._errors import SimulationError
from ..model._commands import AbstractCommand
from ..model._equilibrium import NO_EQUILIBRIUM, equilibrium
from ..model._params import Params
from ..model._state import LAYOUT, State
from ..runtime import _export
from . import _segments
from ._channels import STATE_CHANNELS, output_channels, state_channels
from ._channels import stroke_margin as stroke_margin
from ._fast_field import from_scaled, scaled_field, state_scale, to_scaled
from ._options import DEFAULT_MAX_STEPS, UNSET, SolverOptions, resolve_options
from ._segments import sample_times
from ._status import Status, from_diffrax

__all__ = ["DEFAULT_MAX_STEPS", "STATS_KEYS", "Solution", "sample_times", "simulate"]

#: the diffrax statistics kept in `Solution.stats`
STATS_KEYS = ("num_steps", "num_accepted_steps", "num_rejected_steps")


class Solution(eqx.Module):
    """Result of `simulate`, sampled at `t` (fields carry a leading time axis).

    Channels: `pose` (x_I, y_I, z_I, theta, psi, phi), `cmd_pose` (the command),
    `l_p` / `ldot_p` (actuator lengths and rates, eqs 111-114), `l_c` (commanded lengths,
    eq 20), `p1`, `p2` (the chambers' pressures as deviations from the valve null pressure,
    seed eqs 38-40; `_outputs.absolute_pressures` gives p_s/2 + p) and `dp = p1 - p2` (Pa),
    and the full `state`.  Samples after a
    terminating failure are NaN (`valid` is False there).  `status` is a `Status` value
    (int32; 0 ok); `t_end` is the time reached (the failure time when `status != 0`).
    `stats`: the solver's `num_steps`, `num_accepted_steps`, `num_rejected_steps`.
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
    stats: dict[str, Any]

    @property
    def ok(self) -> Bool[Array, ""]:
        return self.status == Status.OK

    def reason(self) -> str:
        """The status message of a single (unbatched) solution (`Status.message`)."""
        code = Status(int(self.status))
        return NO_EQUILIBRIUM if code == Status.INVALID_PARAMS else code.message


def default_solver() -> diffrax.AbstractSolver:
    """The default integrator: diffrax `Tsit5` (see docs/model.md section 8)."""
    return SolverOptions().solver


#: the channels a solve computes per sample (`output_channels`), in `Segment.outputs` order;
#: the others (`STATE_CHANNELS`) the `Solution` takes from the sampled states
SOLVED_CHANNELS = ("l_p", "ldot_p", "cmd_pose", "l_c")


def channels(params, command, t, ys: State, valid):
    """The `SOLVED_CHANNELS` of sampled states `ys` at times `t`, NaN where not `valid`."""
    out = jax.vmap(lambda ti, yi: output_channels(params, command, ti, yi, SOLVED_CHANNELS))(
        t, ys)
    return tuple(jnp.where(valid[:, None], out[c], jnp.nan) for c in SOLVED_CHANNELS)


def start_status(params, y0: State, ok) -> Array:
    """Status of an initial state: INVALID_PARAMS (no equilibrium), NONFINITE, STROKE (a leg
    outside its stroke: a diffrax event fires on a sign change only) or OK."""
    finite = jnp.all(jnp.isfinite(y0.to_flat()))
    outside = ~(stroke_margin(params, y0) > 0.0)
    status = jnp.where(outside, Status.STROKE, Status.OK)
    status = jnp.where(finite, status, Status.NONFINITE)
    return jnp.where(ok, status, Status.INVALID_PARAMS).astype(jnp.int32)


def _start(params, command, y0, t0):
    """(y0, status at t0): `y0`, or the closed-loop equilibrium when it is None."""
    if y0 is None:
        y0, ok = equilibrium(params, command, t0)
    else:
        ok = jnp.asarray(True)
    return y0, start_status(params, y0, ok)


class Segment(eqx.Module):
    """One solve over `t_start + rel` (see `_segments`)."""

    yh: Array  # (K+1, 90) scaled states, NaN where not valid
    valid: Array  # (K+1,)
    tau_end: Array  # time reached, relative to the segment start
    status: Array
    stats: dict
    yh_end: Array  # (90,) state at tau_end
    outputs: tuple  # channels (l_p, ldot_p, cmd_pose, l_c), NaN where not valid


def _segment(params, command, yh0, frozen, t_start, rel, options: SolverOptions, numbers):
    """Integrate the scaled state from `yh0` at `t_start` over the relative grid `rel` (an
    array: traced, padded by repeating its last time) with the tolerances and step
    `numbers` (`SolverOptions.split_numbers`).  A `frozen` start (its status already
    decided) has a zero field."""

    def field(tau, yh, args):
        p, c, ts0, frz = args
        return jnp.where(frz, 0.0, scaled_field(ts0 + tau, yh, (p, c)))

    # (diffrax calls event functions with keywords t, y, args)
    def stroke(t, y, args, **kwargs):  # real-valued: the root finder locates the crossing
        return stroke_margin(args[0], from_scaled(y))

    def nonfinite(t, y, args, **kwargs):
        return jnp.logical_not(jnp.all(jnp.isfinite(y)))

    y_safe = jnp.where(jnp.isfinite(yh0), yh0, 0.0)
    sol = options.solve(
        diffrax.ODETerm(field),
        rel,
        y_safe,
        (params, command, t_start, frozen),
        event=diffrax.Event((stroke, nonfinite), root_finder=optx.Newton(rtol=1e-10, atol=1e-10)),
        numbers=numbers,
    )
    # The second SubSaveAt holds the time the solve actually reached (the event time when
    # one terminated it; diffrax's `sol.t1` is the requested end time).
    tau_end = jnp.where(frozen, 0.0, sol.ts[1][-1])
    valid = rel <= tau_end
    yh = jnp.where(valid[:, None], sol.ys[0], jnp.nan).at[0].set(yh0)
    _, nonfinite_hit = sol.event_mask
    status = jnp.where(
        sol.result == diffrax.RESULTS.event_occurred,
        jnp.where(nonfinite_hit, Status.NONFINITE, Status.STROKE),
        from_diffrax(sol.result),
    ).astype(jnp.int32)
    ys = from_scaled(yh)
    outputs = channels(params, command, t_start + rel, ys, valid)
    return Segment(yh, valid, tau_end, status, {k: sol.stats[k] for k in STATS_KEYS},
                   sol.ys[1][-1], outputs)  # fmt: skip


@eqx.filter_jit
def _simulate_whole(params, command, y0, t0, rel, t1, options, numbers):
    """Initial state and the whole solve: the one compiled computation of `simulate`.
    `t0`, `t1` (float64 scalars), the padded relative grid `rel` and the solver `numbers`
    are traced: one program serves every span, rate and tolerance of one padded size."""
    y0, status0 = _start(params, command, y0, t0)
    frozen = status0 != Status.OK
    seg = _segment(params, command, to_scaled(y0), frozen, t0, rel, options, numbers)
    status = jnp.where(frozen, status0, seg.status)
    t_end = jnp.where(status == Status.OK, t1, t0 + seg.tau_end)
    return _solution(t0 + rel, from_scaled(seg.yh), seg.outputs, seg.valid, status, t_end,
                     seg.stats)  # fmt: skip


_start_jit = eqx.filter_jit(lambda params, command, y0, t0: (lambda y, s: (to_scaled(y), s))(
    *_start(params, command, y0, t0)))  # fmt: skip
_segment_jit = eqx.filter_jit(_segment)
# the programs a `simulate` outside a trace runs, kept on disk while the compilation cache
# is on (`_export.on_disk`: a later process loads them instead of tracing the model)
_whole_program = _export.on_disk(_simulate_whole, "_simulate_whole")
_start_program = _export.on_disk(_start_jit, "_start_jit")
_segment_program = _export.on_disk(_segment_jit, "_segment")


def _host(x) -> Array:
    """A host value as a JAX array, by a transfer: `jnp.asarray` of a NumPy array runs an
    eager operation, compiled once per shape (jax 0.10.1), which a new output length must not
    pay."""
    return jax.device_put(np.asarray(x))


def _f64(x) -> Array:
    return jax.device_put(np.asarray(x, dtype=np.float64))


def _simulate_segments(params, command, y0, ts, rate, options) -> Solution:
    """`simulate` with a progress bar: the solve in segments, the bar updated between them."""
    t0, t1 = float(ts[0]), float(ts[-1])
    structure, numbers = options.split_numbers()
    yh, status0 = _start_program(params, command, y0, _f64(t0))
    pieces, stats = [], {k: 0 for k in STATS_KEYS}
    status, t_end = int(status0), t0
    bar = _segments.Bar(t0, t1, "ddts simulate")
    segments = _segments.n_segments(t0, t1)
    size = _segments.segment_size(ts, segments)
    try:
        for k, (a, b) in enumerate(_segments.plan(ts, segments)):
            rel = _segments.relative_grid(ts, a, b, rate, size)
            frozen = status != Status.OK
            seg = jax.device_get(_segment_program(params, command, yh, _host(frozen),
                                                  _f64(ts[a]), _f64(rel), structure, numbers))
            seg = _trim_segment(seg, b - a + 1)
            pieces.append(_drop_first(seg, k))
            for key in STATS_KEYS:
                stats[key] += int(seg.stats[key])
            if frozen:
                break
            status = int(seg.status)
            if options.max_steps is not None and status == Status.OK \
                    and stats["num_steps"] > options.max_steps:  # fmt: skip
                status = int(Status.MAX_STEPS)
            if status != Status.OK:
                t_end = float(ts[a]) + float(seg.tau_end)
                break
            t_end = float(ts[b])
            yh = seg.yh_end
            bar.reached(t_end)
    finally:
        bar.close(failed=status != Status.OK)
    stats = {k: np.asarray(v, dtype=np.asarray(seg.stats[k]).dtype) for k, v in stats.items()}
    return _assemble(ts, pieces, status, t_end, stats)


def _trim_segment(seg: Segment, n: int) -> Segment:
    """A host-side segment without its padded samples."""
    return eqx.tree_at(lambda s: (s.yh, s.valid, s.outputs), seg,
                       (seg.yh[:n], seg.valid[:n], tuple(x[:n] for x in seg.outputs)))  # fmt: skip


def _timed(sol: Solution) -> tuple:
    """The `Solution` fields with a time axis, but `t`."""
    return (sol.pose, sol.cmd_pose, sol.l_p, sol.ldot_p, sol.l_c, sol.p1, sol.p2, sol.dp,
            sol.state, sol.valid)  # fmt: skip


def trim(sol: Solution, ts: np.ndarray, axis: int = 0) -> Solution:
    """`sol` computed on a padded grid, cut to the `len(ts)` samples of `ts` along the time
    `axis` (1 for a batch), with `t` the exact host times `ts` (broadcast over a batch).
    Outside a trace the cut is made on the host (NumPy), so that no program is compiled
    for the new length; under one it is a slice of the caller's trace."""
    n = len(ts)

    def cut(x):
        if np.shape(x)[axis] == n:
            return x
        if isinstance(x, jax.core.Tracer):
            return jax.lax.slice_in_dim(x, 0, n, axis=axis)
        return _host(np.asarray(x)[(slice(None),) * axis + (slice(0, n),)])

    shape = np.shape(sol.t)[:axis] + (n,)
    if _traced(sol.t):
        t = jnp.broadcast_to(jnp.asarray(ts), shape)
    else:
        t = _host(np.broadcast_to(ts, shape))
    return eqx.tree_at(lambda s: (s.t,) + _timed(s), sol,
                       (t,) + tuple(jax.tree.map(cut, x) for x in _timed(sol)))  # fmt: skip


def _drop_first(seg: Segment, k: int) -> Segment:
    if k == 0:
        return seg
    return eqx.tree_at(lambda s: (s.yh, s.valid, s.outputs), seg,
                       (seg.yh[1:], seg.valid[1:], tuple(x[1:] for x in seg.outputs)))  # fmt: skip


def _assemble(ts, pieces, status, t_end, stats) -> Solution:
    """A `Solution` from host-side segments (samples after the last one are NaN)."""
    n = len(ts)

    def cat(parts, width):
        x = np.concatenate(parts, axis=0)
        pad = np.full((n - x.shape[0],) + x.shape[1:], np.nan if width else False)
        return np.concatenate([x, pad.astype(x.dtype)], axis=0)

    yh = cat([p.yh for p in pieces], 1)
    valid = cat([p.valid for p in pieces], 0)
    outputs = tuple(cat([p.outputs[j] for p in pieces], 1) for j in range(4))
    return host_solution(ts, yh, outputs, valid, status, t_end, stats)


def host_solution(ts, yh, outputs, valid, status, t_end, stats) -> Solution:
    """`_solution` from host (NumPy) results: the scaled states `yh` (..., n, 90) unscaled
    and split in NumPy (the same operations, so the same bits), so that no program is
    compiled for the number of samples `n`; `t` is `ts` broadcast over leading axes."""
    flat = np.asarray(yh) * np.asarray(state_scale())
    cuts = np.cumsum([width for _, width, _ in LAYOUT])[:-1]
    parts = dict(zip((name for name, _, _ in LAYOUT), np.split(flat, cuts, axis=-1)))
    shapes = {name: shape for name, _, shape in LAYOUT}
    ys = State(**{k: x.reshape(flat.shape[:-1] + shapes[k]) for k, x in parts.items()})
    sol = _solution(np.broadcast_to(ts, flat.shape[:-1]), ys, tuple(map(np.asarray, outputs)),
                    np.asarray(valid), np.asarray(status, dtype=np.int32),
                    np.asarray(t_end, dtype=np.float64),
                    {k: np.asarray(v) for k, v in stats.items()})  # fmt: skip
    return jax.tree.map(_host, sol)


def _solution(ts, ys: State, outputs, valid, status, t_end, stats) -> Solution:
    """A `Solution` from the sampled states, the `SOLVED_CHANNELS` and the status (shared
    by `simulate` and `simulate_batch`; fields may carry a leading batch axis; NumPy
    fields stay NumPy, `host_solution`)."""
    solved = dict(zip(SOLVED_CHANNELS, outputs, strict=True))
    return Solution(
        t=ts,
        **solved,
        **state_channels(ys, STATE_CHANNELS),
        state=ys,
        valid=valid,
        status=status.astype(jnp.int32),
        t_end=t_end,
        stats=stats,
    )


def _traced(x) -> bool:
    return any(isinstance(leaf, jax.core.Tracer) for leaf in jax.tree.leaves(x))


def check_grid(t0, t1, rate) -> np.ndarray:
    if not t1 > t0:
        raise ValueError(f"t1 must be greater than t0, got t0={t0}, t1={t1}")
    if not rate > 0:
        raise ValueError(f"rate must be positive, got {rate}")
    return sample_times(float(t0), float(t1), float(rate))


def _whole(params, command, y0, ts, rate, options, traced) -> Solution:
    """The one compiled solve over `ts`, padded to a `_segments.bucket` size (outside a
    trace: so that another span or rate reuses it; under one the caller's program is
    compiled for its own span anyway, and the grid is not padded), then trimmed."""
    size = len(ts) if traced else _segments.bucket(len(ts))
    rel = _segments.relative_grid(ts, 0, len(ts) - 1, rate, size)
    structure, numbers = options.replace(progress=False).split_numbers()
    sol = _whole_program(params, command, y0, _f64(ts[0]), _f64(rel), _f64(ts[-1]),
                         structure, numbers)  # fmt: skip
    return trim(sol, ts)


def simulate(
    params: Params,
    command: AbstractCommand,
    t1: float,
    *,
    t0: float = 0.0,
    rate: float = 1000.0,
    y0: State | None = None,
    throw: bool = True,
    options: SolverOptions | None = None,
    rtol: float = UNSET,
    atol: float | None = UNSET,
    solver: diffrax.AbstractSolver | None = UNSET,
    max_steps: int | None = UNSET,
    adjoint: diffrax.AbstractAdjoint | None = UNSET,
    progress: bool = UNSET,
    dt0: float | None = UNSET,
    dt: float | None = UNSET,
) -> Solution:
    """Simulate the DDTS table from `t0` to `t1` under `command`.

    **Arguments:**
    - `params`, `command`: the facility (`load_params`) and the command (`load_command`).
    - `t1`, `t0`: time span, s.  `rate`: output sample rate, Hz (outputs at t0 + k/rate,
      and t1).  Python numbers; they are traced values of the compiled solve, whose output
      grid is padded to one of a few sizes (`_segments.bucket`), so that another span or
      rate reuses the compiled program (one program per size: up to 4096 samples, then
      each doubling), as do other tolerances and parameter or command values.
    - `y0`: initial `State`; default `initial_state(params, command, t0)` (closed-loop
      equilibrium of the command frozen at t0), solved inside the same compiled computation.
    - `throw`: raise on failure.  Outside `jit`/`vmap` this raises `SimulationError` with
      the reason and the time, after the solve (which itself never throws).  Under a
      transformation the status is traced, so an equinox runtime error (`eqx.error_if`) is
      raised when any member failed; that check is a host callback in *your* computation
      (keeping it out of the persistent compilation cache): pass `throw=False` under
      `jit`/`vmap` and inspect `Solution.status`.
    - `options`: a `SolverOptions` (solver, tolerances, controller, step budget, adjoint,
      fixed step, progress bar).  The keyword arguments `rtol`, `atol`, `solver`,
      `max_steps`, `adjoint`, `progress`, `dt0`, `dt` override its fields (see
      `SolverOptions` for their meaning; defaults: Tsit5, rtol = atol = 1e-6,
      max_steps = 100,000).
    - `progress=True` draws a tqdm bar on stderr: the solve runs in segments of about
      0.5 s, the bar updated from Python between them (results agree with one solve to the
      tolerance; the step budget is checked at segment ends).  Ignored under `jit`/`vmap`.

    **Returns:** a `Solution`.  Works under `jax.vmap` over `params` and `command` and is
    differentiable with respect to every numeric parameter.
    """
    options = resolve_options(options, rtol=rtol, atol=atol, solver=solver,
                              max_steps=max_steps, adjoint=adjoint, progress=progress,
                              dt0=dt0, dt=dt)  # fmt: skip
    ts = check_grid(t0, t1, rate)
    traced = _traced((params, command, y0))
    if options.progress and not traced:
        sol = _simulate_segments(params, command, y0, ts, float(rate), options)
    else:
        sol = _whole(params, command, y0, ts, float(rate), options, traced)
    if not throw:
        return sol
    if _traced(sol.status) or np.ndim(sol.status) != 0:
        failed = jnp.any(sol.status != Status.OK)
        msg = ("ddts_jax.simulate: simulation failed (see Status); pass throw=False and read "
               "Solution.status / Solution.t_end")
        return eqx.error_if(sol, failed, msg)
    if int(sol.status) != Status.OK:
        raise SimulationError(sol.reason(), float(sol.t_end))
    return sol

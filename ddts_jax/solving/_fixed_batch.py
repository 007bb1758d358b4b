"""`fixed_step_batch`: a lean fixed-step integrator for batches of facilities.

`simulate_batch` (diffrax, one shared adaptive step) spends ~40 % of a member-step outside the
vector field: step control, output interpolation, saving, masking (benchmarks/README.md).
For throughput work at a *known* accuracy a fixed step does without all of that: the step is a
`lax.scan` over n = (t1 - t0) / dt steps of B members at once ((B, 90) arrays, one vmapped
vector field per stage), outputs are taken at step ends (every `save_every` steps) or, from
the dense output, at given times, and the sweep metrics can be accumulated on the fly instead
of saving a time history.

Methods (`method=`), both stepped by `_rk.rk_step` (diffrax's own `solver.step`, the step
`simulate_batch` takes; the dense output from diffrax's interpolants):

- ``"tsit5"``: diffrax's `Tsit5` (6 new evaluations per step, FSAL): within 1e-6 m over
  10 s at 5.5 ms on the reference facility (`STEP_TABLE`), a step set by stability (the
  fastest closed-loop poles, |lambda| ~ 500-600 1/s) rather than accuracy.
- ``"rk4"``: the classical Runge-Kutta scheme (`_rk.RK4`, 4 new evaluations per step, FSAL):
  stable at 4 ms, not at 4.5 ms (`STEP_TABLE`).

Every step forms the tableau's embedded error estimate from its own stages (`b_error`; no
extra vector field): with dense output always, with `error=True` on the plain path too
(`FixedStepResult.error`, `ERROR_NAMES`).

Failures: a member whose state turns non-finite or leaves the stroke [l_0, l_0 + l_pm] is
frozen at its last good step end (status 2 or 3, `t_end` that step's time, to within dt); the
others go on.  Everything is differentiable: `jax.grad` through the scan with each step
rematerialised (the default adjoint, `diffrax.RecursiveCheckpointAdjoint()`), `jax.jacfwd`
with `adjoint=diffrax.ForwardMode()`, both with `diffrax.DirectAdjoint()` (`_rk.for_adjoint`).
"""

from __future__ import annotations

from collections.abc import Mapping

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model._commands import AbstractCommand
from ..model._equilibrium import initial_state
from ..model._params import Params
from ..model._state import State
from ..model._vector_field import vector_field
from ._channels import CHANNELS as CHANNELS
from ._channels import leg_lengths, output_channels, stroke_bounds, stroke_margins
from ._dense import Points, points
from ._metrics import Metric, MetricSet
from ._rk import DEFAULT_ADJOINT, SOLVERS, for_adjoint, rk_step
from ._status import Status
from ._step_table import STEP_TABLE as STEP_TABLE
from ._step_table import step_for_accuracy as step_for_accuracy

STATUS_OK, STATUS_STROKE, STATUS_NONFINITE = Status.OK, Status.STROKE, Status.NONFINITE

METHODS = tuple(SOLVERS)


class FixedStepResult(eqx.Module):
    """What `fixed_step_batch` returns (leading batch axis B on every per-member field).

    `t` (T,): the saved times (every `save_every` steps, t0 included); `state`: the `State`
    at those times (B, T, ...), or None when `save_state=False`; `l_p`, `l_c`, `pose`,
    `cmd_pose`, `dp` (B, T, 6) where asked for (`channels`); `metrics` a dict of (B,) streaming
    metrics (`metrics`, `_metrics.MetricSet`); `error` a dict of (B,) error
    estimates from the method's embedded pair (`ERROR_NAMES`; with `metric_times` /
    `save_times` or `error=True`, otherwise empty); `y_end` the final `State`; `status` 0 ok /
    2 non-finite / 3 stroke; `t_end` the last good time; `n_steps` the steps taken."""

    t: jax.Array
    channels: dict
    state: State | None
    metrics: dict
    error: dict
    y_end: State
    status: jax.Array
    t_end: jax.Array
    n_steps: int = eqx.field(static=True)


def _metric_set(metrics) -> MetricSet | None:
    """`fixed_step_batch`'s `metrics` argument as a `MetricSet` (None: no metrics)."""
    if isinstance(metrics, MetricSet):
        return metrics
    if metrics is True:
        return MetricSet()
    if metrics is False or metrics is None:
        return None
    if isinstance(metrics, Mapping):
        return MetricSet(metrics)
    raise TypeError(f"metrics must be a bool, a mapping of Metric or a MetricSet, got "
                    f"{type(metrics).__name__}")


def _min_stroke_margin(p, l_p):
    """The smallest stroke margin of one member's legs `l_p` (6,), m."""
    return jnp.min(stroke_margins(l_p, *stroke_bounds(p.actuator.l_0, p.actuator.l_pm)))


#: the error estimates of `fixed_step_batch` (`FixedStepResult.error`: with dense output, or
#: `error=True`), from the method's embedded pair (`b_error` of its diffrax tableau: the
#: step's stages and the FSAL derivative at its end, no extra vector field), one value per
#: member, over the steps it took (the step that failed included):
#: - ``leg_error``: sum over steps of the largest leg-length change, m, that the step's local
#:   error estimate makes (a global-error proxy: the local errors added without decay);
#: - ``max_local_leg_error``: the largest such change in one step, m;
#: - ``max_local_error``: the largest RMS norm of the local error estimate of the scaled
#:   state (`State.typical_scale` units, the RMS over the 90 components);
#: inf where the estimate is not finite.
ERROR_NAMES = ("leg_error", "max_local_leg_error", "max_local_error")


def _error_init(B):
    z = jnp.zeros((B,))
    return {"leg_error": z, "max_local_leg_error": z, "max_local_error": z}


def _error_update(acc, E, legs_n, legs_e, live):
    """Add one step: `E` (B, 90) the scaled local error estimate, `legs_n`, `legs_e` (B, 6)
    the leg lengths at the step end and at the step end less `E`; members not `live` keep
    their values."""
    d_leg = jnp.max(jnp.abs(legs_n - legs_e), axis=-1)
    d_leg = jnp.where(jnp.isfinite(d_leg), d_leg, jnp.inf)
    rms = jnp.sqrt(jnp.mean(E**2, axis=-1))
    rms = jnp.where(jnp.isfinite(rms), rms, jnp.inf)
    return {
        "leg_error": acc["leg_error"] + jnp.where(live, d_leg, 0.0),
        "max_local_leg_error": jnp.maximum(acc["max_local_leg_error"],
                                           jnp.where(live, d_leg, 0.0)),  # fmt: skip
        "max_local_error": jnp.maximum(acc["max_local_error"], jnp.where(live, rms, 0.0)),
    }


def _judge(live, status, t_end, tn, Yn, margin):
    """Members that stay `live` through a step ending at `tn` (finite, inside the stroke),
    their status and last good time."""
    finite = jnp.all(jnp.isfinite(Yn), axis=-1)
    ok = live & finite & (margin > 0.0)
    newly = live & ~ok
    status = jnp.where(newly, jnp.where(finite, STATUS_STROKE, STATUS_NONFINITE), status)
    return ok, status, jnp.where(ok, tn, t_end)


def _start_status(Y0, margin0):
    live0 = jnp.all(jnp.isfinite(Y0), axis=-1) & (margin0 > 0.0)
    status0 = jnp.where(live0, STATUS_OK,
                        jnp.where(~(margin0 > 0.0), STATUS_STROKE, STATUS_NONFINITE))  # fmt: skip
    return live0, status0.astype(jnp.int32)


def fixed_step_batch(
    params: Params,
    command: AbstractCommand,
    t1: float,
    dt: float,
    *,
    method: str = "tsit5",
    t0: float = 0.0,
    y0: State | None = None,
    batched_command: bool = False,
    save_every: int | None = 1,
    channels: tuple[str, ...] = ("l_p",),
    save_state: bool = False,
    metrics: bool | Mapping[str, Metric] | MetricSet = False,
    settle: float = 0.0,
    error: bool = False,
    checkpoint_steps: bool = True,
    metric_times=None,
    save_times=None,
    param_axes=None,
    adjoint: diffrax.AbstractAdjoint = DEFAULT_ADJOINT,
) -> FixedStepResult:
    """Integrate B facilities from `t0` to `t1` with n = ceil((t1 - t0) / dt) equal steps.

    - `params`: a batch (every numeric leaf with leading axis B), as for `simulate_batch`.
    - `command`: shared, or batched with `batched_command=True`.
    - `dt`: the largest step, s: n = ceil((t1 - t0) / dt) equal steps, rounded up to a
      multiple of `save_every`.  Choose it for the
      accuracy wanted: `step_for_accuracy` or the measured table in
      benchmarks/matched_accuracy.json.
    - `method`: ``"tsit5"`` (default: the fastest at matched accuracy,
      benchmarks/matched_accuracy.json) or ``"rk4"`` (module docs).
    - `save_every`: outputs every `save_every` steps (t0 included), None: none.  `channels`:
      which of `CHANNELS` (``pose, cmd_pose, l_p, ldot_p, l_c, p1, p2, dp``) to save;
      `save_state`: also the full State.
    - `metrics`: accumulate streaming metrics (`_metrics.Metric`) at every step end, so no
      time history is needed: True the sweep's built-in ones (`BUILTIN_METRICS`), a mapping
      {name: Metric} those and these, or a `MetricSet`; `settle` is the samples' settle
      time (the leg and pose errors count t >= settle).
    - `error`: also form the embedded error estimate of every step (`FixedStepResult.error`,
      `ERROR_NAMES`); always formed with `metric_times` / `save_times`.
    - `metric_times` (with `metrics=True`), `save_times` (with `save_every=None`): increasing
      times in [t0, t1] (host numbers, e.g. `sample_times(t0, t1, rate)`) at which to take
      the metrics and to save `channels` instead of at step ends: the state there is the
      method's dense output (diffrax's `interpolation_cls` of the solver: for Tsit5 the
      interpolant diffrax uses for `SaveAt(ts=...)`, from the step's stages and the FSAL
      derivative at its end, so no extra vector field per step), and `t` is `save_times`.
      The metrics are then those of a `Solution` sampled at `metric_times` (the sweep's
      metrics at its `rate`).  This path also forms the error estimate of every step:
      whether the step serves each member (the sweep's `--accuracy` check).
    - `checkpoint_steps`: rematerialise each step under reverse-mode differentiation (only
      the (B, 90) state per step is stored).
    - `adjoint`: which automatic differentiation the steps support, as in
      `diffrax.diffeqsolve`: `diffrax.RecursiveCheckpointAdjoint()` (default) reverse mode
      (`jax.grad`), `diffrax.ForwardMode()` forward mode (`jax.jvp`, `jax.jacfwd`),
      `diffrax.DirectAdjoint()` both (`_rk.for_adjoint`; the forward results are the same).
    - `param_axes`: which leaves of `params` carry the batch axis: a pytree like `params`
      of 0 (batched, leading axis B) and None (one value shared by every member, no batch
      axis), e.g. `varied_axes(params, keys)`; at least one leaf batched (or `y0` given).
      None (default): every leaf batched.  A shared leaf is used as it is inside the
      vmapped vector field instead of being copied B times (`benchmarks/shared_params_ab.py`).

    Not jitted itself: call it inside `jax.jit` (or `eqx.filter_jit`).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    mset = _metric_set(metrics)
    metrics = mset is not None
    if not (t1 > t0 and dt > 0):
        raise ValueError(f"need t1 > t0 and dt > 0, got t0={t0}, t1={t1}, dt={dt}")
    n = max(1, int(np.ceil((t1 - t0) / dt - 1e-9)))
    if save_every is not None:  # a whole number of output intervals: n up to a multiple
        n = -(-n // int(save_every)) * int(save_every)
    h = (float(t1) - float(t0)) / n  # dt, or slightly less so that n steps end at t1
    common, legs_from_state = _setup(params, command, method=method, t0=float(t0), h=h,
                                     n=n, y0=y0, batched_command=batched_command,
                                     channels=channels, mset=mset, settle=settle,
                                     checkpoint_steps=checkpoint_steps,
                                     param_axes=param_axes, adjoint=adjoint)  # fmt: skip
    if metric_times is not None or save_times is not None:
        if save_times is not None and save_every is not None:
            raise ValueError("save_times replaces save_every: pass save_every=None")
        if metrics != (metric_times is not None):
            raise ValueError("metric_times goes with metrics=True (and metrics=True with "
                             "save_times needs metric_times)")  # fmt: skip
        if save_state:
            raise ValueError("save_state is not available with save_times")
        return _dense_solve(**common, channels=tuple(channels), metric_times=metric_times,
                            save_times=save_times)  # fmt: skip
    return _plain_solve(**common, channels=tuple(channels), save_every=save_every,
                        save_state=save_state, metrics=metrics, error=error,
                        legs_from_state=legs_from_state)  # fmt: skip


def _setup(params, command, *, method, t0, h, n, y0, batched_command, channels, mset, settle,
           checkpoint_steps, param_axes=None,
           adjoint=DEFAULT_ADJOINT):  # fmt: skip
    """The batched vector field, outputs and start of `fixed_step_batch` (n steps of h from
    t0; h may be a traced value): the keywords of `_dense_solve` / `_plain_solve`, and
    `legs_from_state`."""
    cax = 0 if batched_command else None
    pax = 0 if param_axes is None else param_axes
    if y0 is None:
        y0 = jax.vmap(initial_state, in_axes=(pax, cax, None))(params, command, t0)
    B = y0.p1.shape[0]
    scale = State.typical_scale().to_flat()
    solver = for_adjoint(SOLVERS[method], adjoint)

    def member_f(t, yh, p, c):
        return vector_field(t, State.from_flat(yh * scale), (p, c)).to_flat() / scale

    # one trace of the batched vector field for its two uses (the first stage at t0, the
    # stage loop): a nested jit is traced once per argument shapes (a shorter trace and
    # lowering; XLA inlines it, so the compiled code is the same)
    f_jit = jax.jit(lambda t, Y: jax.vmap(member_f, in_axes=(None, 0, pax, cax))(
        t, Y, params, command))  # fmt: skip

    def f(t, Y):
        return f_jit(jnp.asarray(t, jnp.float64), Y)  # (one argument type for every use)

    bad = [ch for ch in channels if ch not in CHANNELS]
    if bad:
        raise ValueError(f"unknown channels {bad}: use some of {', '.join(CHANNELS)}")
    names = tuple(dict.fromkeys(("l_p",) + tuple(channels) + (mset.channels if mset else ())))

    def member_out(t, Y):
        ys = State.from_flat(Y * scale)
        return jax.vmap(lambda p, cc, y: output_channels(p, cc, t, y, names),
                        in_axes=(pax, cax, 0))(params, command, ys), ys  # fmt: skip

    Y0 = y0.to_flat() / scale

    def member_legs(p, y):
        return leg_lengths(p, y)

    def legs_from_state(ys):
        return jax.vmap(member_legs, in_axes=(pax, 0))(params, ys)

    def legs_of(Y):  # (B, 90) scaled -> (B, 6) leg lengths, m
        return legs_from_state(State.from_flat(Y * scale))

    def margin_of(l_p):
        return jax.vmap(_min_stroke_margin, in_axes=(pax, 0))(params, l_p)

    common = dict(solver=solver, f=f, member_out=member_out, margin_of=margin_of,
                  legs_of=legs_of, params=params, Y0=Y0, scale=scale, t0=t0, h=h, n=n,
                  B=B, settle=settle, checkpoint_steps=checkpoint_steps,
                  mset=mset, pax=pax)  # fmt: skip
    return common, legs_from_state


def _plain_solve(*, solver, f, member_out, margin_of, legs_of, legs_from_state, params, Y0,
                 scale, t0, h, n, B, settle, checkpoint_steps, mset, pax, channels,
                 save_every, save_state, metrics, error) -> FixedStepResult:  # fmt: skip
    """`fixed_step_batch` with outputs at step ends (see there)."""
    save = save_every is not None
    want_out = save or metrics

    def observe(t, Y):
        return member_out(t, Y) if want_out else (None, State.from_flat(Y * scale))

    def legs(out, ys):
        return out["l_p"] if out is not None else legs_from_state(ys)

    out0, ys0 = observe(t0, Y0)
    live0, status0 = _start_status(Y0, margin_of(legs(out0, ys0)))

    def pick(out, ys):
        d = {k: out[k] for k in channels} if save else {}
        if save and save_state:
            d["state"] = ys
        return d

    acc0 = mset.update_batch(mset.init(B), t0, settle, out0, ys0, params, live0, pax) if metrics \
        else {}  # fmt: skip

    def advance(carry, k, record):
        Y, K1, live, status, t_end, acc, err = carry
        tn = t0 + (k + 1) * h
        s = rk_step(solver, f, t0 + k * h, h, Y, K1)
        if record or metrics:
            out, ys = member_out(tn, s.y1)
        else:
            out, ys = None, State.from_flat(s.y1 * scale)
        legs_n = legs(out, ys)
        if error:
            err = _error_update(err, s.y_error, legs_n, legs_of(s.y1 - s.y_error), live)
        ok, status, t_end = _judge(live, status, t_end, tn, s.y1, margin_of(legs_n))
        Yn = jnp.where(ok[:, None], s.y1, Y)
        K1 = jnp.where(ok[:, None], s.f1, K1)
        if metrics:
            acc = mset.update_batch(acc, tn, settle, out, ys, params, ok, pax)
        rec = None
        if record:
            rec = jax.tree.map(lambda x: jnp.where(
                ok.reshape((B,) + (1,) * (x.ndim - 1)), x, jnp.nan), pick(out, ys))  # fmt: skip
        return (Yn, K1, ok, status, t_end, acc, err), rec

    carry0 = (Y0, f(t0, Y0), live0, status0, jnp.full((B,), t0), acc0,
              _error_init(B) if error else {})  # fmt: skip
    inner = save_every if save else 1

    def outer_body(carry, kk):
        if inner > 1:
            carry, _ = jax.lax.scan(lambda cr, j: (advance(cr, kk * inner + j, False)[0], None),
                                    carry, jnp.arange(inner - 1))  # fmt: skip
        return advance(carry, kk * inner + inner - 1, save)

    fn = jax.checkpoint(outer_body) if checkpoint_steps else outer_body
    carry, recs = jax.lax.scan(fn, carry0, jnp.arange(n // inner))
    ts = t0 + h * inner * np.arange(n // inner + 1)
    Y, _, _, status, t_end, acc, err = carry

    chans, state = {}, None
    if save:
        first = pick(out0, ys0)
        first = jax.tree.map(lambda x: jnp.where(
            live0.reshape((B,) + (1,) * (x.ndim - 1)), x, jnp.nan), first)  # fmt: skip
        full = jax.tree.map(lambda a0, r: jnp.concatenate([a0[None], r], 0), first, recs)
        full = jax.tree.map(lambda x: jnp.swapaxes(x, 0, 1), full)  # (B, T, ...)
        state = full.pop("state", None)
        chans = full
    return FixedStepResult(
        t=jnp.asarray(ts),
        channels=chans,
        state=state,
        metrics=mset.finish_batch(acc) if metrics else {},
        error=err,
        y_end=State.from_flat(Y * scale),
        status=status,
        t_end=t_end,
        n_steps=n,
    )


def _dense_solve(*, solver, f, member_out, margin_of, legs_of, params, Y0, scale, t0, h, n, B,
                 settle, checkpoint_steps, mset, pax, channels, metric_times, save_times,
                 live_steps=None) -> FixedStepResult:  # fmt: skip
    """`fixed_step_batch` with the dense output at given times (see there).  `save_times`
    may be laid out already (a `Points` of n rows, possibly traced: `fixed_step_padded`);
    `live_steps` (possibly traced): the steps from it on are skipped (NaN outputs)."""
    mp = points(metric_times, t0, h, n) if metric_times is not None else None
    sp = save_times if isinstance(save_times, Points) or save_times is None \
        else points(save_times, t0, h, n)  # fmt: skip
    m_m = mp.m if mp is not None else 0
    m_s = sp.m if sp is not None else 0

    def take(tree, j):
        return jax.tree.map(lambda x: x[j], tree)

    def masked(x, ok):
        return jnp.where(ok.reshape(ok.shape + (1,) * (x.ndim - ok.ndim)), x, jnp.nan)

    out0, ys0 = member_out(t0, Y0)
    live0, status0 = _start_status(Y0, margin_of(out0["l_p"]))
    acc0 = {}
    if mp is not None:
        acc0 = mset.init(B)
        if mp.start:
            acc0 = mset.update_batch(acc0, t0, settle, out0, ys0, params, live0, pax)

    def body(carry, xs):
        Y, K1, live, status, t_end, acc, err = carry
        k, mx, sx = xs
        tn = t0 + (k + 1) * h
        # the metric and the save points of this step, in one table of fractions
        theta = [x[0] for x in (mx, sx) if x is not None]
        s = rk_step(solver, f, t0 + k * h, h, Y, K1,
                    jnp.concatenate(theta) if theta else None)  # fmt: skip
        legs_n = legs_of(s.y1)
        err = _error_update(err, s.y_error, legs_n, legs_of(s.y1 - s.y_error), live)
        # the whole step is kept or dropped
        ok, status, t_end = _judge(live, status, t_end, tn, s.y1, margin_of(legs_n))
        if m_m:
            _, tau, mask = mx
            outs, ys = jax.vmap(member_out)(tau, s.y_theta[:m_m])
            for j in range(m_m):
                acc = mset.update_batch(acc, tau[j], settle, take(outs, j), take(ys, j), params,
                                        ok & mask[j], pax)  # fmt: skip
        rec = None
        if m_s:
            _, tau, mask = sx
            outs, _ = jax.vmap(member_out)(tau, s.y_theta[m_m:])
            rec = {ch: masked(outs[ch], mask[:, None] & ok[None, :]) for ch in channels}
        Y = jnp.where(ok[:, None], s.y1, Y)
        K1 = jnp.where(ok[:, None], s.f1, K1)
        return (Y, K1, ok, status, t_end, acc, err), rec

    def table(p):
        if p is None or not p.m:
            return None
        return tuple(jnp.asarray(x) for x in (p.theta, p.tau, p.mask))

    carry0 = (Y0, f(t0, Y0), live0, status0, jnp.full((B,), t0), acc0, _error_init(B))
    step = body
    if live_steps is not None:  # the padded steps: a real branch, no vector field there
        def skip(carry, xs):
            return carry, {ch: jnp.full((m_s,) + out0[ch].shape, jnp.nan) for ch in channels} \
                if m_s else None  # fmt: skip

        def step(carry, xs):
            return jax.lax.cond(xs[0] < live_steps, body, skip, carry, xs)

    fn = jax.checkpoint(step) if checkpoint_steps else step
    xs = (jnp.arange(n), table(mp), table(sp))
    carry, recs = jax.lax.scan(fn, carry0, xs)
    Y, _, _, status, t_end, acc, err = carry
    chans, ts = {}, jnp.zeros((0,))
    if sp is not None:
        ts = jnp.asarray(np.asarray(save_times, dtype=np.float64)) if sp is not save_times \
            else jnp.concatenate([jnp.full((int(sp.start),), t0, jnp.float64),  # laid out
                                  jnp.asarray(sp.tau).reshape(-1)[jnp.asarray(sp.slots)]])
        for ch in channels:
            parts = [masked(out0[ch], live0)[:, None]] if sp.start else []
            if sp.m:
                r = recs[ch].reshape((n * sp.m,) + recs[ch].shape[2:])[sp.slots]  # (T', B, 6)
                parts.append(jnp.swapaxes(r, 0, 1))
            chans[ch] = jnp.concatenate(parts, axis=1)
    return FixedStepResult(
        t=ts,
        channels=chans,
        state=None,
        metrics=mset.finish_batch(acc) if mp is not None else {},
        error=err,
        y_end=State.from_flat(Y * scale),
        status=status,
        t_end=t_end,
        n_steps=n,
    )

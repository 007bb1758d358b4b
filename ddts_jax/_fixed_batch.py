"""`fixed_step_batch`: a lean fixed-step integrator for batches of facilities.

`simulate_batch` (diffrax, one shared adaptive step) spends ~40 % of a member-step outside the
vector field: step control, output interpolation, saving, masking (benchmarks/README.md).
For throughput work at a *known* accuracy a fixed step does without all of that: the step is a
`lax.scan` over n = (t1 - t0) / dt steps of B members at once ((B, 90) arrays, one vmapped
vector field per stage), outputs are taken at step ends (every `save_every` steps) and the
sweep metrics can be accumulated on the fly instead of saving a time history.

Methods (`method=`):

- ``"rk4"``: the classical Runge-Kutta scheme (4 evaluations per step).  Stable to about
  dt = 4.6 ms on the reference facility (fastest closed-loop poles |lambda| ~ 601 1/s).
- ``"tsit5"``: the 5th-order solution of diffrax's `Tsit5` tableau (6 evaluations per step;
  no error estimate is formed).  Stable to about 5 ms.
- ``"etdrk4"``: Cox & Matthews' exponential time-differencing RK4 (4 evaluations per step).
  The fastest closed-loop poles belong to the *linear, constant-coefficient* servo elements
  (position-feedback filter x_s/xdot_s: -421 +- 428j; pressure feedback a0/a1: -558;
  servo valve Q0/Qdot0: -357 +- 329j).  Their 2x2 diagonal blocks L of the Jacobian (taken
  per member at the initial state) are integrated exactly (matrix phi-functions of h L,
  computed once per solve), the rest N(y) = f(y) - L y explicitly; for every other state the
  scheme is exactly classical RK4.  The step limit then moves to the lightly damped bending
  modes (|lambda| ~ 300 1/s on the imaginary axis: RK4's limit 2.83 / 300 ~ 9 ms).
  Optionally (`etd_bending=True`) the bending blocks (q_e, qdot_e per leg and axis) join L as
  well (frozen at y0: their stiffness depends weakly on the leg length, the difference stays
  in N).

Failures: a member whose state turns non-finite or leaves the stroke [l_0, l_0 + l_pm] is
frozen at its last good step end (status 2 or 3, `t_end` that step's time, to within dt); the
others go on.  Everything is differentiable (`jax.grad` through the scan with each step
rematerialised; `jax.jacfwd`).  L and the phi-functions are held constant under
differentiation (`stop_gradient`): they only choose the splitting, and the scheme is
consistent for any L.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._channels import CHANNELS as CHANNELS
from ._channels import leg_lengths, output_channels, stroke_bounds, stroke_margins
from ._commands import AbstractCommand
from ._equilibrium import initial_state
from ._metrics import Metric, MetricSet
from ._params import Params
from ._state import LAYOUT, N_STATES, State
from ._status import Status
from ._step_table import STEP_TABLE as STEP_TABLE
from ._step_table import step_for_accuracy as step_for_accuracy
from ._vector_field import vector_field

STATUS_OK, STATUS_STROKE, STATUS_NONFINITE = Status.OK, Status.STROKE, Status.NONFINITE

METHODS = ("rk4", "tsit5", "etdrk4")


def _offsets() -> dict[str, int]:
    out, i = {}, 0
    for name, width, _ in LAYOUT:
        out[name] = i
        i += width
    return out


_OFF = _offsets()
#: the servo chain of each leg: a linear, constant-coefficient system (position filter,
#: pressure feedback, lead-lag, valve) driven by l_p, p1 - p2 and the command.
SERVO_GROUPS = ("x_s", "xdot_s", "a0", "a1", "e", "Q0", "Qdot0")
#: only the fastest elements (2x2 blocks); leaves e explicit (measured less accurate: e's
#: rate contains the rates of x_s, xdot_s and a1, so splitting them off breaks RK4's exact
#: treatment of that linear combination)
FAST_GROUPS = ("x_s", "xdot_s", "a0", "a1", "Q0", "Qdot0")


class _LegBlocks:
    """The linear part L: per member and leg a k x k matrix over `groups` (each a 6-wide
    field of the flat state, one entry per leg), zero elsewhere.  `apply` maps (B, 90) ->
    (B, 90) with a matrix per member and leg on the grouped fields and a scalar times the
    identity on the others, written as slices and concatenations (no gather or scatter)."""

    def __init__(self, groups):
        self.groups = tuple(groups)
        self.offs = [_OFF[g] for g in self.groups]
        for g in self.groups:
            if dict((n, w) for n, w, _ in LAYOUT)[g] != 6:
                raise ValueError(f"group {g!r} is not a 6-wide per-leg field")
        covered = set()
        for o in self.offs:
            covered |= set(range(o, o + 6))
        rest = [i for i in range(N_STATES) if i not in covered]
        runs, lo = [], rest[0]
        for x, y in zip(rest[:-1], rest[1:], strict=True):
            if y != x + 1:
                runs.append((lo, x + 1))
                lo = y
        runs.append((lo, rest[-1] + 1))
        pieces = [("r", lo, hi) for lo, hi in runs] + [
            ("g", o, o + 6, j) for j, o in enumerate(self.offs)]  # fmt: skip
        self.pieces = sorted(pieces, key=lambda p: p[1])
        self.index = np.concatenate([np.arange(o, o + 6) for o in self.offs])  # (6k,)

    def fields(self, Y):
        return [Y[:, o : o + 6] for o in self.offs]

    def apply(self, terms):
        """sum over (phi, V) of phi V; phi.m (B, 6, k, k), phi.s a float."""
        k = len(self.groups)
        out = [None] * k
        for phi, V in terms:
            v = self.fields(V)
            for i in range(k):
                acc = None
                for j in range(k):
                    term = phi.m[:, :, i, j] * v[j]
                    acc = term if acc is None else acc + term
                out[i] = acc if out[i] is None else out[i] + acc
        parts = []
        for p in self.pieces:
            if p[0] == "g":
                parts.append(out[p[3]])
            else:
                lo, hi = p[1], p[2]
                nz = [(phi.s, V) for phi, V in terms if phi.s != 0.0]
                parts.append(sum(s_ * V[:, lo:hi] for s_, V in nz) if nz
                             else jnp.zeros_like(terms[0][1][:, lo:hi]))  # fmt: skip
        return jnp.concatenate(parts, axis=-1)


class _Phi(NamedTuple):
    """Per member and leg k x k matrices (B, 6, k, k) of one phi-function, and its scalar
    value on the other components (phi_k(0) = 1/k!)."""

    m: jax.Array
    s: float


def _phi_functions(Lb, h):
    """[phi_0, phi_1, phi_2, phi_3](h L) for blocks Lb (..., k, k): the top block row of the
    exponential of the augmented matrix [[hL, I, 0, 0], [0, 0, I, 0], [0, 0, 0, I], 0]."""
    k = Lb.shape[-1]
    lead = Lb.shape[:-2]
    Z = jnp.zeros(lead + (4 * k, 4 * k), Lb.dtype)
    Z = Z.at[..., 0:k, 0:k].set(h * Lb)
    eye = jnp.eye(k, dtype=Lb.dtype)
    for r in range(3):
        Z = Z.at[..., r * k : (r + 1) * k, (r + 1) * k : (r + 2) * k].set(eye)
    flat = Z.reshape((-1, 4 * k, 4 * k))
    E = jax.vmap(jax.scipy.linalg.expm)(flat).reshape(Z.shape)
    fact = (1.0, 1.0, 0.5, 1.0 / 6.0)
    return [_Phi(E[..., 0:k, j * k : (j + 1) * k], fact[j]) for j in range(4)]


def _tableau(method: str):
    if method == "rk4":
        a = [[], [0.5], [0.0, 0.5], [0.0, 0.0, 1.0]]
        return a, [1 / 6, 1 / 3, 1 / 3, 1 / 6], [0.0, 0.5, 0.5, 1.0]
    if method == "tsit5":
        tab = diffrax.Tsit5.tableau
        a = [[]] + [list(map(float, row)) for row in tab.a_lower]
        b = list(map(float, tab.b_sol))
        c = [0.0] + list(map(float, tab.c))
        n = len(b)  # drop the FSAL stage (weight 0) when only the solution is needed
        while n > 1 and b[n - 1] == 0.0:
            n -= 1
        return a[:n], b[:n], c[:n]
    raise ValueError(f"unknown method {method!r}")


class FixedStepResult(eqx.Module):
    """What `fixed_step_batch` returns (leading batch axis B on every per-member field).

    `t` (T,): the saved times (every `save_every` steps, t0 included); `state`: the `State`
    at those times (B, T, ...), or None when `save_state=False`; `l_p`, `l_c`, `pose`,
    `cmd_pose`, `dp` (B, T, 6) where asked for (`channels`); `metrics` a dict of (B,) streaming
    metrics (`metrics`, `_metrics.MetricSet`); `error` a dict of (B,) error
    estimates from Tsit5's embedded pair (`ERROR_NAMES`; with `metric_times` / `save_times`,
    otherwise empty); `y_end` the final `State`; `status` 0 ok / 2 non-finite / 3 stroke;
    `t_end` the last good time; `n_steps` the steps taken."""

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
    linear_groups: tuple[str, ...] = SERVO_GROUPS,
    checkpoint_steps: bool = True,
    unroll_stages: bool = False,
    metric_times=None,
    save_times=None,
) -> FixedStepResult:
    """Integrate B facilities from `t0` to `t1` with n = ceil((t1 - t0) / dt) equal steps.

    - `params`: a batch (every numeric leaf with leading axis B), as for `simulate_batch`.
    - `command`: shared, or batched with `batched_command=True`.
    - `dt`: the largest step, s: n = ceil((t1 - t0) / dt) equal steps, rounded up to a
      multiple of `save_every`.  Choose it for the
      accuracy wanted: `step_for_accuracy` or the measured table in
      benchmarks/matched_accuracy.json.
    - `method`: ``"tsit5"`` (default: the fastest at matched accuracy,
      benchmarks/matched_accuracy.json), ``"rk4"`` or ``"etdrk4"`` (module docs).
    - `save_every`: outputs every `save_every` steps (t0 included), None: none.  `channels`:
      which of `CHANNELS` (``pose, cmd_pose, l_p, ldot_p, l_c, p1, p2, dp``) to save;
      `save_state`: also the full State.
    - `metrics`: accumulate streaming metrics (`_metrics.Metric`) at every step end, so no
      time history is needed: True the sweep's built-in ones (`BUILTIN_METRICS`), a mapping
      {name: Metric} those and these, or a `MetricSet`; `settle` is the samples' settle
      time (the leg and pose errors count t >= settle).
    - `metric_times` (with `metrics=True`), `save_times` (with `save_every=None`): increasing
      times in [t0, t1] (host numbers, e.g. `sample_times(t0, t1, rate)`) at which to take
      the metrics and to save `channels` instead of at step ends: the state there is Tsit5's
      dense output (the interpolant diffrax uses for `SaveAt(ts=...)`, from the step's
      stages and the FSAL derivative at its end, so no extra vector field per step), and
      `t` is `save_times`.  Method ``"tsit5"`` only.  The metrics are then those of a
      `Solution` sampled at `metric_times` (the sweep's metrics at its `rate`).  This path
      also forms Tsit5's embedded error estimate of every step (`FixedStepResult.error`,
      `ERROR_NAMES`): whether the step serves each member (the sweep's `--accuracy` check).
    - `unroll_stages`: write the stages of rk4/tsit5 out (one vector field per stage in the
      compiled code) instead of a loop over stages (one field: a shorter compile).
    - `checkpoint_steps`: rematerialise each step under reverse-mode differentiation (only
      the (B, 90) state per step is stored).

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
    cax = 0 if batched_command else None
    if y0 is None:
        y0 = jax.vmap(initial_state, in_axes=(0, cax, None))(params, command, t0)
    B = y0.p1.shape[0]
    scale = State.typical_scale().to_flat()
    h = (float(t1) - float(t0)) / n  # dt, or slightly less so that n steps end at t1

    def member_f(t, yh, p, c):
        return vector_field(t, State.from_flat(yh * scale), (p, c)).to_flat() / scale

    def f(t, Y):
        return jax.vmap(member_f, in_axes=(None, 0, 0, cax))(t, Y, params, command)

    bad = [ch for ch in channels if ch not in CHANNELS]
    if bad:
        raise ValueError(f"unknown channels {bad}: use some of {', '.join(CHANNELS)}")
    names = tuple(dict.fromkeys(("l_p",) + tuple(channels) + (mset.channels if mset else ())))

    def member_out(t, Y):
        ys = State.from_flat(Y * scale)
        return jax.vmap(lambda p, cc, y: output_channels(p, cc, t, y, names),
                        in_axes=(0, cax, 0))(params, command, ys), ys  # fmt: skip

    Y0 = y0.to_flat() / scale

    if method == "etdrk4":
        ops = _LegBlocks(linear_groups)
        kk = len(ops.groups)
        idx = ops.index

        def member_blocks(yh, p, c):
            # the Jacobian's columns of the grouped components only (6k JVPs, once per solve)
            def g(u):
                return member_f(t0, yh.at[idx].set(u), p, c)

            Jc = jax.jacfwd(g)(yh[idx])[idx]  # (6k, 6k), ordered (group, leg)
            Jc = Jc.reshape(kk, 6, kk, 6)
            legs = np.arange(6)
            return jnp.transpose(Jc[:, legs, :, legs], (0, 1, 2))  # (6, k, k)

        Lb = jax.lax.stop_gradient(
            jax.vmap(member_blocks, in_axes=(0, 0, cax))(jax.lax.stop_gradient(Y0), params,
                                                        command))  # fmt: skip
        phis_h = [_Phi(jax.lax.stop_gradient(q.m), q.s) for q in _phi_functions(Lb, h)]
        phis_2 = [_Phi(jax.lax.stop_gradient(q.m), q.s) for q in _phi_functions(Lb, h / 2)]

        def apply(M, Y):
            return ops.apply(M if isinstance(M, list) else [(M, Y)])

        L_op = _Phi(Lb, 0.0)

        def N(t, Y):
            return f(t, Y) - apply(L_op, Y)

        def comb(phis, coeffs):
            m = sum(c * p.m for c, p in zip(coeffs, phis, strict=True))
            s = sum(c * p.s for c, p in zip(coeffs, phis, strict=True))
            return _Phi(m, s)

        E2, P1_2 = phis_2[0], _Phi(0.5 * h * phis_2[1].m, 0.5 * h * phis_2[1].s)
        E1 = phis_h[0]
        W_u = comb(phis_h[1:], (h, -3 * h, 4 * h))
        W_ab = comb(phis_h[1:], (0.0, 2 * h, -4 * h))
        W_c = comb(phis_h[1:], (0.0, -h, 4 * h))

        def step(t, Y):
            Nu = N(t, Y)
            A = apply([(E2, Y), (P1_2, Nu)], None)
            Na = N(t + h / 2, A)
            Bs = apply([(E2, Y), (P1_2, Na)], None)
            Nb = N(t + h / 2, Bs)
            C = apply([(E2, A), (P1_2, 2.0 * Nb - Nu)], None)
            Nc = N(t + h, C)
            return apply([(E1, Y), (W_u, Nu), (W_ab, Na + Nb), (W_c, Nc)], None)

    else:
        a, b, c = _tableau(method)
        S = len(b)
        sub_only = all(all(x == 0.0 for x in row[:-1]) for row in a[1:])

        if unroll_stages:

            def step(t, Y):
                ks = []
                for i in range(S):
                    Z = Y
                    for j, aij in enumerate(a[i]):
                        if aij != 0.0:
                            Z = Z + (h * aij) * ks[j]
                    ks.append(f(t + c[i] * h, Z))
                return Y + h * sum(bi * k for bi, k in zip(b, ks, strict=True) if bi != 0.0)

        elif sub_only:  # RK4: stage i uses stage i - 1 only; one field in the loop body
            a_sub = jnp.asarray([0.0] + [row[-1] for row in a[1:]])
            b_ = jnp.asarray(b)
            c_ = jnp.asarray(c)

            def step(t, Y):
                def stage(i, carry):
                    acc, k_prev = carry
                    k = f(t + c_[i] * h, Y + (h * a_sub[i]) * k_prev)
                    return acc + b_[i] * k, k

                acc, _ = jax.lax.fori_loop(0, S, stage, (jnp.zeros_like(Y), jnp.zeros_like(Y)))
                return Y + h * acc

        else:  # dense tableau (Tsit5): the stages in a (S, B, 90) buffer, one field in the body
            A = np.zeros((S, S))
            for i, row in enumerate(a):
                A[i, : len(row)] = row
            A_, b_, c_ = jnp.asarray(A), jnp.asarray(b), jnp.asarray(c)

            def step(t, Y):
                def stage(i, ks):
                    Z = Y + h * jnp.tensordot(A_[i], ks, axes=1)
                    return ks.at[i].set(f(t + c_[i] * h, Z))

                ks = jax.lax.fori_loop(0, S, stage, jnp.zeros((S,) + Y.shape, Y.dtype))
                return Y + h * jnp.tensordot(b_, ks, axes=1)

    def member_legs(p, y):
        return leg_lengths(p, y)

    def legs_from_state(ys):
        return jax.vmap(member_legs)(params, ys)

    def legs_of(Y):  # (B, 90) scaled -> (B, 6) leg lengths, m
        return legs_from_state(State.from_flat(Y * scale))

    def margin_of(ys, out):
        l_p = out["l_p"] if out is not None else legs_from_state(ys)
        return jax.vmap(_min_stroke_margin)(params, l_p)

    if metric_times is not None or save_times is not None:
        if method != "tsit5":
            raise ValueError(f"metric_times and save_times need method='tsit5' (its dense "
                             f"output), got {method!r}")  # fmt: skip
        if save_times is not None and save_every is not None:
            raise ValueError("save_times replaces save_every: pass save_every=None")
        if metrics != (metric_times is not None):
            raise ValueError("metric_times goes with metrics=True (and metrics=True with "
                             "save_times needs metric_times)")  # fmt: skip
        if save_state:
            raise ValueError("save_state is not available with save_times")
        return _dense_solve(
            f=f, member_out=member_out, margin_of=margin_of, legs_of=legs_of, params=params,
            Y0=Y0, scale=scale, t0=float(t0), h=h, n=n, B=B, settle=settle,
            channels=tuple(channels), metric_times=metric_times, save_times=save_times,
            checkpoint_steps=checkpoint_steps, mset=mset,
        )  # fmt: skip

    save = save_every is not None
    want_out = save or metrics

    def observe(t, Y):
        return member_out(t, Y) if want_out else (None, State.from_flat(Y * scale))

    out0, ys0 = observe(t0, Y0)
    live0 = jnp.all(jnp.isfinite(Y0), axis=-1) & (margin_of(ys0, out0) > 0.0)
    stroke0 = ~(margin_of(ys0, out0) > 0.0)

    def pick(out, ys):
        d = {k: out[k] for k in channels} if save else {}
        if save and save_state:
            d["state"] = ys
        return d

    acc0 = mset.update_batch(mset.init(B), t0, settle, out0, ys0, params, live0) if metrics \
        else {}  # fmt: skip

    def advance(carry, k, record):
        Y, live, status, t_end, acc = carry
        Yn = step(t0 + k * h, Y)
        tn = t0 + (k + 1) * h
        if record or metrics:
            out, ys = member_out(tn, Yn)
        else:
            out, ys = None, State.from_flat(Yn * scale)
        finite = jnp.all(jnp.isfinite(Yn), axis=-1)
        inside = margin_of(ys, out) > 0.0
        ok = live & finite & inside
        newly = live & ~ok
        status = jnp.where(newly, jnp.where(finite, STATUS_STROKE, STATUS_NONFINITE), status)
        t_end = jnp.where(ok, tn, t_end)
        Yn = jnp.where(ok[:, None], Yn, Y)
        if metrics:
            acc = mset.update_batch(acc, tn, settle, out, ys, params, ok)
        rec = None
        if record:
            rec = jax.tree.map(lambda x: jnp.where(
                ok.reshape((B,) + (1,) * (x.ndim - 1)), x, jnp.nan), pick(out, ys))  # fmt: skip
        return (Yn, ok, status, t_end, acc), rec

    status0 = jnp.where(live0, STATUS_OK,
                        jnp.where(stroke0, STATUS_STROKE, STATUS_NONFINITE))  # fmt: skip
    carry0 = (Y0, live0, status0.astype(jnp.int32), jnp.full((B,), t0), acc0)
    inner = save_every if save else 1

    def outer_body(carry, kk):
        if inner > 1:
            carry, _ = jax.lax.scan(lambda cr, j: (advance(cr, kk * inner + j, False)[0], None),
                                    carry, jnp.arange(inner - 1))  # fmt: skip
        return advance(carry, kk * inner + inner - 1, save)

    fn = jax.checkpoint(outer_body) if checkpoint_steps else outer_body
    carry, recs = jax.lax.scan(fn, carry0, jnp.arange(n // inner))
    ts = t0 + h * inner * np.arange(n // inner + 1)
    Y, live, status, t_end, acc = carry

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
        error={},
        y_end=State.from_flat(Y * scale),
        status=status,
        t_end=t_end,
        n_steps=n,
    )


# --- dense output (Tsit5's interpolant): metrics and saved channels at given times ---------


def _tsit5_dense_weights(theta):
    """(m, 7) weights b_i(theta) of Tsit5's interpolant, y(t_k + theta h) = y_k + h sum_i
    b_i(theta) k_i over the seven stage derivatives (the 7th: f at the step end, FSAL);
    the polynomials of diffrax's `_Tsit5Interpolation` (b_i(1) are the solution weights)."""
    t = theta
    b1 = -1.0530884977290216 * t * (t - 1.3299890189751412) * (
        t**2 - 1.4364028541716351 * t + 0.7139816917074209)  # fmt: skip
    b2 = 0.1017 * t**2 * (t**2 - 2.1966568338249754 * t + 1.2949852507374631)
    b3 = 2.490627285651252793 * t**2 * (t**2 - 2.38535645472061657 * t + 1.57803468208092486)
    b4 = -16.54810288924490272 * (t - 1.21712927295533244) * (t - 0.61620406037800089) * t**2
    b5 = 47.37952196281928122 * (t - 1.203071208372362603) * (t - 0.658047292653547382) * t**2
    b6 = -34.87065786149660974 * (t - 1.2) * (t - 0.666666666666666667) * t**2
    b7 = 2.5 * (t - 1) * (t - 0.6) * t**2
    return jnp.stack([b1, b2, b3, b4, b5, b6, b7], axis=-1)


class _Points(NamedTuple):
    """Output times laid out per step: `start` (times[0] is t0: taken from the initial
    state), and (n, m) tables of theta in (0, 1], the time, a mask; `slots`: where each
    later time sits in the flattened (n * m) table, in time order."""

    start: bool
    theta: np.ndarray
    tau: np.ndarray
    mask: np.ndarray
    slots: np.ndarray

    @property
    def m(self) -> int:
        return self.theta.shape[1]


def _points(times, t0: float, h: float, n: int) -> _Points:
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    t1 = t0 + n * h
    tol = 1e-9 * h
    if len(times) == 0 or np.any(np.diff(times) <= 0) or not np.all(np.isfinite(times)):
        raise ValueError("output times must be finite, strictly increasing and not empty")
    if times[0] < t0 - tol or times[-1] > t1 + tol:
        raise ValueError(f"output times must lie in [t0, t1] = [{t0:g}, {t1:g}] s")
    start = bool(abs(times[0] - t0) <= tol)
    rest = times[1:] if start else times
    rel = (rest - t0) / h
    k = np.clip(np.ceil(rel - 1e-9).astype(np.int64) - 1, 0, n - 1)  # step (t_k, t_k+1]
    theta = np.clip(rel - k, 0.0, 1.0)
    m = int(np.bincount(k, minlength=n).max()) if len(rest) else 0
    pos = np.arange(len(rest)) - np.searchsorted(k, k)  # place within its step
    th = np.zeros((n, max(m, 1)))
    tau = t0 + h * np.arange(n, dtype=np.float64)[:, None] + th  # masked slots: t_k
    mask = np.zeros((n, max(m, 1)), bool)
    th[k, pos], tau[k, pos], mask[k, pos] = theta, rest, True
    return _Points(start, th[:, :m], tau[:, :m], mask[:, :m], k * m + pos)


#: the error estimates of `fixed_step_batch` with dense output (`FixedStepResult.error`),
#: from Tsit5's embedded pair (diffrax's `Tsit5.tableau.b_error`: the step's stages and the
#: FSAL derivative at its end, no extra vector field), one value per member, over the steps
#: it took (the step that failed included):
#: - ``leg_error``: sum over steps of the largest leg-length change, m, that the step's local
#:   error estimate makes (a global-error proxy: the local errors added without decay);
#: - ``max_local_leg_error``: the largest such change in one step, m;
#: - ``max_local_error``: the largest RMS norm of the local error estimate of the scaled
#:   state (`State.typical_scale` units, the RMS over the 90 components);
#: inf where the estimate is not finite.
ERROR_NAMES = ("leg_error", "max_local_leg_error", "max_local_error")


def _tsit5_error_weights() -> jax.Array:
    """(7,) weights of the local error estimate h sum_i b_error_i k_i over Tsit5's seven
    stage derivatives (the 7th: f at the step end, FSAL), from diffrax's tableau."""
    return jnp.asarray(np.asarray(diffrax.Tsit5.tableau.b_error, dtype=np.float64))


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


def _error_finish(acc):
    return dict(acc)


def _dense_solve(*, f, member_out, margin_of, legs_of, params, Y0, scale, t0, h, n, B, settle,
                 channels, metric_times, save_times,
                 checkpoint_steps, mset=None) -> FixedStepResult:  # fmt: skip
    """`fixed_step_batch` with Tsit5 and its dense output (see there)."""
    a, b, c = _tableau("tsit5")
    S = len(b)  # six stages; the seventh is f at the step end (FSAL: the next step's first)
    A = np.zeros((S, S))
    for i, row in enumerate(a):
        A[i, : len(row)] = row
    A_, b_, c_ = jnp.asarray(A), jnp.asarray(b), jnp.asarray(c)
    b_err = _tsit5_error_weights()
    mp = _points(metric_times, t0, h, n) if metric_times is not None else None
    sp = _points(save_times, t0, h, n) if save_times is not None else None
    # one trace of the batched vector field for its three uses (the start, the stage loop,
    # the step end): a nested jit is traced once per argument shapes (a shorter trace and
    # lowering; XLA inlines it, so the compiled code is the same)
    f_jit = jax.jit(f)

    def f(t, Y):
        return f_jit(jnp.asarray(t, jnp.float64), Y)  # (one argument type for every use)

    def step(t, tn, Y, K1):
        def stage(i, ks):
            Z = Y + h * jnp.tensordot(A_[i], ks, axes=1)
            return ks.at[i].set(f(t + c_[i] * h, Z))

        ks = jax.lax.fori_loop(1, S, stage, jnp.zeros((S,) + Y.shape, Y.dtype).at[0].set(K1))
        Yn = Y + h * jnp.tensordot(b_, ks, axes=1)
        return Yn, jnp.concatenate([ks, f(tn, Yn)[None]], axis=0)  # (7, B, 90)

    def at_points(Y, K, theta, tau):
        """Outputs at m times inside the step from Y with stage derivatives K."""
        w = _tsit5_dense_weights(theta)  # (m, 7)
        Yp = Y[None] + h * jnp.einsum("mi,ibn->mbn", w, K)
        return jax.vmap(member_out)(tau, Yp)  # dicts of (m, B, 6), states (m, B, ...)

    def take(tree, j):
        return jax.tree.map(lambda x: x[j], tree)

    def masked(x, ok):
        return jnp.where(ok.reshape(ok.shape + (1,) * (x.ndim - ok.ndim)), x, jnp.nan)

    out0, ys0 = member_out(t0, Y0)
    margin0 = margin_of(ys0, out0)
    live0 = jnp.all(jnp.isfinite(Y0), axis=-1) & (margin0 > 0.0)
    status0 = jnp.where(live0, STATUS_OK,
                        jnp.where(~(margin0 > 0.0), STATUS_STROKE, STATUS_NONFINITE))  # fmt: skip
    acc0 = {}
    if mp is not None:
        acc0 = mset.init(B)
        if mp.start:
            acc0 = mset.update_batch(acc0, t0, settle, out0, ys0, params, live0)
    K0 = f(t0, Y0)

    def body(carry, xs):
        Y, K1, live, status, t_end, acc, err = carry
        k, mx, sx = xs
        t, tn = t0 + k * h, t0 + (k + 1) * h
        Yn, K = step(t, tn, Y, K1)
        E = h * jnp.tensordot(b_err, K, axes=1)  # the local error estimate (scaled state)
        legs_n = legs_of(Yn)
        err = _error_update(err, E, legs_n, legs_of(Yn - E), live)
        finite = jnp.all(jnp.isfinite(Yn), axis=-1)
        inside = margin_of(None, {"l_p": legs_n}) > 0.0
        ok = live & finite & inside  # the whole step is kept or dropped
        newly = live & ~ok
        status = jnp.where(newly, jnp.where(finite, STATUS_STROKE, STATUS_NONFINITE), status)
        t_end = jnp.where(ok, tn, t_end)
        if mp is not None and mp.m:
            theta, tau, mask = mx
            outs, ys = at_points(Y, K, theta, tau)
            for j in range(mp.m):
                acc = mset.update_batch(acc, tau[j], settle, take(outs, j), take(ys, j), params,
                                        ok & mask[j])  # fmt: skip
        rec = None
        if sp is not None and sp.m:
            theta, tau, mask = sx
            outs, _ = at_points(Y, K, theta, tau)
            rec = {ch: masked(outs[ch], mask[:, None] & ok[None, :]) for ch in channels}
        Y = jnp.where(ok[:, None], Yn, Y)
        K1 = jnp.where(ok[:, None], K[-1], K1)
        return (Y, K1, ok, status, t_end, acc, err), rec

    def table(p):
        if p is None or not p.m:
            return None
        return tuple(jnp.asarray(x) for x in (p.theta, p.tau, p.mask))

    carry0 = (Y0, K0, live0, status0.astype(jnp.int32), jnp.full((B,), t0), acc0,
              _error_init(B))  # fmt: skip
    fn = jax.checkpoint(body) if checkpoint_steps else body
    xs = (jnp.arange(n), table(mp), table(sp))
    carry, recs = jax.lax.scan(fn, carry0, xs)
    Y, _, _, status, t_end, acc, err = carry
    chans, ts = {}, jnp.zeros((0,))
    if sp is not None:
        ts = jnp.asarray(np.asarray(save_times, dtype=np.float64))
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
        error=_error_finish(err),
        y_end=State.from_flat(Y * scale),
        status=status,
        t_end=t_end,
        n_steps=n,
    )

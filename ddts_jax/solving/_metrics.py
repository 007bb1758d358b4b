"""Streaming metrics: one definition of each, updated per saved sample.

A `Metric` is three functions of one member: `init()` -> carry, `update(carry, sample)` ->
carry (once per output sample, in time order), `finish(carry)` -> scalar.  The same
definition serves every path that produces samples:

- a `Solution` (`simulate`, `simulate_batch`: the adaptive and shared-step sweeps):
  `MetricSet.of_solution` folds `update` over its samples with `lax.scan`;
- the fixed-step loop (`fixed_step_batch(metrics=...)`: the sweep's `accuracy` mode):
  `MetricSet.update` once per dense-output sample (or step end), for the B members at once.

A `Sample` holds what a metric may read at one output time: `t`, the channels there
(`_channels.CHANNELS`, as attributes `s.l_p`, ...; a metric names those it reads in
`Metric.channels`, so the fixed-step loop computes only those), the `state`, `valid`
(False after a failure, or outside the sample table), the member's `params` and the
sweep's `settle` time (`s.after`: valid and t >= settle).  Invalid samples may hold NaN:
mask with `jnp.where` before any non-linear operation (so that gradients stay finite).

The built-in metrics (the sweep's columns, `BUILTIN_METRICS`, docs/sweep.md) are defined
here, once.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ..model._commands import POSE_NAMES
from ._channels import CHANNELS, stroke_bounds, stroke_margins

#: samples this close before `settle` count as after it (the sample grid's round-off)
SETTLE_SLACK = 1e-12


class Sample(NamedTuple):
    """One member at one output time (see module docs); channels as attributes."""

    t: Any
    valid: Any
    params: Any
    state: Any
    channels: Mapping[str, Any]
    settle: Any = 0.0

    @property
    def after(self):
        """Valid and at or after the settle time (the tracking-error window)."""
        return (self.t >= self.settle - SETTLE_SLACK) & self.valid

    def __getattr__(self, name):
        if name in CHANNELS:
            try:
                return self.channels[name]
            except KeyError:
                raise AttributeError(f"channel {name!r} was not computed: name it in the "
                                     "metric's `channels`") from None  # fmt: skip
        raise AttributeError(name)


class Metric:
    """A streaming metric of one member: `init()` -> carry (a pytree of arrays),
    `update(carry, sample: Sample)` -> carry, `finish(carry)` -> scalar (default: the
    carry itself).  `channels`: the channels `update` reads (default all of them).

    Build one from three functions, `Metric(init, update, finish, channels=...)`, or
    subclass it and define the methods.  Functions must be jax-traceable; for worker
    processes (spawned or Dask) they must be picklable (module-level)."""

    channels: tuple[str, ...] = CHANNELS

    def __init__(self, init: Callable[[], Any] | None = None,
                 update: Callable[[Any, Sample], Any] | None = None,
                 finish: Callable[[Any], Any] | None = None,
                 channels: tuple[str, ...] | None = None):  # fmt: skip
        self._fns = (init, update, finish)
        if channels is not None:
            self.channels = tuple(channels)
        bad = [c for c in self.channels if c not in CHANNELS]
        if bad:
            raise ValueError(f"Metric channels {bad}: use some of {', '.join(CHANNELS)}")

    def init(self):
        if self._fns[0] is None:
            raise NotImplementedError("Metric needs init (an argument or a method)")
        return self._fns[0]()

    def update(self, carry, sample: Sample):
        if self._fns[1] is None:
            raise NotImplementedError("Metric needs update (an argument or a method)")
        return self._fns[1](carry, sample)

    def finish(self, carry):
        return carry if self._fns[2] is None else self._fns[2](carry)

    def describe(self) -> str:
        """A stable text of what the metric is (part of a sweep's definition)."""
        def name(f):
            return f"{getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', repr(f))}"

        kind = f"{type(self).__module__}.{type(self).__qualname__}"
        fields = {k: v for k, v in vars(self).items() if k != "_fns"}
        parts = [name(f) for f in getattr(self, "_fns", ()) if f is not None]
        parts += [f"{k}={v!r}" for k, v in sorted(fields.items())]
        return f"{kind}({', '.join(parts)})"


def _f64(x):
    return jnp.asarray(x, dtype=jnp.float64)


def _running(value, start: float, combine, channels, finish=None) -> Metric:
    """A metric whose carry is one number: `combine(carry, value(sample))`."""
    return Metric(lambda: _f64(start), lambda c, s: combine(c, value(s)), finish,
                  channels=channels)  # fmt: skip


def _leg_error(s: Sample):
    return jnp.abs(s.l_p - s.l_c)


def _max_leg_error(s):
    return jnp.max(jnp.where(s.after, _leg_error(s), 0.0))


def _rms_init():
    return _f64(0.0), _f64(0.0)


def _rms_update(c, s):
    sq, n = c
    return (sq + jnp.sum(jnp.where(s.after, _leg_error(s), 0.0) ** 2),
            n + jnp.where(s.after, 6.0, 0.0))  # fmt: skip


def _rms_finish(c):
    sq, n = c
    return jnp.sqrt(sq / jnp.maximum(n, 6.0))


def _pose_error(j):
    return lambda s: jnp.where(s.after, jnp.abs(s.pose[j] - s.cmd_pose[j]), 0.0)


def _max_abs_dp(s):
    return jnp.where(s.valid, jnp.max(jnp.abs(s.dp)), 0.0)


def _min_margin(s):
    act = s.params.actuator
    margins = stroke_margins(s.l_p, *stroke_bounds(act.l_0, act.l_pm))
    return jnp.where(s.valid, jnp.min(margins), jnp.inf)


def _bending2(s):
    q = s.state.q_e  # (6, 2): the rod-seal deflections y_e, z_e per leg
    return jnp.where(s.valid, jnp.max(q[..., 0] ** 2 + q[..., 1] ** 2), 0.0)


def builtin_metrics() -> dict[str, Metric]:
    """The sweep's built-in metrics, in column order (docs/sweep.md, "Metrics")."""
    legs = ("l_p", "l_c")
    out = {
        "max_leg_error": _running(_max_leg_error, 0.0, jnp.maximum, legs),
        "rms_leg_error": Metric(_rms_init, _rms_update, _rms_finish, channels=legs),
    }
    for j, n in enumerate(POSE_NAMES):
        out[f"max_pose_error_{n}"] = _running(_pose_error(j), 0.0, jnp.maximum,
                                              ("pose", "cmd_pose"))  # fmt: skip
    out["max_abs_dp"] = _running(_max_abs_dp, 0.0, jnp.maximum, ("dp",))
    out["min_stroke_margin"] = _running(_min_margin, jnp.inf, jnp.minimum, ("l_p",))
    out["max_bending"] = _running(_bending2, 0.0, jnp.maximum, (), finish=jnp.sqrt)
    return out


#: the built-in metrics, in column order (float64 columns)
BUILTIN_METRICS: tuple[str, ...] = tuple(builtin_metrics())


class MetricSet:
    """Named streaming metrics evaluated together (the built-ins, then `extra`)."""

    def __init__(self, extra: Mapping[str, Metric] | None = None, *, builtins: bool = True):
        self.metrics = {**(builtin_metrics() if builtins else {}), **dict(extra or {})}
        for name, m in self.metrics.items():
            if not isinstance(m, Metric):
                raise TypeError(f"metric {name!r}: expected a Metric, got {type(m).__name__}")

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self.metrics)

    @property
    def channels(self) -> tuple[str, ...]:
        """The channels the metrics read, in `CHANNELS` order."""
        need = {c for m in self.metrics.values() for c in m.channels}
        return tuple(c for c in CHANNELS if c in need)

    def init(self, batch: int | None = None) -> dict:
        """The carries (with a leading axis `batch` when given)."""
        carry = {k: jax.tree.map(_f64, m.init()) for k, m in self.metrics.items()}
        if batch is None:
            return carry
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), carry)

    def update(self, carry: dict, sample: Sample) -> dict:
        """One sample of one member."""
        return {k: m.update(carry[k], sample) for k, m in self.metrics.items()}

    def finish(self, carry: dict) -> dict:
        """{name: scalar} of one member's carries."""
        return {k: _f64(m.finish(carry[k])).reshape(()) for k, m in self.metrics.items()}

    def update_batch(self, carry, t, settle, channels, state, params, valid, param_axes=0):
        """One sample time `t` of B members (the fixed-step loop): `channels`, `state`,
        `params`, `valid` with a leading axis B, `t` and `settle` shared; `param_axes`: the
        batch axes of `params`' leaves (`fixed_step_batch(param_axes=...)`: None for a
        leaf shared by every member)."""
        def one(c, ch, y, p, v):
            return self.update(c, Sample(t, v, p, y, ch, settle))

        return jax.vmap(one, in_axes=(0, 0, 0, param_axes, 0))(carry, channels, state, params,
                                                                valid)  # fmt: skip

    def finish_batch(self, carry) -> dict:
        return jax.vmap(self.finish)(carry)

    def of_solution(self, params, sol, settle=0.0) -> dict:
        """The metrics of one unbatched `Solution` (its samples in time order, `lax.scan`)."""
        names = self.channels
        xs = (sol.t, sol.valid, sol.state, {c: getattr(sol, c) for c in names})

        def body(carry, x):
            t, v, y, ch = x
            return self.update(carry, Sample(t, v, params, y, ch, settle)), None

        # unrolled by 4: the loop's per-iteration overhead, not the metrics, set its cost
        # (benchmarks/metrics_fold.json)
        carry, _ = jax.lax.scan(body, self.init(), xs, unroll=4)
        return self.finish(carry)

"""What a sweep is: varied keys with distributions, the sample table, the definition hash.

Host side only (numpy, scipy).  The whole (N, d) sample table is a pure function of the
sweep definition (distributions, `n`, sampler, seed), generated at once, so sample i is the
same whatever the chunking, the engine or the resume history.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import warnings
from collections.abc import Callable, Mapping
from typing import Any

import jax
import numpy as np

from .._errors import InputError
from ..model._commands import AbstractCommand
from ..model._params import Params, get_value, params_to_dict
from ..model._schema import split_key
from ..solving._channels import CHANNELS
from ..solving._metrics import BUILTIN_METRICS as BUILTIN_METRICS
from ..solving._metrics import Metric

SAMPLERS = ("random", "lhs", "sobol")
KINDS = ("uniform", "normal", "lognormal", "truncnormal", "grid")

# the built-in metrics, in column order (float64 columns; `n_steps` is int64), are
# `_metrics.BUILTIN_METRICS` (defined there, once, as streaming metrics)
#: metrics that are smooth functions of the parameters (`--gradients` differentiates them).
SMOOTH_METRICS: tuple[str, ...] = ("rms_leg_error",)
#: channels a time history may hold (six columns each).
HISTORY_CHANNELS: tuple[str, ...] = CHANNELS

DEFAULT_SETTLE = 1.0  # s
DEFAULT_RATE = 1000.0  # Hz, the sampling of the metrics
DEFAULT_CHUNK = 32
DEFAULT_RTOL = 1e-6
#: samples per chunk with `accuracy` (fixed steps): the lean loop's cost per member falls
#: with the batch size (benchmarks/sweep_results.json, "vs_engine")
DEFAULT_ACCURACY_CHUNK = 128
#: the integrator of the fixed-step mode (`accuracy`): its step table and dense output
FIXED_METHOD = "tsit5"
#: samples per call of the adaptive solver that redoes the fixed-step samples it does not
#: serve (at most the sweep's chunk; `_chunk.py`)
FALLBACK_CHUNK = 8


class SweepError(InputError):
    """A bad sweep definition, or one that does not match an existing output."""


@dataclasses.dataclass(frozen=True)
class Distribution:
    """One varied key's distribution: `kind` in `KINDS` and its numbers `args`.

    `uniform (LO, HI)`, `normal (MEAN, SD)`, `lognormal (MEDIAN, SIGMA)` (SIGMA of the natural
    log), `truncnormal (MEAN, SD, LO, HI)`, `grid (V1, V2, ...)`.
    """

    kind: str
    args: tuple[float, ...]

    @property
    def is_grid(self) -> bool:
        return self.kind == "grid"

    def text(self) -> str:
        return ":".join([self.kind, ",".join(map(repr, self.args))] if self.is_grid
                        else [self.kind, *map(repr, self.args)])  # fmt: skip

    def ppf(self, u: np.ndarray) -> np.ndarray:
        """Map uniform numbers in [0, 1) to this distribution (inverse CDF).

        The normal and lognormal use `scipy.special.ndtri`, the function behind
        `scipy.stats.norm.ppf`, in the same arithmetic (the same numbers, bit for bit), so
        that building the sample table does not import scipy.stats (a heavy import, which
        would run while a sweep's workers start)."""
        from scipy.special import ndtri

        # keep u inside (0, 1): ppf(0) is -inf for the unbounded distributions
        u = np.clip(u, np.finfo(np.float64).tiny, 1.0 - np.finfo(np.float64).epsneg)
        a = self.args
        if self.kind == "uniform":
            return a[0] + u * (a[1] - a[0])
        if self.kind == "normal":
            return ndtri(u) * a[1] + a[0]  # stats.norm.ppf(u, loc=a[0], scale=a[1])
        if self.kind == "lognormal":
            return a[0] * np.exp(a[1] * ndtri(u))
        if self.kind == "truncnormal":
            from scipy import stats

            mean, sd, lo, hi = a
            return stats.truncnorm.ppf(u, (lo - mean) / sd, (hi - mean) / sd, loc=mean, scale=sd)
        raise ValueError(f"{self.kind} has no inverse CDF")


def parse_distribution(text: str, key: str = "") -> Distribution:
    """Parse `uniform:LO:HI`, `normal:MEAN:SD`, `lognormal:MEDIAN:SIGMA`,
    `truncnormal:MEAN:SD:LO:HI` or `grid:V1,V2,...`; raise `SweepError` naming the problem."""
    where = f"--vary {key}={text}" if key else f"distribution {text!r}"
    kind, _, rest = text.strip().partition(":")
    kind = kind.strip().lower()
    if kind not in KINDS:
        raise SweepError(f"{where}: unknown distribution {kind!r} (use one of {', '.join(KINDS)})")
    parts = rest.split(",") if kind == "grid" else rest.split(":")
    try:
        args = tuple(float(p) for p in parts)
    except ValueError:
        raise SweepError(f"{where}: expected numbers after '{kind}:', got {rest!r}") from None
    if not all(math.isfinite(x) for x in args):
        raise SweepError(f"{where}: values must be finite")
    need = {"uniform": 2, "normal": 2, "lognormal": 2, "truncnormal": 4}
    if kind in need and len(args) != need[kind]:
        form = {"uniform": "uniform:LO:HI", "normal": "normal:MEAN:SD",
                "lognormal": "lognormal:MEDIAN:SIGMA",
                "truncnormal": "truncnormal:MEAN:SD:LO:HI"}[kind]  # fmt: skip
        raise SweepError(f"{where}: expected {form} ({need[kind]} numbers), got {len(args)}")
    if kind == "uniform" and not args[0] < args[1]:
        raise SweepError(f"{where}: LO must be smaller than HI")
    if kind in ("normal", "truncnormal") and not args[1] > 0:
        raise SweepError(f"{where}: SD must be positive")
    if kind == "lognormal" and not (args[0] > 0 and args[1] > 0):
        raise SweepError(f"{where}: MEDIAN and SIGMA must be positive")
    if kind == "truncnormal" and not args[2] < args[3]:
        raise SweepError(f"{where}: LO must be smaller than HI")
    return Distribution(kind, args)


def _as_distribution(key: str, dist: Distribution | str) -> Distribution:
    return dist if isinstance(dist, Distribution) else parse_distribution(str(dist), key)


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A Monte-Carlo sweep definition.

    **Arguments:**
    - `params`, `command`, `t1`: base facility, command and horizon (s).
    - `vary`: `{dotted key: distribution}`, a `Distribution` or its text (`"uniform:LO:HI"`).
    - `n`: draws from the non-grid distributions (default 1 when every key is a grid); every
      grid point (product of the grids) is combined with every draw: N = n x grid size.
      Sample i is draw `i // G` with grid point `i % G`.
    - `sampler`: `"random"` (numpy PCG64), `"lhs"` or `"sobol"` (scipy.stats.qmc, scrambled);
      `seed`.
    - `settle`: the tracking-error metrics ignore t < settle (s).  `rate`: sample rate of
      the metrics (Hz).
    - `chunk`: samples per vmapped batch (the last batch is padded, so one compile serves
      all); default 32, with `accuracy` 128.
    - `shared_step`: solve each chunk with `simulate_batch` (one step size shared by the
      chunk's samples; higher throughput, measured in benchmarks/sweep_results.json, rows
      with `shared_step` true and false) instead of `jax.vmap(simulate)`.  A
      sample's values then depend on its chunk-mates within the tolerance, and a failure
      time is located to about rtol seconds; not available with gradients.
    - `max_steps`: solver step budget per sample (default 1500 per simulated second + 500).
    - `rtol`: relative tolerance of the adaptive solver (default 1e-6; atol the same).
    - `gradients`: add d(metric)/d(key) for the smooth metrics, by forward-mode autodiff.
    - `metrics`: user metrics `{name: metric}`, each a streaming `Metric` (init / update
      per sample / finish: every mode) or a function `f(solution) -> scalar` of one
      unbatched `Solution` (the adaptive and shared-step modes); jax-traceable
      (docs/sweep.md, "User metrics").  `gradient_metrics` names those to differentiate.
    - `history_rate`, `history_channels`: keep time histories (`rate` must be a multiple of
      `history_rate`).
    - `accuracy`: None (default) solves each sample with the adaptive solver (`rtol`).  A
      leg-length accuracy in metres instead runs every chunk through `fixed_step_batch`
      (Tsit5, fixed steps): the step is `step_for_accuracy(accuracy)`, the largest step
      measured to keep the leg lengths within `accuracy` for the reference facility and
      the default sine command (benchmarks/matched_accuracy.json; no error control for
      other facilities or commands).  The metrics and histories are taken at the same
      times as in the adaptive mode (the solver's dense output).  Not with `shared_step`,
      `rtol`, `max_steps` (they do not apply) or user metrics that are functions of a
      `Solution` (write them as a `Metric`; docs/sweep.md).
    - `margins`: add the loop-margin metrics (`_margin_metrics.MARGIN_METRICS`: smallest gain
      and phase margins of the six valve loops at the sample's equilibrium, host side after
      each chunk's solve; needs the optional package `control`).
    """

    params: Params
    command: AbstractCommand
    t1: float
    vary: Mapping[str, Distribution | str]
    n: int | None = None
    sampler: str = "random"
    seed: int = 0
    settle: float = DEFAULT_SETTLE
    rate: float = DEFAULT_RATE
    chunk: int | None = None
    shared_step: bool = False
    max_steps: int | None = None
    rtol: float | None = None
    gradients: bool = False
    metrics: Mapping[str, Callable[[Any], Any]] = dataclasses.field(default_factory=dict)
    gradient_metrics: tuple[str, ...] = ()
    history_rate: float | None = None
    history_channels: tuple[str, ...] = ("pose", "l_p", "dp")
    accuracy: float | None = None
    margins: bool = False

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        vary = {str(k): _as_distribution(k, d) for k, d in dict(self.vary).items()}
        set_("vary", vary)
        if not vary:
            raise SweepError(argument="vary", what="a sweep needs at least one varied key "
                             "(KEY=DIST)")
        for key in vary:
            try:
                split_key(key)
            except KeyError as err:
                raise SweepError(argument="vary", value=key, what=err.args[0]) from None
            if np.ndim(get_value(self.params, key)) != 0:
                raise SweepError(argument="vary", value=key, what="only scalar keys can be varied")
        if self.sampler not in SAMPLERS:
            raise SweepError(argument="sampler", value=self.sampler,
                             what=f"unknown sampler (use one of {', '.join(SAMPLERS)})")
        n = self.n
        if n is None:
            if any(not d.is_grid for d in vary.values()):
                raise SweepError(argument="n",
                                 what="is needed when a key has a non-grid distribution")
            n = 1
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise SweepError(argument="n", value=n, what="must be a positive integer")
        set_("n", int(n))
        checks = [
            (self.t1, "t1", "s"), (self.rate, "rate", "Hz"),
        ]  # fmt: skip
        for value, name, unit in checks:
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise SweepError(argument=name, value=value,
                                 what=f"must be a positive number of {unit}")
        if not (math.isfinite(self.settle) and 0 <= self.settle < self.t1):
            raise SweepError(argument="settle", value=self.settle,
                             what=f"must lie in [0, t1) s, and t1 = {self.t1:g} s: choose a "
                                  "shorter settle (0 keeps the whole run) or a longer t1")
        set_("shared_step", bool(self.shared_step))
        set_("metrics", dict(self.metrics))
        for name, f in self.metrics.items():
            if not (isinstance(f, Metric) or callable(f)):
                raise SweepError(argument="metrics", value=name,
                                 what="must be a Metric or a function of a Solution")
        fixed = self.accuracy is not None
        if fixed:
            self._check_accuracy()
        if self.chunk is None:
            set_("chunk", DEFAULT_ACCURACY_CHUNK if fixed else DEFAULT_CHUNK)
        if isinstance(self.chunk, bool) or not isinstance(self.chunk, (int, np.integer)) \
                or self.chunk < 1:  # fmt: skip
            raise SweepError(argument="chunk", value=self.chunk, what="must be a positive integer")
        set_("chunk", int(self.chunk))
        if not fixed:
            if self.max_steps is None:
                set_("max_steps", int(math.ceil(1500 * self.t1)) + 500)
            elif self.max_steps < 1:
                raise SweepError(argument="max_steps", value=self.max_steps,
                                 what="must be a positive integer")
            if self.rtol is None:
                set_("rtol", DEFAULT_RTOL)
            elif not (isinstance(self.rtol, (int, float)) and math.isfinite(self.rtol)
                      and 0 < self.rtol < 1):  # fmt: skip
                raise SweepError(argument="rtol", value=self.rtol,
                                 what="must be a number between 0 and 1")
        set_("margins", bool(self.margins))
        if self.margins:
            from ._margin_metrics import missing_package

            missing = missing_package()  # python-control: a one-line error before any work
            if missing is not None:
                raise SweepError(argument="margins", value=True, what=missing)
        from ._margin_metrics import MARGIN_METRICS

        clash = set(self.metrics) & set(BUILTIN_METRICS + MARGIN_METRICS
                                        + ("n_steps", "status", "t_end"))  # fmt: skip
        if clash:
            raise SweepError(f"user metric names clash with built-in columns: {sorted(clash)}")
        set_("gradient_metrics", tuple(self.gradient_metrics))
        for name in self.gradient_metrics:
            if name not in self.metrics and name not in SMOOTH_METRICS:
                raise SweepError(f"gradient metric {name!r} is neither smooth built-in nor user")
        if self.shared_step and self.gradient_names():
            raise SweepError(argument="shared_step", what="with gradients is not implemented "
                             "(the gradients are per-sample forward-mode derivatives of "
                             "vmap(simulate))")
        if self.history_rate is not None:
            hr = self.history_rate
            if not (math.isfinite(hr) and hr > 0):
                raise SweepError(argument="history_rate", value=hr,
                                 what="must be a positive number of Hz")
            ratio = self.rate / hr
            if abs(ratio - round(ratio)) > 1e-9 * ratio or round(ratio) < 1:
                raise SweepError(argument="history_rate", value=hr,
                                 what=f"Hz must divide the metric rate {self.rate:g} Hz "
                                      "(an integer ratio)")  # fmt: skip
        set_("history_channels", tuple(self.history_channels))
        bad = [c for c in self.history_channels if c not in HISTORY_CHANNELS]
        if bad or not self.history_channels:
            raise SweepError(f"history channels {bad or '(none)'}: use some of "
                             f"{', '.join(HISTORY_CHANNELS)}")  # fmt: skip

    def _check_accuracy(self) -> None:
        """The `accuracy` (fixed-step) mode: a positive number that the step table reaches,
        and none of the settings that only the adaptive solver has."""
        from ..solving._step_table import step_for_accuracy

        acc = self.accuracy
        if isinstance(acc, bool) or not isinstance(acc, (int, float, np.floating)) \
                or not (math.isfinite(acc) and acc > 0):  # fmt: skip
            raise SweepError(argument="accuracy", value=acc,
                             what="must be a positive number of metres")
        object.__setattr__(self, "accuracy", float(acc))
        try:
            step_for_accuracy(self.accuracy, FIXED_METHOD)
        except ValueError as err:
            raise SweepError(argument="accuracy", value=acc,
                             what=f"{err}, measured for the reference facility and sine "
                                  "command in benchmarks/matched_accuracy.json; ask for a "
                                  "larger accuracy or use the adaptive solver (no "
                                  "accuracy, rtol)") from None  # fmt: skip
        why = ("does not apply with accuracy (fixed steps from the measured step table: "
               "no step-size control)")
        if self.shared_step:
            raise SweepError(argument="shared_step", what=why)
        if self.rtol is not None:
            raise SweepError(argument="rtol", value=self.rtol, what=why)
        if self.max_steps is not None:
            raise SweepError(argument="max_steps", value=self.max_steps,
                             what=why + "; the step count is t1 / step")
        plain = [name for name, f in self.metrics.items() if not isinstance(f, Metric)]
        if plain:
            raise SweepError(argument="metrics", value=", ".join(plain),
                             what="a function of a Solution is not available with accuracy: "
                             "the fixed-step mode builds no Solution (it updates its metrics "
                             "per sample as it steps); write it as a streaming "
                             "ddts_jax.sweep.Metric (init / update / finish, docs/sweep.md) "
                             "or use the adaptive solver")  # fmt: skip

    def fallback_spec(self) -> SweepSpec:
        """The adaptive definition that redoes the samples the fixed step does not serve
        (`accuracy` mode; `_chunk.ChunkRunner`): the same sweep with the adaptive solver at
        its defaults (rtol `DEFAULT_RTOL`: 1.4e-8 m leg-length error over 10 s on the
        reference case, benchmarks/matched_accuracy.json, `diffrax_tsit5_I_rtol1e-6`,
        below every accuracy of the step table) in chunks of at most `FALLBACK_CHUNK`."""

        if self.accuracy is None:
            raise ValueError("fallback_spec belongs to the accuracy (fixed-step) mode")
        return dataclasses.replace(self, accuracy=None, chunk=min(self.chunk, FALLBACK_CHUNK))

    @property
    def fixed_step(self) -> float | None:
        """The step of the `accuracy` mode, s (`step_for_accuracy`); None when adaptive."""
        if self.accuracy is None:
            return None
        from ..solving._step_table import step_for_accuracy

        return step_for_accuracy(self.accuracy, FIXED_METHOD)

    # --- the sample table ---------------------------------------------------------------

    @property
    def keys(self) -> tuple[str, ...]:
        return tuple(self.vary)

    @property
    def grid_size(self) -> int:
        return int(np.prod([len(d.args) for d in self.vary.values() if d.is_grid]))

    @property
    def n_samples(self) -> int:
        return self.n * self.grid_size

    @property
    def n_chunks(self) -> int:
        return -(-self.n_samples // self.chunk)

    def samples(self) -> np.ndarray:
        """The (N, d) float64 table of parameter values, columns in `keys` order."""
        cont = [k for k, d in self.vary.items() if not d.is_grid]
        grids = [k for k, d in self.vary.items() if d.is_grid]
        u = _uniform(self.sampler, self.n, len(cont), self.seed)
        draws = {k: self.vary[k].ppf(u[:, j]) for j, k in enumerate(cont)}
        G = self.grid_size
        mesh = np.meshgrid(*[np.asarray(self.vary[k].args) for k in grids], indexing="ij")
        points = {k: m.ravel() for k, m in zip(grids, mesh)}
        i = np.arange(self.n_samples)
        cols = [draws[k][i // G] if k in draws else points[k][i % G] for k in self.keys]
        return np.stack(cols, axis=1).astype(np.float64)

    def chunk_range(self, index: int) -> tuple[int, int]:
        return index * self.chunk, min((index + 1) * self.chunk, self.n_samples)

    # --- columns and identity -----------------------------------------------------------

    @property
    def history_stride(self) -> int:
        return int(round(self.rate / self.history_rate)) if self.history_rate else 0

    def gradient_names(self) -> tuple[str, ...]:
        names = SMOOTH_METRICS if self.gradients else ()
        return tuple(dict.fromkeys(names + self.gradient_metrics))

    def gradient_columns(self) -> tuple[str, ...]:
        return tuple(f"d_{m}/d_{k}" for m in self.gradient_names() for k in self.keys)

    def definition(self) -> dict[str, Any]:
        """Everything that decides the rows (not the engine or the number of workers)."""
        leaves = [np.asarray(x) for x in jax.tree.leaves(self.command)]
        command_hash = hashlib.sha256(
            (type(self.command).__name__ + str(jax.tree.structure(self.command))).encode()
            + b"".join(np.ascontiguousarray(x, dtype=np.float64).tobytes() for x in leaves)
        ).hexdigest()
        from .. import __version__

        out = {
            "version": __version__,
            "params": params_to_dict(self.params),
            "command": f"{type(self.command).__name__}:{command_hash}",
            "t1": float(self.t1),
            "vary": {k: d.text() for k, d in self.vary.items()},
            "n": self.n,
            "sampler": self.sampler,
            "seed": int(self.seed),
            "settle": float(self.settle),
            "rate": float(self.rate),
            "chunk": self.chunk,
            "shared_step": self.shared_step,
            "max_steps": None if self.max_steps is None else int(self.max_steps),
            "rtol": None if self.rtol is None else float(self.rtol),
            "metrics": [_fn_name(f) for f in self.metrics.items()],
            "gradients": list(self.gradient_names()),
            "history_rate": self.history_rate,
            "history_channels": list(self.history_channels) if self.history_rate else [],
        }
        if self.accuracy is not None:  # (adaptive definitions keep their keys and hashes)
            for key in ("shared_step", "max_steps", "rtol"):
                del out[key]
            out.update(accuracy=self.accuracy, method=FIXED_METHOD, step=self.fixed_step,
                       fallback=f"adaptive, rtol {DEFAULT_RTOL:g}")  # fmt: skip
        if self.margins:  # (definitions without margins keep their keys and hashes)
            out["margins"] = True
        return out

    def definition_hash(self) -> str:
        text = json.dumps(self.definition(), sort_keys=True, default=repr)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def _fn_name(item) -> str:
    name, f = item
    if isinstance(f, Metric):
        return f"{name}={f.describe()}"
    return f"{name}={getattr(f, '__module__', '?')}.{getattr(f, '__qualname__', repr(f))}"


def _uniform(sampler: str, n: int, d: int, seed: int) -> np.ndarray:
    """(n, d) numbers in [0, 1) from the sampler."""
    if d == 0:
        return np.zeros((n, 0))
    if sampler == "random":
        return np.random.default_rng(seed).random((n, d))
    from scipy.stats import qmc

    if sampler == "lhs":
        return qmc.LatinHypercube(d, scramble=True, seed=seed).random(n)
    with warnings.catch_warnings():  # balance properties want n = 2^m; any n is allowed
        warnings.simplefilter("ignore", UserWarning)
        return qmc.Sobol(d, scramble=True, seed=seed).random(n)

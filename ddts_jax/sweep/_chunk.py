"""One chunk of a sweep: C parameter sets in one `jax.vmap`ped, jitted `simulate` (or, with
`shared_step`, one `simulate_batch`, whose members share the steps: then a member's values
depend on its chunk-mates within the tolerance, and the next paragraph holds only to that
accuracy; or, with `accuracy`, one `fixed_step_batch`: fixed Tsit5 steps, the metrics
accumulated as it steps at the same sample times, from the dense output).

The metrics (`_metrics`: streaming definitions, folded over the `Solution`'s samples, or
updated per sample by the fixed-step loop) are computed inside the compiled function, so only
a (C, n_metrics) array (and the optional, subsampled time histories) leaves it.  A member
that fails (status != 0) gets NaN metrics and its status; the others are not affected (the
solve is elementwise across members: their values are bit-for-bit those of a chunk without
the failing member).  Each process keeps its compiled chunk functions in `_RUNNERS`, so a
worker compiles once per sweep and reuses the function for every chunk; the traced function
is also kept on disk (`_export.py`), so a later process need not trace it again.
"""

from __future__ import annotations

import pickle
import threading
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._errors import ParameterError
from ..model._equilibrium import equilibrium
from ..model._params import params_to_dict, set_value
from ..model._schema import check_physical, split_key
from ..runtime._cache import CLI_MIN_COMPILE_TIME_S, enable_compilation_cache
from ..solving._batch import simulate_batch
from ..solving._fixed_batch import fixed_step_batch
from ..solving._metrics import Metric, MetricSet
from ..solving._options import SolverOptions
from ..solving._param_axes import varied_axes
from ..solving._segments import sample_times
from ..solving._simulate import simulate
from ..solving._status import Status
from ._export import maybe_exported
from ._margin_metrics import chunk_margins, margin_columns
from ._spec import BUILTIN_METRICS, FALLBACK_CHUNK, FIXED_METHOD, SweepSpec

#: the fixed-step error estimate a sweep row carries (`error_estimate`, m): the largest
#: leg-length change that one step's embedded local error estimate makes
#: (`_fixed_batch.ERROR_NAMES`); a sample whose estimate exceeds the accuracy asked for, or
#: whose state turned non-finite, is redone with the adaptive solver (docs/sweep.md)
ERROR_ESTIMATE = "max_local_leg_error"


def solver_options(spec: SweepSpec) -> SolverOptions:
    """The solver configuration of a sweep's samples."""
    forward = bool(spec.gradient_names())  # per-sample jacfwd
    adjoint = diffrax.ForwardMode() if forward else diffrax.RecursiveCheckpointAdjoint()
    return SolverOptions(rtol=spec.rtol, max_steps=spec.max_steps, adjoint=adjoint)


def metric_set(spec: SweepSpec) -> MetricSet:
    """The streaming metrics of a sweep: the built-ins, then the user's `Metric`s."""
    return MetricSet({k: m for k, m in spec.metrics.items() if isinstance(m, Metric)})


def _compile_key(spec: SweepSpec) -> tuple:
    """What the compiled chunk function depends on (not the base values, n, seed or
    distributions: those are arguments or host-side), so sweeps that differ only in
    those share one compile."""
    return (
        spec.keys, float(spec.t1), float(spec.rate), float(spec.settle), spec.rtol,
        spec.max_steps, spec.chunk, spec.shared_step, spec.gradient_names(),
        spec.history_stride,
        spec.history_channels, tuple((name, id(f)) for name, f in spec.metrics.items()),
        spec.accuracy, spec.fixed_step,
    )  # fmt: skip


_COMPILED: dict[tuple, Any] = {}


def _chunk_function(spec: SweepSpec):
    """The jitted, vmapped function (params, command, values (C, d)) -> results."""
    ck = _compile_key(spec)
    fn = _COMPILED.get(ck)
    if fn is not None:
        return fn
    metric_names = BUILTIN_METRICS + tuple(spec.metrics)
    streaming = metric_set(spec)
    grad_names = spec.gradient_names()
    keys = spec.keys
    stride = spec.history_stride

    def with_values(params, values):
        p = params
        for j, key in enumerate(keys):
            p = set_value(p, key, values[j])
        return p

    if spec.accuracy is not None:
        body = _fixed_step_body(spec, with_values)

        def sweep_chunk_fixed(params, command, values):  # (the compiled computation's name)
            return body(params, command, values)

        fn = _COMPILED[ck] = maybe_exported(eqx.filter_jit(sweep_chunk_fixed), ck,
                                            bool(spec.metrics), "sweep_chunk_fixed")  # fmt: skip
        return fn
    options = solver_options(spec)

    def metrics_of(p, sol):
        m = streaming.of_solution(p, sol, spec.settle)
        for name, f in spec.metrics.items():
            if not isinstance(f, Metric):  # a function of the Solution
                m[name] = jnp.asarray(f(sol), dtype=jnp.float64).reshape(())
        return m

    def solve(params, command, values):
        p = with_values(params, values)
        sol = simulate(p, command, spec.t1, rate=spec.rate, throw=False, options=options)
        return sol, metrics_of(p, sol)

    def one(params, command, values):
        if grad_names:

            def smooth(v):
                sol, m = solve(params, command, v)
                return jnp.stack([m[g] for g in grad_names]), (sol, m)

            jac, (sol, m) = jax.jacfwd(smooth, has_aux=True)(values)
        else:
            sol, m = solve(params, command, values)
            jac = jnp.zeros((0, len(keys)))
        return finish(sol, m, jac)

    def finish(sol, m, jac):
        ok = sol.status == Status.OK
        metrics = jnp.stack([m[k] for k in metric_names])
        out = {
            "metrics": jnp.where(ok, metrics, jnp.nan),
            "grads": jnp.where(ok, jac, jnp.nan),
            "n_steps": sol.stats["num_steps"],
            "status": sol.status,
            "t_end": sol.t_end,
        }
        if stride:
            chans = [getattr(sol, c)[::stride] for c in spec.history_channels]
            out["history"] = jnp.concatenate(chans, axis=-1)
        return out

    def shared(params, command, values):
        ps = jax.vmap(with_values, in_axes=(None, 0))(params, values)
        sol = simulate_batch(ps, command, spec.t1, rate=spec.rate, options=options)
        jac = jnp.zeros((values.shape[0], 0, len(keys)))
        return jax.vmap(lambda p, s, j: finish(s, metrics_of(p, s), j))(ps, sol, jac)

    body = shared if spec.shared_step else jax.vmap(one, in_axes=(None, None, 0))

    def sweep_chunk(params, command, values):  # (the name of the compiled computation)
        return body(params, command, values)

    fn = _COMPILED[ck] = maybe_exported(eqx.filter_jit(sweep_chunk), ck, bool(spec.metrics))
    return fn


def _fixed_step_body(spec: SweepSpec, with_values):
    """The chunk as one `fixed_step_batch` (the `accuracy` mode): Tsit5 with the step of
    `spec.fixed_step`, metrics at the `rate` grid and histories at its `history_stride`
    subsample (the same times as the adaptive chunks, from Tsit5's dense output),
    per-sample gradients by forward mode (members are independent: one tangent per key,
    shifting that key of every member, gives each member's own derivative)."""
    ts = sample_times(0.0, float(spec.t1), float(spec.rate))
    stride = spec.history_stride
    hist = ts[::stride] if stride else None
    grad_names = spec.gradient_names()
    d = len(spec.keys)
    streaming = metric_set(spec)  # (the spec refuses functions of a Solution here)
    names = BUILTIN_METRICS + tuple(spec.metrics)

    def solve(params, command, values):
        # only the varied keys' leaves carry the chunk axis; the others stay the base's, one
        # copy shared by every member inside the vmapped field (`_param_axes`)
        axes = varied_axes(params, spec.keys)
        ps = jax.vmap(with_values, in_axes=(None, 0), out_axes=axes)(params, values)
        y0, found = jax.vmap(equilibrium, in_axes=(axes, None, None))(ps, command, 0.0)
        y0 = jax.tree.map(lambda x: jnp.where(found.reshape((-1,) + (1,) * (x.ndim - 1)), x,
                                              jnp.nan), y0)  # fmt: skip
        # evaluated, or differentiated by jax.jacfwd: forward mode (`adjoint`)
        r = fixed_step_batch(ps, command, float(spec.t1), spec.fixed_step, method=FIXED_METHOD,
                             y0=y0, save_every=None, metrics=streaming,
                             settle=float(spec.settle),
                             metric_times=ts, save_times=hist,
                             channels=spec.history_channels if stride else ("l_p",),
                             param_axes=axes,
                             adjoint=diffrax.ForwardMode())  # fmt: skip
        status = jnp.where(found, r.status, Status.INVALID_PARAMS).astype(jnp.int32)
        return r, status

    def body(params, command, values):
        if grad_names:

            def smooth(delta):
                r, status = solve(params, command, values + delta[None, :])
                return jnp.stack([r.metrics[g] for g in grad_names], axis=-1), (r, status)

            jac, (r, status) = jax.jacfwd(smooth, has_aux=True)(jnp.zeros(d, values.dtype))
        else:
            r, status = solve(params, command, values)
            jac = jnp.zeros((values.shape[0], 0, d))
        ok = status == Status.OK
        metrics = jnp.stack([r.metrics[k] for k in names], axis=-1)
        h = float(spec.t1) / r.n_steps
        out = {
            "metrics": jnp.where(ok[:, None], metrics, jnp.nan),
            "grads": jnp.where(ok[:, None, None], jac, jnp.nan),
            # the steps kept: t1 / h for a sample that finished, those before the failure
            "n_steps": jnp.round(r.t_end / h).astype(jnp.int32),
            "status": status,
            "t_end": r.t_end,
            # whether the step serves the sample (`ChunkRunner._check_fixed_step`)
            "error": r.error[ERROR_ESTIMATE],
        }
        if stride:
            out["history"] = jnp.concatenate([r.channels[c] for c in spec.history_channels],
                                             axis=-1)  # fmt: skip
        return out

    return body


class ChunkRunner:
    """Runs the chunks of one sweep definition with its (cached) compiled function."""

    def __init__(self, spec: SweepSpec):
        self.spec = spec
        self.metric_names = BUILTIN_METRICS + tuple(spec.metrics) + margin_columns(spec)
        self.grad_names = spec.gradient_names()
        self._fn = _chunk_function(spec)
        self._params = jax.tree.map(jnp.asarray, spec.params)
        self._command = jax.tree.map(lambda x: jnp.asarray(x) if eqx.is_array_like(x) else x,
                                     spec.command)  # fmt: skip
        self._all: np.ndarray | None = None  # the sample table, when first needed
        self._base_dict = params_to_dict(spec.params)
        self._fallback_runner: ChunkRunner | None = None  # (the accuracy mode's redo)

    def warm(self) -> bool:
        """Compile the chunk function ahead of its first chunk (`ExportedChunk.warm`);
        False where it is traced instead (compiled at the first chunk, as before)."""
        from ._export import ExportedChunk

        if not isinstance(self._fn, ExportedChunk):
            return False
        values = jax.ShapeDtypeStruct((self.spec.chunk, len(self.spec.keys)), jnp.float64)
        return self._fn.warm(self._params, self._command, values)

    def run(self, index: int, values: np.ndarray | None = None) -> dict[str, Any]:
        """Run chunk `index`; return host arrays (rows of the samples of this chunk).
        `values`: the chunk's rows of the sample table, when the caller has them (worker
        processes get them with the task, so that they need not build the table, whose
        samplers and inverse CDFs import parts of scipy)."""
        spec = self.spec
        lo, hi = spec.chunk_range(index)
        if values is None:
            if self._all is None:
                self._all = spec.samples()
            values = self._all[lo:hi]
        values = np.asarray(values, dtype=np.float64)
        if values.shape != (hi - lo, len(spec.keys)):
            raise ValueError(f"chunk {index}: expected values of shape {(hi - lo, len(spec.keys))}"
                             f", got {values.shape}")  # fmt: skip
        batch = values.copy()
        invalid = self._invalid(values)
        good = [i for i in range(len(values)) if i not in invalid]
        filler = batch[good[0]] if good else None
        if filler is None:  # the whole chunk is invalid: nothing to simulate
            return self._invalid_only(lo, hi, values, invalid)
        for i in invalid:
            batch[i] = filler
        pad = np.repeat(filler[None], spec.chunk - len(batch), axis=0)
        out = self._fn(self._params, self._command, jnp.asarray(np.concatenate([batch, pad])))
        out = {k: np.array(v[: hi - lo]) for k, v in jax.device_get(out).items()}
        if spec.accuracy is not None:
            self._check_fixed_step(out, values, invalid)
        codes = out["status"].astype(np.int64)
        for i in invalid:
            codes[i] = Status.INVALID_PARAMS
            out["metrics"][i] = np.nan
            out["grads"][i] = np.nan
            out["n_steps"][i] = 0
            out["t_end"][i] = np.nan
            if "history" in out:
                out["history"][i] = np.nan
            if "solver" in out:  # (the accuracy mode)
                out["error_estimate"][i] = np.nan
                out["solver"][i] = "none"
        if spec.margins:  # host side, after the solve: NaN where the code is not ok
            extra = chunk_margins(spec, spec.params, spec.command, values, codes)
            out["metrics"] = np.concatenate([out["metrics"], extra], axis=1)
        out["status_text"] = [Status.text(int(c), invalid.get(i, "")) for i, c in
                              enumerate(codes)]  # fmt: skip
        out["values"] = values
        out["sample"] = np.arange(lo, hi, dtype=np.int64)
        return out

    def run_values(self, values: np.ndarray) -> dict[str, Any]:
        """The raw results (no status text) of the samples `values` (m, d), in calls of
        `spec.chunk` samples (the last one padded with copies of its first row)."""
        C, parts = self.spec.chunk, []
        for lo in range(0, len(values), C):
            block = values[lo : lo + C]
            pad = np.repeat(block[:1], C - len(block), axis=0)
            res = self._fn(self._params, self._command, jnp.asarray(np.concatenate([block, pad])))
            parts.append({k: np.array(v[: len(block)]) for k, v in jax.device_get(res).items()})
        return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

    def _check_fixed_step(self, out: dict[str, Any], values: np.ndarray,
                          invalid: dict[int, str]) -> None:  # fmt: skip
        """The `accuracy` mode: whether the fixed step served each sample.  A sample whose
        error estimate (`ERROR_ESTIMATE`, m) exceeds the accuracy asked for or is not
        finite, or whose state turned non-finite, is redone with the adaptive solver
        (`SweepSpec.fallback_spec`) and its row holds that solve's results (`solver`
        "adaptive"): the fixed step's instability is never reported as the facility's
        failure (a stroke or a non-finite state).  Adds `error_estimate` and `solver`."""
        est = np.asarray(out.pop("error"), dtype=np.float64)
        codes = out["status"]
        acc = self.spec.accuracy
        redo = [i for i in range(len(values)) if i not in invalid
                and codes[i] != Status.INVALID_PARAMS
                and (not est[i] <= acc or codes[i] == Status.NONFINITE)]  # fmt: skip
        solver = np.where(codes == Status.INVALID_PARAMS, "none", "fixed").astype(object)
        if redo:
            res = self._fallback().run_values(values[redo])
            for k in ("metrics", "grads", "n_steps", "status", "t_end", "history"):
                if k in out:
                    out[k] = out[k].astype(np.result_type(out[k], res[k]))
                    out[k][redo] = res[k]
            solver[redo] = "adaptive"
        out["error_estimate"] = np.where(solver == "none", np.nan,
                                         np.where(np.isnan(est), np.inf, est))  # fmt: skip
        out["solver"] = solver

    def _fallback(self) -> ChunkRunner:
        if self._fallback_runner is None:
            self._fallback_runner = ChunkRunner(self.spec.fallback_spec())
        return self._fallback_runner

    def _invalid(self, values: np.ndarray) -> dict[int, str]:
        """{row: reason} of the physically impossible samples (`validate_params`), which are
        not simulated.  The check runs on the base's `params_to_dict` with the varied
        values put in (`validate_params` of the sample's parameters, without building
        them).  First once for the whole chunk, the varied keys holding arrays: the rules
        of `check_physical` are elementwise conditions that must hold everywhere, so a pass
        means every sample passes; otherwise (a failure, or a rule that needs a scalar)
        sample by sample, for each sample's own message."""
        sections = [split_key(key) for key in self.spec.keys]

        def check(columns) -> None:
            d = {s: dict(v) for s, v in self._base_dict.items()}
            for (section, name), x in zip(sections, columns):
                d[section][name] = x
            check_physical(d, "sample")

        try:
            check(list(np.asarray(values, dtype=np.float64).T))
            return {}
        except Exception:  # noqa: BLE001  (some sample fails, or a rule is scalar-only)
            pass
        invalid: dict[int, str] = {}
        for i, row in enumerate(values.tolist()):
            try:
                check(row)
            except ParameterError as err:
                invalid[i] = str(err).removeprefix("sample: ")
        return invalid

    def _invalid_only(self, lo, hi, values, invalid):
        spec, n = self.spec, hi - lo
        out = {
            "metrics": np.full((n, len(self.metric_names)), np.nan),
            "grads": np.full((n, len(self.grad_names), len(spec.keys)), np.nan),
            "n_steps": np.zeros(n, np.int64),
            "t_end": np.full(n, np.nan),
            "status_text": [Status.text(Status.INVALID_PARAMS, invalid[i]) for i in range(n)],
            "values": values,
            "sample": np.arange(lo, hi, dtype=np.int64),
        }
        if spec.accuracy is not None:  # not simulated
            out["error_estimate"] = np.full(n, np.nan)
            out["solver"] = np.array(["none"] * n, dtype=object)
        if spec.history_stride:
            n_t = len(range(0, _n_times(spec), spec.history_stride))
            out["history"] = np.full((n, n_t, 6 * len(spec.history_channels)), np.nan)
        return out


def _n_times(spec: SweepSpec) -> int:
    from ..solving._simulate import sample_times

    return len(sample_times(0.0, float(spec.t1), float(spec.rate)))


# --- per-process cache of compiled chunk functions ------------------------------------------

_RUNNERS: dict[str, ChunkRunner] = {}
_LOCK = threading.Lock()  # a Dask worker may run several tasks in threads


def runner_for(key: str, spec: SweepSpec | bytes) -> ChunkRunner:
    """The cached `ChunkRunner` for `key` (built from `spec`, pickled or not, on first use)."""
    with _LOCK:
        runner = _RUNNERS.get(key)
        if runner is None:
            if isinstance(spec, bytes):
                spec = pickle.loads(spec)
            if len(_RUNNERS) > 4:  # a long-lived worker serving many sweeps: keep a few
                _RUNNERS.pop(next(iter(_RUNNERS)))
            runner = _RUNNERS[key] = ChunkRunner(spec)
        return runner


def run_chunk_task(key: str, spec_bytes: bytes, index: int, cache_dir: str | None = None,
                   values: np.ndarray | None = None) -> dict[str, Any]:  # fmt: skip
    """Worker entry point (process pool or Dask): run chunk `index` of a pickled spec.
    `cache_dir`: the parent's compilation cache folder (shared by the workers); `values`:
    the chunk's rows of the sample table (`ChunkRunner.run`)."""
    # A worker is a process of the library's own: it runs the model, which needs float64,
    # so it turns on JAX's 64-bit mode before it unpickles the spec's arrays.
    jax.config.update("jax_enable_x64", True)
    if cache_dir is not None:
        enable_compilation_cache(cache_dir, min_compile_time_s=CLI_MIN_COMPILE_TIME_S)
    return runner_for(key, spec_bytes).run(index, values)


def warm_up(key: str, spec_bytes: bytes) -> int:
    """Build the runner in a worker and, where its chunk function is kept on disk
    (`_export.py`), load and compile it, without running a chunk; returns the process id."""
    import os

    jax.config.update("jax_enable_x64", True)
    runner_for(key, spec_bytes).warm()
    return os.getpid()

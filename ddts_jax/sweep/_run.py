"""`run_sweep`: run a `SweepSpec` chunk by chunk, write and resume, summarise."""

from __future__ import annotations

import hashlib
import os
import pickle
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np
import pyarrow as pa

from ._chunk import BUILTIN_METRICS
from ._engines import make_engine
from ._margin_metrics import margin_columns
from ._spec import SweepError, SweepSpec
from ._store import PartStore, table_from_chunk


def _portable(spec: SweepSpec) -> SweepSpec:
    """The spec with numpy leaves (pickles small and loads in any process)."""
    import dataclasses

    to_np = lambda t: jax.tree.map(lambda x: np.asarray(x) if hasattr(x, "shape") else x, t)  # noqa: E731
    return dataclasses.replace(spec, params=to_np(spec.params), command=to_np(spec.command))


def run_sweep(
    spec: SweepSpec,
    out: str | os.PathLike | None = None,
    *,
    histories: str | os.PathLike | None = None,
    engine: str = "local",
    workers: int = 1,
    scheduler: str | None = None,
    progress: bool = True,
    on_chunk: Callable[[int], None] | None = None,
) -> pa.Table:
    """Run a Monte-Carlo sweep; return its rows as a pyarrow Table (one row per sample).

    **Arguments:**
    - `spec`: the `SweepSpec`.
    - `out`: a Parquet file.  Chunks are written to `<out>.parts/` as they finish and merged
      into `out` at the end; a rerun resumes (skips the finished chunks) and a rerun of a
      finished sweep just reads `out`.  A different sweep against an existing `out` or parts
      folder raises `SweepError`.  Without `out` nothing is written (and nothing resumes).
    - `histories`: an HDF5 file for the time histories (needs `spec.history_rate`).
    - `engine`: `"local"` (this process, or `workers` spawned processes) or `"dask"` (a
      `LocalCluster` of `workers` processes, or the scheduler at `scheduler`).
    - `progress`: a tqdm bar over samples on stderr.  `on_chunk(index)` is called after each
      chunk is stored.

    **Returns:** columns `sample`, one per varied key, the metrics (`BUILTIN_METRICS`, then
    the user metrics, then with `spec.margins` the margin metrics), `n_steps`, `t_end`,
    `status` and the gradient columns.
    """
    if histories is not None and spec.history_rate is None:
        raise SweepError(argument="histories", what="needs a history rate (--history-rate)")
    if spec.history_rate is not None and (histories is None or out is None):
        raise SweepError("time histories (--history-rate) are written to a file: they need "
                         "--histories FILE.h5 and --out")  # fmt: skip
    names = BUILTIN_METRICS + tuple(spec.metrics) + margin_columns(spec)
    spec = _portable(spec)
    try:
        spec_bytes = pickle.dumps(spec)
        token = hashlib.sha256(spec_bytes).hexdigest()[:16]
    except Exception:  # user metrics that do not pickle: in-process only
        spec_bytes, token = b"", f"id{id(spec.metrics)}"
    key = f"{spec.definition_hash()}-{token}"
    if not spec_bytes and not (engine == "local" and workers == 1):
        raise SweepError("user metric functions must be picklable (module-level functions) "
                         "for worker processes or Dask")  # fmt: skip
    eng = make_engine(engine, key, spec, spec_bytes, workers, scheduler)

    store = None
    if out is not None:
        store = PartStore(spec, Path(out), None if histories is None else Path(histories))
        store.check()
        if store.finished:
            import pyarrow.parquet as pq

            return pq.read_table(store.out)
    pending = list(range(spec.n_chunks)) if store is None else None

    eng.open()  # an unreachable scheduler fails here, before anything is written
    tables: dict[int, pa.Table] = {}
    try:
        if store is not None:
            store.open()
            pending = store.pending()
        done = spec.n_samples - sum(len(range(*spec.chunk_range(i))) for i in pending)
        from tqdm import tqdm

        with tqdm(total=spec.n_samples, initial=done, unit="sample", desc="ddts sweep",
                  disable=not progress, smoothing=0.1) as bar:  # fmt: skip
            table_rows = spec.samples()  # computed once, sent with each worker task

            def rows(index):
                return table_rows[slice(*spec.chunk_range(index))]

            for index, result in eng.map(pending, rows):
                table = table_from_chunk(spec, names, result)
                hist = result.get("history")
                if store is not None:
                    store.write(index, table, hist)
                else:
                    tables[index] = table
                bar.update(table.num_rows)
                if on_chunk is not None:
                    on_chunk(index)
    finally:
        eng.close()
    if store is not None:
        return store.merge()
    return pa.concat_tables([tables[i] for i in range(spec.n_chunks)])


def summary(table: pa.Table, spec: SweepSpec) -> str:
    """A text table: quantiles of each metric over the successful samples, in display units
    (mm, mrad, MPa, um: `_format.METRIC_DISPLAY`; the Parquet file keeps SI units), the
    varied keys' ranges with their units, and the failures by kind."""
    from .._units import format_value, param_unit
    from ._format import metric_display

    status = np.asarray(table.column("status").to_pylist(), dtype=object)
    ok = status == "ok"
    lines = [f"{table.num_rows} samples, {int(ok.sum())} ok, {int((~ok).sum())} failed"]
    for key in spec.keys:
        x = np.asarray(table.column(key).to_numpy(zero_copy_only=False), dtype=np.float64)
        unit = param_unit(key)
        lines.append(f"  {key}: {format_value(x.min(), unit)} .. {format_value(x.max(), unit)}")
    header = (f"{'metric':<40}{'unit':<12}{'min':>11}{'p05':>11}{'median':>11}{'p95':>11}"
              f"{'max':>11}")  # fmt: skip
    lines.append(header)
    skip = ("sample", "status", "t_end", "solver")
    metric_cols = [c for c in table.column_names if c not in skip and c not in spec.keys]
    for name in metric_cols:
        unit, f = metric_display(name)
        x = np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=np.float64)[ok]
        x = x[np.isfinite(x)]
        if len(x) == 0:
            lines.append(f"{name:<40}{unit:<12}{'(no finite values)':>55}")
            continue
        q = np.quantile(x, [0.0, 0.05, 0.5, 0.95, 1.0]) * f
        lines.append(f"{name:<40}{unit:<12}" + "".join(f"{v:>11.4g}" for v in q))
    if spec.accuracy is not None and "error_estimate" in table.column_names:
        est = np.asarray(table.column("error_estimate").to_numpy(zero_copy_only=False),
                         dtype=np.float64)  # fmt: skip
        solver = np.asarray(table.column("solver").to_pylist(), dtype=object)
        above = ~(est <= spec.accuracy) & (solver != "none")
        redone = solver == "adaptive"
        lines.append(f"fixed step {spec.fixed_step * 1e3:g} ms: {int(above.sum())} of "
                     f"{int((solver != 'none').sum())} samples above the accuracy "
                     f"{spec.accuracy:g} m by its error estimate (error_estimate); "
                     f"{int(redone.sum())} redone with the adaptive solver (solver = "
                     f"adaptive{_first(table, redone)})")  # fmt: skip
    if (~ok).any():
        kinds, counts = np.unique(status[~ok], return_counts=True)
        lines.append("failures:")
        for kind, count in zip(kinds, counts):
            first = table.column("sample").to_numpy()[status == kind][:5].tolist()
            lines.append(f"  {count:>6} x {kind} (samples {', '.join(map(str, first))}"
                         f"{', ...' if count > 5 else ''})")  # fmt: skip
    return "\n".join(lines)


def _first(table: pa.Table, mask: np.ndarray, most: int = 5) -> str:
    """", samples 1, 3, ..." for the rows of `mask` (empty when none)."""
    first = table.column("sample").to_numpy()[mask][:most].tolist()
    if not first:
        return ""
    return f": samples {', '.join(map(str, first))}{', ...' if mask.sum() > most else ''}"

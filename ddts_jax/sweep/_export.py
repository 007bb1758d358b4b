"""The sweep's chunk function kept on disk (`jax.export`), so that a sweep process skips
the trace.

JAX's persistent compilation cache keeps the *compiled* chunk function, but finds it by the
lowered computation, so every process still traces and lowers the model first: 2-4 s for
a chunk function (benchmarks/sweep_results.json, "vs_engine"), paid again by each worker of
each sweep.  The generic store (`ddts_jax/runtime/_export.py`: key, versions, source hash, file
format, prune) keeps it in `<cache folder>/ddts_sweep_exports/`; a later process reads it
(milliseconds), wraps it in `jax.jit` (a fraction of a second to lower) and the compile is
a persistent-cache hit as before.  The results are those of the traced function (the
same StableHLO; tests/test_sweep_accuracy.py).

Here: the chunk-specific part.  The key adds the sweep's compile key (keys, t1, rates,
settle, chunk, solver settings, gradients, histories) to the generic one (the arguments'
structure, shapes and dtypes, not the base values, which are arguments; the static parts
of the parameters and the command; the versions; the source hash).  Used only when the
compilation cache is on, the sweep has no user metrics (their code is not in the key) and
`jax.export` can serialize (it needs the `flatbuffers` package); otherwise the chunk
function is traced as before.  Another structure or static part of the arguments than the
first call's (another model choice under the same compile key) gets an export of its own.
"""

from __future__ import annotations

from pathlib import Path

from ..runtime._cache import compilation_cache_dir
from ..runtime._export import (  # noqa: F401  (the sweep's names for the generic parts)
    MAX_EXPORTS,
    ExportedFunction,
    available,
    export_jitted,
    prune,
    source_hash,
    version_prefix,
)

FOLDER = "ddts_sweep_exports"


class ExportedChunk(ExportedFunction):
    """`fn(params, command, values)` through a `jax.export`ed copy of `traced` (the jitted
    chunk function), read from or written to `folder` on the first call."""

    def __init__(self, traced, compile_key: tuple, folder: Path, name: str = "sweep_chunk"):
        super().__init__(traced, folder, name, key=compile_key)
        self.compile_key = compile_key

    @property
    def _compiled(self):
        """The program compiled ahead of time by `warm` (None before)."""
        return None if self.last is None else self.last.compiled

    def warm(self, params, command, values) -> bool:
        """Read (or export) and compile for arguments like these, without running: a
        worker does this while it waits for its first chunk.  `values` may be a
        `jax.ShapeDtypeStruct`.  Returns whether a compiled function is now ready."""
        return super().warm(params, command, values)


def maybe_exported(traced, compile_key: tuple, has_user_metrics: bool,
                   name: str = "sweep_chunk"):  # fmt: skip
    """`traced` behind an `ExportedChunk` where that is possible (module docs), else as is."""
    if has_user_metrics or not available():
        return traced
    folder = compilation_cache_dir()
    if folder is None:
        return traced
    return ExportedChunk(traced, compile_key, Path(folder) / FOLDER, name)

"""The runtime devices: the persistent compilation cache, exported programs, worker processes
and XLA settings.

Modules (private; the public names are re-exported from `ddts_jax`):

- `_cache`: The persistent compilation cache: compiled solves kept on disk between
  processes.
- `_export`: Traced programs kept on disk (`jax.export`), so that a later process skips the
  trace.
- `_workers`: The settings of ddts_jax's own processes, set in one place: XLA's CPU flags,
  equinox's error mode, one pinned core per worker.
"""

from __future__ import annotations

from .._lazy import lazy_names

#: name -> module: what the command line (and other subpackages) use, imported on first use
#: (no JAX at import: the command line reads the parameter schema before JAX starts)
_EXPORTS: dict[str, str] = {
    "CLI_MIN_COMPILE_TIME_S": "_cache",
    "SINGLE_KERNEL_LOOPS": "_workers",
    "enable_compilation_cache": "_cache",
    "own_process_environment": "_workers",
}


__getattr__, __dir__ = lazy_names(__name__, globals(), _EXPORTS)

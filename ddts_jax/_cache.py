"""The persistent compilation cache: compiled solves are kept on disk between processes.

Compiling a solve takes seconds (`benchmarks/trace_compile.json`); running it takes
milliseconds.  JAX can keep compiled XLA executables on disk, keyed by the computation, the
JAX/XLA versions and the device, so that a second process (the next `ddts simulate`, a sweep
worker, a Dask worker on the same machine) loads them instead of compiling.  The library's
entry points (`simulate`, `simulate_batch`, `initial_state`, `identify_parameters`, the sweep
chunks, the analysis functions) call `enable_compilation_cache()` before their first compile.

Where: `platformdirs.user_cache_dir("ddts_jax")/jax` (on Linux `~/.cache/ddts_jax/jax`), or
the folder named by the environment variable `DDTS_CACHE_DIR`; `DDTS_CACHE_DIR=` (empty)
turns the cache off.  A cache folder the user configured for JAX already
(`jax.config.update("jax_compilation_cache_dir", ...)` or `JAX_COMPILATION_CACHE_DIR`) is
used as it is, with the user's thresholds.  Clearing it is deleting the folder
(`compilation_cache_dir()` says which); it is rebuilt as needed.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import jax

__all__ = ["compilation_cache_dir", "enable_compilation_cache"]

ENV_VAR = "DDTS_CACHE_DIR"
#: entries compiled faster than this are not written.  0: every entry, the eager operations
#: too (each costs tens of ms to compile and less to load; `ddts modes` runs ~100 of them)
MIN_COMPILE_TIME_S = 0.0

_lock = threading.Lock()
_done = False


def default_cache_dir() -> Path:
    """`DDTS_CACHE_DIR`, else the user cache folder of ddts_jax (None when turned off)."""
    env = os.environ.get(ENV_VAR)
    if env is not None:
        return Path(env).expanduser() if env.strip() else None
    try:
        from platformdirs import user_cache_dir

        base = Path(user_cache_dir("ddts_jax", appauthor=False))
    except ImportError:  # a declared dependency; keep working without it
        base = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "ddts_jax"
    return base / "jax"


def compilation_cache_dir() -> str | None:
    """The folder JAX's persistent compilation cache uses now (None: no cache)."""
    return jax.config.jax_compilation_cache_dir or None


def enable_compilation_cache(path: str | os.PathLike | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache (once per process; later calls do nothing).

    **Arguments:**
    - `path`: the folder; default `DDTS_CACHE_DIR` or the user cache folder (module docs).

    A folder already configured for JAX is kept (and so are its thresholds).  Returns the
    folder in use, or None when the cache is off (`DDTS_CACHE_DIR` empty, or the folder
    cannot be created).
    """
    global _done
    if _done:
        return compilation_cache_dir()
    with _lock:
        if _done:
            return compilation_cache_dir()
        _done = True
        if compilation_cache_dir() is not None:  # the user's own configuration wins
            return compilation_cache_dir()
        folder = Path(path) if path is not None else default_cache_dir()
        if folder is None:
            return None
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            return None
        jax.config.update("jax_compilation_cache_dir", str(folder))
        jax.config.update("jax_persistent_cache_min_compile_time_secs", MIN_COMPILE_TIME_S)
        jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        return str(folder)

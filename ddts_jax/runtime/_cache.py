"""The persistent compilation cache: compiled solves kept on disk between processes.

Compiling a solve takes seconds (`benchmarks/trace_compile.json`); running it takes
milliseconds.  JAX can keep compiled XLA executables on disk, keyed by the computation, the
JAX/XLA versions and the device, so that a second process (the next `ddts simulate`, a sweep
worker, a Dask worker on the same machine) loads them instead of compiling.

Who turns it on:
- the `ddts` command line, for its own process, before its first array (so that even the
  small eager operations are cached: entries of any compile time, `CLI_MIN_COMPILE_TIME_S`);
- a Python program, by calling `enable_compilation_cache()` itself.  The library never
  turns it on behind the caller's back: JAX's cache settings are process-wide and apply to
  the program's own computations too.  A cache the program configured already (its own
  `jax_compilation_cache_dir`) is used as it is, with its thresholds;
- the processes a sweep starts (`--workers`, Dask on this machine) use the folder of the
  process that started them, when it has one.

Where: `platformdirs.user_cache_dir("ddts_jax")/jax` (on Linux `~/.cache/ddts_jax/jax`), or
the folder named by the environment variable `DDTS_CACHE_DIR`; `DDTS_CACHE_DIR=` (empty)
turns it off.  Its size is bounded (`DEFAULT_MAX_SIZE_BYTES`; `DDTS_CACHE_MAX_BYTES` to
change it): when a process turns the cache on and finds the folder above the bound, it
removes the least recently used entries (by the files' access times) down to
`PRUNE_TO_SHARE` of it (`prune`), so entries of older versions of JAX or ddts_jax, which are
never used again, age out.  (JAX's own bound, `jax_compilation_cache_max_size`, is not
used: it rescans the whole folder on every write, and every write fails in a folder that has
entries written without it.)  Clearing it is deleting the folder (`compilation_cache_dir()`
says which); it is rebuilt as needed.  The folder also holds the traced programs of
`simulate`, of the sweep, of the analyses and of identification (`ddts_simulate_exports/`,
`ddts_sweep_exports/`, `ddts_analysis_exports/`, `ddts_identify_exports/`: `_export.py`),
so that a later process need not trace them either; deleting the folder clears them too.

Solves compiled with equinox's default error mode contain host callbacks (diffrax's checks of
the sample times are `eqx.error_if` on traced values), which JAX does not write to the
cache; the command line and the processes a sweep starts run with `EQX_ON_ERROR=nan`
(`_workers.OWN_PROCESS_ENV`), so their solves are cached.  A Python program that wants its
solves cached too starts Python with `EQX_ON_ERROR=nan` in the environment (equinox reads it
on import).
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import jax

__all__ = ["compilation_cache_dir", "enable_compilation_cache"]

ENV_VAR = "DDTS_CACHE_DIR"
MAX_BYTES_ENV_VAR = "DDTS_CACHE_MAX_BYTES"
#: the CLI caches entries of any compile time: the eager operations too (each costs tens of
#: ms to compile and less to load; `ddts modes` runs ~100 of them)
CLI_MIN_COMPILE_TIME_S = 0.0
#: the cache folder's bound (`prune`)
DEFAULT_MAX_SIZE_BYTES = 2 * 1024**3
#: a folder above the bound is pruned to this share of it
PRUNE_TO_SHARE = 0.8

_lock = threading.Lock()


def default_cache_dir() -> Path | None:
    """`DDTS_CACHE_DIR`, else the user cache folder of ddts_jax (None when turned off)."""
    env = os.environ.get(ENV_VAR)
    if env is not None:
        return Path(env).expanduser() if env.strip() else None
    from platformdirs import user_cache_dir

    return Path(user_cache_dir("ddts_jax", appauthor=False)) / "jax"


def default_max_size() -> int:
    """`DDTS_CACHE_MAX_BYTES` (an integer number of bytes), else `DEFAULT_MAX_SIZE_BYTES`."""
    text = os.environ.get(MAX_BYTES_ENV_VAR, "").strip()
    try:
        return int(text) if text else DEFAULT_MAX_SIZE_BYTES
    except ValueError:
        raise ValueError(f"{MAX_BYTES_ENV_VAR}={text!r}: not an integer number of bytes") from None


def compilation_cache_dir() -> str | None:
    """The folder JAX's persistent compilation cache uses now (None: no cache)."""
    return jax.config.jax_compilation_cache_dir or None


def enable_compilation_cache(path: str | os.PathLike | None = None, *,
                             min_compile_time_s: float | None = None,
                             max_size_bytes: int | None = None) -> str | None:  # fmt: skip
    """Turn on JAX's persistent compilation cache for this process (module docs).

    **Arguments:**
    - `path`: the folder; default `DDTS_CACHE_DIR` or the user cache folder.
    - `min_compile_time_s`: entries compiled faster than this are not written; default
      JAX's own threshold (`jax_persistent_cache_min_compile_time_secs`) is left as it is.
    - `max_size_bytes`: the folder's bound (`prune`, now); default `DDTS_CACHE_MAX_BYTES`
      or 2 GiB.

    A folder already configured for JAX is kept, and so are its thresholds.  These are
    JAX's process-wide settings: they apply to every later compilation of this process.
    Returns the folder in use, or None when the cache is off (`DDTS_CACHE_DIR` empty, or
    the folder cannot be created).
    """
    with _lock:
        if compilation_cache_dir() is not None:  # configured already: by the caller, or here
            return compilation_cache_dir()
        folder = Path(path) if path is not None else default_cache_dir()
        if folder is None:
            return None
        try:
            folder.mkdir(parents=True, exist_ok=True)
        except OSError:
            return None
        size = default_max_size() if max_size_bytes is None else int(max_size_bytes)
        prune(folder, size)
        jax.config.update("jax_compilation_cache_dir", str(folder))
        if min_compile_time_s is not None:
            jax.config.update("jax_persistent_cache_min_compile_time_secs",
                              float(min_compile_time_s))  # fmt: skip
            jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
        return str(folder)


def prune(folder: str | os.PathLike, max_size_bytes: int) -> list[Path]:
    """When the files in `folder` add up to more than `max_size_bytes`, remove the least
    recently used (oldest access time) until they are at most `PRUNE_TO_SHARE` of it;
    returns the files removed.  A file another process removes meanwhile is skipped; one
    it is reading stays readable to it (POSIX)."""
    entries = []
    for path in Path(folder).iterdir():
        try:
            st = path.stat()
        except OSError:
            continue
        if path.is_file():
            entries.append((max(st.st_atime, st.st_mtime), st.st_size, path))
    total = sum(size for _, size, _ in entries)
    if total <= max_size_bytes:
        return []
    removed = []
    for _, size, path in sorted(entries):
        if total <= PRUNE_TO_SHARE * max_size_bytes:
            break
        try:
            path.unlink()
        except OSError:
            continue
        total -= size
        removed.append(path)
    return removed

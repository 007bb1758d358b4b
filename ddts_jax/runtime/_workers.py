"""The settings of ddts_jax's own processes, set in one place: XLA's CPU flags, equinox's
error mode, one pinned core per worker.

ddts_jax never changes the environment, the JAX configuration or another package's state of
a process it is a guest in (a Python program that imports it).  Its *own* processes are the
`ddts` command (`cli.console_main`) and the worker processes a sweep starts; they get
`own_process_environment(...)` before they import JAX:

- `XLA_FLAGS`: the project's flags first, then whatever the environment had.  XLA stops
  reading `XLA_FLAGS` at the first token that is not a flag (every flag after it is
  silently ignored), and of a flag given twice the last wins: so the project's flags are
  always read, and a user's own value of the same flag still overrides them.
  - `WORKER_XLA_FLAGS` (workers): no Eigen thread pool; each worker is pinned to a core of
    its own (`pin_to_core`): several single-threaded processes do more work than one
    process using every core (`benchmarks/results.json`, section `batch`, "1 proc" against
    "2 procs").
  - `SINGLE_KERNEL_LOOPS` (`ddts simulate`): XLA's CPU pass that hoists "small" while
    loops compiles a whole loop into one kernel when all its buffers fit a byte threshold
    (1 KB by default, too small for a solve of this model); the loop body then runs without
    the runtime's per-kernel dispatch, which sets the cost of one trajectory
    (`benchmarks/results.json`, `trajectory`: `single_kernel` against the default).  The
    setting has no per-computation form in jaxlib 0.10.1 (`compile(compiler_options=...)`
    refuses it), so it is a process setting; a Python program that wants it starts Python
    with ``XLA_FLAGS=<SINGLE_KERNEL_LOOPS>``.  `tests/test_xla_settings.py` shows it in
    effect (the compiled text) and forward solves under it equal to the default's.  With
    jaxlib 0.10.1, reverse-mode derivatives through an adaptive solve come out wrong under
    it (forward mode and fixed steps are right; the recomputing backward pass of
    `RecursiveCheckpointAdjoint` is needed to see it): `benchmarks/xla_loop_gradient/`.
    So only forward verbs set it: `ddts simulate` and `ddts freqresp` (its dwells).  Not
    `ddts sweep`: its rows must not depend on the engine or the number of workers, and a
    Python program's in-process sweep runs without it (the setting changes the rounding, so
    an adaptive solve takes other steps: `tests/test_sweep.py` compares the engines bit for
    bit); measured, it would gain 1.09x (`benchmarks/verb_loops_ab.json`).  Not `ddts
    identify`: under it, the six-key fit of `benchmarks/latency.py` stopped on a plateau
    (the same script's first run), which is not understood yet.
- `EQX_ON_ERROR=nan`: diffrax checks its sample times with `eqx.error_if` on traced values;
  in equinox's default mode those are host callbacks, which JAX keeps out of the persistent
  compilation cache (`_cache.py`) and `jax.export` cannot serialize.  The project's sample
  times are built and checked in Python before any solve, so in its own processes the
  checks run callback-free (equinox's documented environment variable, read on import).
  Set by the environment only where the variable is not set already.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path

__all__ = [
    "SINGLE_KERNEL_LOOPS",
    "WORKER_XLA_FLAGS",
    "available_cores",
    "claim_core",
    "own_process_environment",
    "pin_to_core",
    "xla_flags_first",
]

#: one XLA (Eigen) thread per process, for pinned processes that share the cores
WORKER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false"

#: compile while loops of up to 1 GB of buffers as one kernel (module docs)
SINGLE_KERNEL_LOOPS = (
    "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"
)


def xla_flags_first(flags: str, existing: str | None) -> str:
    """`flags` followed by the `existing` `XLA_FLAGS` (module docs: ours read first, the
    user's value of the same flag winning)."""
    return " ".join(x for x in (flags.strip(), (existing or "").strip()) if x)


def own_process_environment(
    xla_flags: str = "", environ: Mapping[str, str] | None = None
) -> dict[str, str]:
    """The variables to set in one of ddts_jax's own processes before it imports JAX
    (module docs): `xla_flags` ahead of `environ`'s `XLA_FLAGS`, `EQX_ON_ERROR=nan` unless
    `environ` sets it, float64 on.  `environ`: default `os.environ`.  Returns only the
    variables to change."""
    environ = os.environ if environ is None else environ
    out = {"JAX_ENABLE_X64": "1"}
    if "EQX_ON_ERROR" not in environ:
        out["EQX_ON_ERROR"] = "nan"
    if xla_flags:
        out["XLA_FLAGS"] = xla_flags_first(xla_flags, environ.get("XLA_FLAGS"))
    return out


def available_cores() -> list[int]:
    """The cores this process may run on (empty where the platform does not say)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return []


def core_claims_dir() -> Path:
    """The folder of the per-core claim files (`claim_core`): one per user and machine, in
    the system's temporary folder, so that every sweep of this user sees the others'."""
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"ddts_jax-cores-{uid}"


#: the open claim files of this process (each holds its core's lock until the process ends)
_CLAIMS: list[int] = []


def claim_core(cores: Sequence[int], start: int = 0, folder: os.PathLike | None = None,
               ) -> int | None:  # fmt: skip
    """Claim a core of `cores` that no other process holds: the first free one from
    position `start` on (cyclically), or None when every one is held.

    A claim is an exclusive `fcntl.flock` on ``<folder>/core-<n>.lock`` (default
    `core_claims_dir()`), held by an open file of this process until it exits: the kernel
    drops it then, also after a crash or `kill -9`, so no claim outlives its process.
    Only cores in `cores` are considered (the caller passes its affinity mask,
    `available_cores()`).  None as well where locks are not available (not POSIX, the
    folder cannot be written): the caller then runs unpinned."""
    try:
        import fcntl
    except ImportError:  # not POSIX
        return None
    cores = list(cores)
    folder = Path(core_claims_dir() if folder is None else folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        return None
    for j in range(len(cores)):
        core = int(cores[(start + j) % len(cores)])
        try:
            fd = os.open(folder / f"core-{core}.lock", os.O_RDWR | os.O_CREAT, 0o600)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:  # held by another process (or by another claim of this one)
            os.close(fd)
            continue
        _CLAIMS.append(fd)
        return core
    return None


def pin_to_core(core: int) -> bool:
    """Pin this process to one core; False where that is not possible (not Linux, not
    allowed): the process then runs unpinned."""
    try:
        os.sched_setaffinity(0, {int(core)})
        return True
    except (AttributeError, OSError):
        return False


def init_worker(xla_flags: str, counter=None, cores: Sequence[int] = (),
                cache_dir: str | None = None, then: tuple | None = None) -> None:  # fmt: skip
    """Initializer of a spawned worker, before it imports jax: its own environment
    (`own_process_environment(xla_flags)`), a core of its own (when `counter` and `cores`
    are given: the first core of `cores` that no other process has claimed, from the
    `counter`-th on, `claim_core`; none free: unpinned, so that concurrent sweeps never
    stack their workers on the same cores), and the parent's compilation cache folder, when
    it has one.  `then`: ``(module, function, args)`` to call after that, e.g. a warm-up
    that imports and compiles while the parent prepares the first task; an exception there
    is dropped (the first task meets it again and reports it, where an initializer that
    raises would break a process pool)."""
    os.environ.update(own_process_environment(xla_flags))  # this process is ddts_jax's own
    if counter is not None and cores:
        with counter.get_lock():
            k = counter.value
            counter.value += 1
        # only cores this process may use (its mask, inherited from the parent, may have
        # changed since the parent listed `cores`)
        allowed = set(available_cores())
        core = claim_core([c for c in cores if not allowed or c in allowed], k)
        if core is not None:
            pin_to_core(core)
    if cache_dir is not None:
        from ._cache import CLI_MIN_COMPILE_TIME_S, enable_compilation_cache

        enable_compilation_cache(cache_dir, min_compile_time_s=CLI_MIN_COMPILE_TIME_S)
    if then is not None:
        import importlib

        module, function, args = then
        try:
            getattr(importlib.import_module(module), function)(*args)
        except Exception:  # noqa: BLE001
            pass

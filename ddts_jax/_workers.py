"""XLA's CPU settings, set in one place: worker processes with one XLA thread each, pinned
one per core, and whole solver loops compiled as one kernel for single trajectories.

XLA's CPU runtime sizes its thread pool by the cores the process may use and hands work
between those threads inside every solver step; several single-threaded processes, each
pinned to a core of its own, do more work than one process using every core.  The
measurement: `benchmarks/results.json` (section `batch`, columns "1 proc" against
"2 procs"; method in `benchmarks/README.md`, "Threads versus processes") and
`benchmarks/xla_cpu_costs.json` (`trajectory` against `trajectory_pinned`).

Single-kernel loops: XLA's CPU pass that hoists "small" while loops compiles a whole loop
into one kernel when all its buffers fit a byte threshold (1 KB by default, too small for a
solve of this model); the loop body then runs without the runtime's per-kernel dispatch,
which sets the cost of one trajectory (about 100 kernels per vector-field evaluation).
Raising the threshold makes one 10 s `simulate` several times faster
(`benchmarks/results.json`, `trajectory`: `single_kernel` against the default), but gains
nothing for batches, where the dispatch is shared by the members
(`benchmarks/matched_accuracy.json`, `xla_flags`: `small_while_loop_1e9`).  And with jaxlib
0.10.1 reverse-mode derivatives through the solver come out wrong under it (up to 20 % off
central differences in `tests/test_simulate.py::test_grad_matches_central_differences`,
exact without it), so only `ddts simulate`, which simulates forward and nothing else, turns
it on; forward solves under it agree with the default compilation
(`tests/test_xla_settings.py`).

Used by the CLI, the sweep's worker engines (`sweep/_engines.py`) and `benchmarks/run.py`.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Sequence
from pathlib import Path

__all__ = [
    "SINGLE_KERNEL_LOOPS",
    "WORKER_XLA_FLAGS",
    "add_xla_flags",
    "available_cores",
    "claim_core",
    "pin_to_core",
    "use_single_kernel_loops",
]

#: one XLA thread per process, for processes that share the cores (set before jax starts)
WORKER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def add_xla_flags(flags: str = WORKER_XLA_FLAGS) -> None:
    """Append `flags` to `XLA_FLAGS` (only effective before this process initialises jax)."""
    if flags:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flags).strip()


#: compile while loops of up to 1 GB of buffers as one kernel (module docs)
SINGLE_KERNEL_LOOPS = (
    "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"
)


def use_single_kernel_loops() -> bool:
    """Compile solver loops as one kernel on the CPU (module docs): the fast setting for
    forward simulation of one trajectory; not for large batches, and never for gradients
    (`jax.grad` through the solver is wrong under it with jaxlib 0.10.1).  It must come before JAX starts its backend
    (the first array); returns True when the setting is in effect for this process, False
    when it came too late or when `XLA_FLAGS` already sets `--xla_backend_extra_options`
    (the user's choice is left alone).  Equivalent to starting Python with
    ``XLA_FLAGS=--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000``.
    """
    import sys

    flags = os.environ.get("XLA_FLAGS", "")
    if SINGLE_KERNEL_LOOPS in flags:
        return True
    if "--xla_backend_extra_options" in flags:
        return False
    if "jax" in sys.modules:
        from jax._src import xla_bridge

        if xla_bridge.backends_are_initialized():
            return False
    add_xla_flags(SINGLE_KERNEL_LOOPS)
    return True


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
    """Initializer of a spawned worker, before it imports jax: the XLA flags, a core of its
    own (when `counter` and `cores` are given: the first core of `cores` that no other
    process has claimed, from the `counter`-th on, `claim_core`; none free: unpinned, so
    that concurrent sweeps never stack their workers on the same cores), and the parent's
    compilation cache folder (`_cache.enable_compilation_cache`).  `then`: ``(module,
    function, args)`` to call after that, e.g. a warm-up that imports and compiles while
    the parent prepares the first task; an exception there is dropped (the first task
    meets it again and reports it, where an initializer that raises would break a process
    pool)."""
    add_xla_flags(xla_flags)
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
    from ._cache import enable_compilation_cache

    enable_compilation_cache(cache_dir)
    if then is not None:
        import importlib

        module, function, args = then
        try:
            getattr(importlib.import_module(module), function)(*args)
        except Exception:  # noqa: BLE001
            pass

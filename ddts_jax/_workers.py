"""Worker processes on a CPU: one XLA thread each, pinned one per core.

XLA's CPU runtime sizes its thread pool by the cores the process may use and hands work
between those threads inside every solver step; several single-threaded processes, each
pinned to a core of its own, do more work than one process using every core.  The
measurement: `benchmarks/results.json` (section `batch`, columns "1 proc" against
"2 procs"; method in `benchmarks/README.md`, "Threads versus processes") and
`benchmarks/xla_cpu_costs.json` (`trajectory` against `trajectory_pinned`).

Used by the sweep's worker engines (`sweep/_engines.py`) and by `benchmarks/run.py`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

__all__ = ["WORKER_XLA_FLAGS", "add_xla_flags", "available_cores", "pin_to_core"]

#: one XLA thread per process, for processes that share the cores (set before jax starts)
WORKER_XLA_FLAGS = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def add_xla_flags(flags: str = WORKER_XLA_FLAGS) -> None:
    """Append `flags` to `XLA_FLAGS` (only effective before this process initialises jax)."""
    if flags:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + flags).strip()


def available_cores() -> list[int]:
    """The cores this process may run on (empty where the platform does not say)."""
    try:
        return sorted(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return []


def pin_to_core(core: int) -> bool:
    """Pin this process to one core; False where that is not possible (not Linux, not
    allowed): the process then runs unpinned."""
    try:
        os.sched_setaffinity(0, {int(core)})
        return True
    except (AttributeError, OSError):
        return False


def init_worker(xla_flags: str, counter=None, cores: Sequence[int] = (),
                cache_dir: str | None = None) -> None:  # fmt: skip
    """Initializer of a spawned worker, before it imports jax: the XLA flags, a core of its
    own (the `counter`-th of `cores`, when given), and the parent's compilation cache
    folder (`_cache.enable_compilation_cache`)."""
    add_xla_flags(xla_flags)
    if counter is not None and cores:
        with counter.get_lock():
            k = counter.value
            counter.value += 1
        pin_to_core(cores[k % len(cores)])
    from ._cache import enable_compilation_cache

    enable_compilation_cache(cache_dir)

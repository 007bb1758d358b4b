"""Where chunks run: in this process, in K spawned processes, or on Dask workers.

Every engine runs the same `ChunkRunner` on the same chunks (same chunk size, so the same
compiled function), so the rows are identical whichever engine computed them.  Each engine
yields `(chunk index, results)` as chunks finish, in any order; the caller writes them.
`map(pending, rows)` gets the chunks' rows of the sample table from `rows(index)` and sends
them with each task (a worker then needs neither the table nor scipy.stats).
Worker processes are *spawned* (JAX does not survive `fork`); each builds and compiles its
chunk function once and reuses it for all its chunks.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator, Sequence
from typing import Any

from ..runtime._cache import compilation_cache_dir
from ..runtime._workers import (
    WORKER_XLA_FLAGS,
    available_cores,
    init_worker,
    own_process_environment,
)
from ._chunk import run_chunk_task, runner_for
from ._spec import SweepError

ENGINES = ("local", "dask")
SCHEDULER_TIMEOUT = 5.0  # s to reach an existing Dask scheduler


def dask_worker_env(workers: int) -> dict[str, str]:
    """The environment of a `LocalCluster`'s worker processes (ddts_jax's own:
    `_workers.own_process_environment`): the project's flags ahead of the user's
    `XLA_FLAGS`, one XLA thread per process when several share the cores
    (`WORKER_XLA_FLAGS`); this process's environment is not changed.  Not single-kernel
    loops: a sample's row must not depend on the engine or the number of workers
    (`_workers.py`)."""
    return own_process_environment(WORKER_XLA_FLAGS if workers > 1 else "")


def _cache_dir() -> str | None:
    """The compilation cache folder the workers share: this process's, when it has one
    (`_cache.py`: the library does not turn the cache on by itself)."""
    return compilation_cache_dir()


class InProcess:
    """`--engine local` with one worker: chunks run here, one after another."""

    def __init__(self, key: str, spec, spec_bytes: bytes):
        self.key, self.spec = key, spec

    def open(self) -> None:
        pass

    def map(self, pending: Sequence[int], rows=None) -> Iterator[tuple[int, dict[str, Any]]]:
        runner = runner_for(self.key, self.spec)
        for index in pending:
            yield index, runner.run(index)

    def close(self) -> None:
        pass


class ProcessPool:
    """`--engine local --workers K`: K spawned processes (concurrent.futures), started
    as soon as the engine opens; each imports, builds its runner and loads and compiles the
    chunk function (`_chunk.warm_up`) while this process builds the sample table and opens
    the store."""

    def __init__(self, key: str, spec_bytes: bytes, workers: int):
        self.key, self.spec_bytes, self.workers = key, spec_bytes, workers
        self.pool = None
        self.finished = False  # every chunk of `map` done

    def open(self) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("spawn")
        cores = available_cores()
        pin = len(cores) >= self.workers  # one XLA thread and a core each (`_workers.py`)
        self.cache_dir = _cache_dir()
        self.pool = ProcessPoolExecutor(
            max_workers=self.workers,
            mp_context=ctx,
            initializer=init_worker,
            initargs=(WORKER_XLA_FLAGS, ctx.Value("i", 0) if pin else None,
                      tuple(cores) if pin else (), self.cache_dir,
                      ("ddts_jax.sweep._chunk", "warm_up", (self.key, self.spec_bytes))),
        )  # fmt: skip
        # the pool spawns a process per task submitted while none is idle: one small task
        # per worker starts them all now
        for _ in range(self.workers):
            self.pool.submit(os.getpid)

    def map(self, pending, rows=None):
        from concurrent.futures import as_completed

        futures = {self.pool.submit(run_chunk_task, self.key, self.spec_bytes, i,
                                    self.cache_dir, rows and rows(i)): i
                   for i in pending}  # fmt: skip
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
        self.finished = True

    def close(self) -> None:
        if self.pool is not None:
            # after the last chunk the workers are idle: they are told to exit and do so on
            # their own (a process with JAX takes a while to exit), while the sweep merges
            # its output and returns; otherwise (an error, Ctrl-C) wait for them
            self.pool.shutdown(wait=not self.finished, cancel_futures=True)


class Dask:
    """`--engine dask`: a `LocalCluster` of `workers` processes, or `Client(scheduler)`."""

    def __init__(self, key: str, spec_bytes: bytes, workers: int, scheduler: str | None):
        self.key, self.spec_bytes = key, spec_bytes
        self.workers, self.scheduler = workers, scheduler
        self.client = self.cluster = None

    def open(self) -> None:
        try:
            from dask.distributed import Client, LocalCluster
        except ImportError:
            raise SweepError("--engine dask needs dask.distributed: pip install "
                             "'ddts-jax[dask]'") from None  # fmt: skip
        self.cache_dir = _cache_dir()  # shared by workers on this machine
        if self.scheduler is not None:
            try:
                self.client = Client(self.scheduler, timeout=SCHEDULER_TIMEOUT)
            except (OSError, TimeoutError, ValueError) as err:
                detail = " ".join(str(err).split()) or type(err).__name__
                raise SweepError(f"--scheduler {self.scheduler}: cannot reach the Dask "
                                 f"scheduler ({detail[:160]})") from None  # fmt: skip
        else:
            self.cluster = LocalCluster(
                n_workers=self.workers, threads_per_worker=1, processes=True,
                dashboard_address=None, silence_logs=logging.ERROR,
                env=dask_worker_env(self.workers),
            )  # fmt: skip
            self.client = Client(self.cluster)

    def map(self, pending, rows=None):
        from dask.distributed import as_completed

        futures = {}
        for i in pending:
            fut = self.client.submit(run_chunk_task, self.key, self.spec_bytes, i,
                                     self.cache_dir, rows and rows(i), pure=False,
                                     key=f"ddts-sweep-{self.key}-{i}")  # fmt: skip
            futures[fut.key] = (i, fut)
        for fut in as_completed([f for _, f in futures.values()]):
            index = futures[fut.key][0]
            result = fut.result()
            fut.release()
            yield index, result

    def close(self) -> None:
        if self.client is not None:
            self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_engine(engine: str, key: str, spec, spec_bytes: bytes, workers: int,
                scheduler: str | None):  # fmt: skip
    if engine not in ENGINES:
        raise SweepError(f"unknown engine {engine!r} (use one of {', '.join(ENGINES)})")
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise SweepError(f"--workers must be a positive integer, got {workers!r}")
    if scheduler is not None and engine != "dask":
        raise SweepError("--scheduler needs --engine dask")
    if engine == "dask":
        return Dask(key, spec_bytes, workers, scheduler)
    if workers == 1:
        return InProcess(key, spec, spec_bytes)
    # no more processes than chunks (each starts, imports and compiles before its first)
    return ProcessPool(key, spec_bytes, min(workers, max(1, spec.n_chunks)))

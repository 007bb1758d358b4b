"""The sections of `benchmarks/run.py`, one module each.

A section module defines `section(ctx: dict) -> dict`, which measures and returns the keys
it adds to results.json (`{"trajectory": {...}}`); `run.py`'s `SECTIONS` and
`SECTION_FUNCS` name it.  `ctx` holds `Bs` and `numba_Bs` (the batch sizes), `quick`,
`results` (what earlier sections measured) and `partial(update)` (merge `update` into the
results and write the JSON now, for long sections).  JAX runs only in worker processes:
`_harness.Worker(fn, wargs)` / `run_worker(fn, wargs)` start `benchmarks/worker.py`, which
imports `fn`'s module and calls `fn(wargs)`; so a worker function lives in a module (here or
`_problem.py`), never in a script run as `__main__`.  Shared pieces: `_harness.py` (worker
processes, timing summaries, machine record, JSON writing) and `_problem.py` (the
benchmarked problem, perturbations and baselines).  A section module imports those two and
its sibling modules, never `run.py` or `matched_accuracy.py` (tests/test_layout.py checks
that no import cycle exists).

- `compile` (`compile.py`, with `gradients.py`): first-call compile times; also writes the
  `gradients` key.
- `trajectory`, `batch`, `baselines`, `memory`, `sweep`: as named.
- `matched` (`matched.py`, workers in `_matched_workers.py`): throughput at matched
  accuracy; also the sections of `matched_accuracy.py`.
"""

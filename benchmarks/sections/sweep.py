"""Section `sweep`: `ddts sweep --accuracy` with two workers against its engine in the same
run, compile included (`benchmarks/sweep_bench.py`, `sweep_vs_engine`)."""

from __future__ import annotations

import sys

from _harness import HERE
from _problem import N_PAIR, T_BATCH


def section(ctx: dict) -> dict:
    """`ddts sweep --accuracy 1e-6 --workers 2` on n = 4096 samples of 2 s against the engine
    (`fixed_step_batch` in two pinned processes) in the same run, compile included
    (`benchmarks/sweep_bench.py`, `sweep_vs_engine`)."""
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    import sweep_bench

    n = 1024 if ctx.get("quick") else 4096
    return {"sweep": sweep_bench.sweep_vs_engine(n=n, t1=T_BATCH, workers=N_PAIR)}

"""Throughput at matched accuracy (issue 11): every method's leg-length error over 10 s and
its batched throughput over 2 s, so that methods are compared at equal error.

Sections (``--sections``, comma-separated; default all):

- ``accuracy``: one JAX worker; the reference is `simulate` with Dopri8 at rtol 1e-12 (1 kHz
  output, cubic-spline interpolated to other times); each method's worst leg-length error
  |l_p - l_p,ref| over 10 s of the default sine command, reference facility, at its own
  output times (1 kHz for diffrax, every step end for the fixed-step loops).  Also the
  Numba RK4 (dt 3.6 ms, at its step ends) and DP5 (rtol 1e-6, 1 kHz dense output) baselines.
- ``throughput``: two JAX workers pinned one per core, B = 512 members each (the B = 1024
  perturbed batch of run.py split in halves), 2 s each; every method compiled in both
  workers first, then rounds of (each method on both workers at once) + Numba RK4 / DP5 on
  the same 1024 members with 2 threads, interleaved; medians.  SciPy RK45 (NumPy port),
  one 2 s run per core in two processes at once.
- ``xla``: A/B of XLA CPU flags on the lean RK4 loop (B = 512), one worker per flag set,
  compiled on both cores, then pinned to core 0 and run in interleaved rounds.

Writes benchmarks/matched_accuracy.json (``--out``), with the load average before and after
each section.  The parent never imports JAX.

The measurements are `sections/matched.py` (parent side) and `sections/_matched_workers.py`
(worker side); `run.py`'s `matched` section runs the throughput section from there.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

from _harness import HERE, log
from sections.matched import (
    ACC_METHODS,
    ROUNDS,
    TP_METHODS,
    load,
    sec_accuracy,
    sec_throughput,
    sec_xla,
)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sections", default="accuracy,throughput,xla")
    ap.add_argument("--rounds", type=int, default=ROUNDS)
    ap.add_argument("--only", default="", help="comma-separated method names (subset)")
    ap.add_argument("--out", default=str(HERE / "matched_accuracy.json"))
    args = ap.parse_args()
    out_path = Path(args.out)
    res = json.loads(out_path.read_text()) if out_path.exists() else {}
    res["meta"] = {
        "started": datetime.datetime.now(datetime.UTC).isoformat(),
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
        "load_average_start": load(),
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True,
                                 text=True, cwd=HERE).stdout.strip(),  # fmt: skip
        "argv": sys.argv[1:],
    }
    only = set(filter(None, args.only.split(",")))

    def pick(d):
        return {k: v for k, v in d.items() if not only or k in only}

    for sec in args.sections.split(","):
        t = time.perf_counter()
        la = load()
        try:
            if sec == "accuracy":
                sec_accuracy(res, pick(ACC_METHODS))
            elif sec == "throughput":
                sec_throughput(res, pick(TP_METHODS), args.rounds)
            elif sec == "xla":
                sec_xla(res, args.rounds)
            else:
                raise SystemExit(f"unknown section {sec}")
        finally:
            res.setdefault("section_load", {})[sec] = {
                "before": la, "after": load(), "wall_s": time.perf_counter() - t}  # fmt: skip
            out_path.write_text(json.dumps(res, indent=1))
        log(f"section {sec} done in {time.perf_counter() - t:.0f} s")


if __name__ == "__main__":
    main()

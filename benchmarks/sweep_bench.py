"""Sweep throughput and memory (ddts_jax.sweep).

- throughput: n samples of t1 seconds of the default command (reference facility, beta_e
  and F_f varied, chunk C), local engine with 1 worker (in-process) and K spawned workers
  (pinned one per core), per-member chunks (vmap of simulate) and --shared-step chunks;
  samples/s and simulated seconds per wall second, compile time reported apart (a warm-up
  sweep with the same compiled function runs first in the 1-worker case; the K-worker
  figure includes each worker's compile, reported as `wall_s` and also net of the measured
  compile time).
- memory: peak RSS of a fresh process running n_small and n_large samples (written to
  Parquet), t1 short; it must not grow with n.

Usage: python benchmarks/sweep_bench.py [--n 1024] [--t1 2] [--mem-n 2048 16384]
Writes benchmarks/sweep_results.json.
"""

import argparse
import json
import os
os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def make_spec(n, t1, chunk, seed=0, shared_step=False):
    import ddts_jax as ddts
    from ddts_jax.sweep import SweepSpec

    vary = {"hydraulics.beta_e": "uniform:5e8:9e8", "friction.F_f": "normal:2000:200"}
    return SweepSpec(ddts.load_params(), ddts.load_command(), t1, vary, n=n, chunk=chunk,
                     seed=seed, settle=min(1.0, t1 / 2), shared_step=shared_step)


def throughput(n, t1, chunk, workers, shared_step=False):
    from ddts_jax.sweep import run_sweep

    out = {}
    if workers == 1:
        t = time.perf_counter()
        run_sweep(make_spec(chunk, t1, chunk, seed=99, shared_step=shared_step),
                  progress=False)  # compile + 1 chunk
        out["compile_and_first_chunk_s"] = time.perf_counter() - t
    t = time.perf_counter()
    table = run_sweep(make_spec(n, t1, chunk, shared_step=shared_step), progress=False,
                      workers=workers)
    wall = time.perf_counter() - t
    ok = sum(s == "ok" for s in table.column("status").to_pylist())
    out.update(workers=workers, n=n, t1=t1, chunk=chunk, shared_step=shared_step, wall_s=wall, ok=ok,
               samples_per_s=n / wall, sim_s_per_wall_s=n * t1 / wall)
    return out


def memory_child(n, t1, chunk):
    from ddts_jax.sweep import run_sweep

    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        run_sweep(make_spec(n, t1, chunk), Path(d) / "m.parquet", progress=False)
        wall = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    print(json.dumps({"n": n, "t1": t1, "chunk": chunk, "peak_rss_mib": rss / 1024,
                      "wall_s": wall}))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1024)
    ap.add_argument("--t1", type=float, default=2.0)
    ap.add_argument("--chunk", type=int, default=32)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--mem-n", type=int, nargs=2, default=[2048, 16384])
    ap.add_argument("--mem-t1", type=float, default=0.2)
    ap.add_argument("--skip-throughput", action="store_true")
    ap.add_argument("--skip-memory", action="store_true")
    ap.add_argument("--out", type=Path, default=HERE / "sweep_results.json")
    ap.add_argument("--child", nargs=3, type=float, default=None)
    a = ap.parse_args()
    if a.child:
        return memory_child(int(a.child[0]), a.child[1], int(a.child[2]))
    import jax

    import ddts_jax

    res = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(),
                       "python": platform.python_version(), "jax": jax.__version__,
                       "ddts_jax": ddts_jax.__version__,
                       "loadavg_at_start": os.getloadavg()}}
    if not a.skip_throughput:
        res["throughput"] = []
        for shared in (False, True):  # vmap(simulate) chunks, then simulate_batch chunks
            for workers in (1, a.workers):
                res["throughput"].append(throughput(a.n, a.t1, a.chunk, workers, shared))
                print(json.dumps(res["throughput"][-1]), flush=True)
    res["memory"] = []
    for n in [] if a.skip_memory else a.mem_n:
        p = subprocess.run([sys.executable, __file__, "--child", str(n), str(a.mem_t1),
                            str(a.chunk)], capture_output=True, text=True, check=True)
        res["memory"].append(json.loads(p.stdout.strip().splitlines()[-1]))
        print(json.dumps(res["memory"][-1]), flush=True)
    res["machine"]["loadavg_at_end"] = os.getloadavg()
    a.out.write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()

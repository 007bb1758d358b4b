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
- vs_engine (`--vs-engine`, `sweep_vs_engine`): the fixed-step sweep (`accuracy`) against
  its own engine, `fixed_step_batch` at B = chunk in `workers` pinned single-thread
  processes timed after compile, for the same work (n samples of t1 s): how much of the
  engine's throughput a whole `run_sweep(..., workers=K)` keeps, worker start-up and
  compile included (warm compilation cache, and cold: a fresh empty DDTS_CACHE_DIR), with
  the chunk-completion timeline that says where the rest goes.

Usage: python benchmarks/sweep_bench.py [--n 1024] [--t1 2] [--mem-n 2048 16384]
       python benchmarks/sweep_bench.py --vs-engine [--vs-chunk 512 128] [--vs-adaptive]
Writes benchmarks/sweep_results.json (`--vs-engine`: only its key "vs_engine", keeping the
others).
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


def make_spec(n, t1, chunk, seed=0, shared_step=False, accuracy=None):
    import ddts_jax as ddts
    from ddts_jax.sweep import SweepSpec

    vary = {"hydraulics.beta_e": "uniform:5e8:9e8", "friction.F_f": "normal:2000:200"}
    return SweepSpec(ddts.load_params(), ddts.load_command(), t1, vary, n=n, chunk=chunk,
                     seed=seed, settle=min(1.0, t1 / 2), shared_step=shared_step,
                     accuracy=accuracy)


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


# --- sweep against its engine (--vs-engine) ---------------------------------------------


def _engine_child(a: dict) -> None:
    """One engine worker: pinned to core a["core"] with one XLA thread (set before JAX
    starts, as the sweep's workers are), compiles its engine, prints READY; on each GO runs
    its share of the chunks (every `workers`-th, as B-member calls) and prints DONE wall."""
    from ddts_jax.runtime._workers import WORKER_XLA_FLAGS, own_process_environment, pin_to_core

    os.environ.update(own_process_environment(WORKER_XLA_FLAGS))  # as the sweep's workers
    pinned = pin_to_core(a["core"])
    t = time.perf_counter()
    import jax

    jax.config.update("jax_enable_x64", True)
    import equinox as eqx
    import jax.numpy as jnp
    import numpy as np

    from ddts_jax.model._params import set_value
    from ddts_jax.solving._fixed_batch import fixed_step_batch
    from ddts_jax.solving._segments import sample_times
    from ddts_jax.sweep._chunk import _chunk_function

    t_import = time.perf_counter() - t
    spec = make_spec(a["n"], a["t1"], a["chunk"], seed=0, accuracy=a["accuracy"])
    params = jax.tree.map(jnp.asarray, spec.params)
    command = jax.tree.map(lambda x: jnp.asarray(x) if eqx.is_array_like(x) else x,
                           spec.command)  # fmt: skip
    table = spec.samples()
    mine = list(range(a["core_index"], spec.n_chunks, a["workers"]))
    chunks = []
    for i in mine:  # padded to B = chunk, as the sweep pads its last chunk
        v = table[slice(*spec.chunk_range(i))]
        chunks.append(jnp.asarray(np.concatenate([v, np.repeat(v[:1], spec.chunk - len(v), 0)])))
    kind = a["kind"]
    if kind == "adaptive":  # the adaptive sweep's engine: its chunk function, vmap(simulate)
        fn = _chunk_function(spec)
        run = lambda v: fn(params, command, v)  # noqa: E731
    else:
        ts = sample_times(0.0, float(spec.t1), float(spec.rate))
        dense = {"metric_times": ts} if kind == "fixed" else {}

        @jax.jit
        def engine(params, command, values):
            def with_values(row):
                p = params
                for j, key in enumerate(spec.keys):
                    p = set_value(p, key, row[j])
                return p

            r = fixed_step_batch(jax.vmap(with_values)(values), command, float(spec.t1),
                                 spec.fixed_step, method="tsit5", save_every=None,
                                 metrics=True, settle=float(spec.settle), **dense)  # fmt: skip
            return r.metrics, r.status, r.t_end

        run = lambda v: engine(params, command, v)  # noqa: E731
    t = time.perf_counter()
    jax.block_until_ready(run(chunks[0]))
    compile_s = time.perf_counter() - t
    print("READY " + json.dumps({"import_s": t_import, "compile_and_first_call_s": compile_s,
                                 "chunks": len(chunks), "pinned": pinned}), flush=True)  # fmt: skip
    for line in sys.stdin:
        if line.strip() == "GO":
            t = time.perf_counter()
            for v in chunks:
                jax.block_until_ready(run(v))
            print(f"DONE {time.perf_counter() - t:.6f}", flush=True)
        elif line.strip() == "EXIT":
            return


def _engine(n, t1, workers, chunk, accuracy, kind, rounds):
    """(a): `workers` engine processes, timed from GO to all DONE; the best of `rounds`."""
    import statistics

    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3")
    kids = []
    for k in range(workers):
        wargs = {"n": n, "t1": t1, "chunk": chunk, "accuracy": accuracy, "kind": kind,
                 "core": k, "core_index": k, "workers": workers}  # fmt: skip
        kids.append(subprocess.Popen([sys.executable, __file__, "--engine-child",
                                      json.dumps(wargs)], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE, text=True, env=env))  # fmt: skip

    def expect(kid, word):
        for line in kid.stdout:
            if line.startswith(word):
                return line[len(word):].strip()
        raise RuntimeError(f"engine worker ended before {word}")

    try:
        info = [json.loads(expect(k, "READY")) for k in kids]
        walls, own = [], []
        for _ in range(rounds):
            t = time.perf_counter()
            for k in kids:
                k.stdin.write("GO\n")
                k.stdin.flush()
            own.append([float(expect(k, "DONE")) for k in kids])
            walls.append(time.perf_counter() - t)
        for k in kids:
            k.stdin.write("EXIT\n")
            k.stdin.flush()
            k.wait(timeout=60)
    finally:
        for k in kids:
            if k.poll() is None:
                k.kill()
    wall = min(walls)
    # each process's own rate, its best round: their sum is what the processes deliver
    # when a busy core does not hold the others up (a sweep's workers take chunks as they
    # finish; this static split waits for the slowest)
    best = [min(r[i] for r in own) for i in range(workers)]
    capacity = sum(w["chunks"] * chunk * t1 / b for w, b in zip(info, best))
    return {"kind": kind, "B": chunk, "processes": workers, "walls_s": walls,
            "median_wall_s": statistics.median(walls), "wall_s": wall,
            "per_process_s": own, "sim_s_per_s": n * t1 / wall,
            "capacity_sim_s_per_s": capacity, "workers": info,
            "loadavg_after": os.getloadavg()}


def _sweep_child(a: dict) -> None:
    """(b): one `run_sweep` in this fresh process (its DDTS_CACHE_DIR from the parent), set
    up as the `ddts sweep` process is (its own environment and the cache on), timed around
    the call, with the time each chunk was stored."""
    import tempfile

    from ddts_jax.runtime._workers import own_process_environment

    os.environ.update(own_process_environment())  # before JAX, as `ddts` does
    import jax

    jax.config.update("jax_enable_x64", True)
    from ddts_jax.runtime._cache import CLI_MIN_COMPILE_TIME_S, enable_compilation_cache
    from ddts_jax.sweep import run_sweep

    enable_compilation_cache(min_compile_time_s=CLI_MIN_COMPILE_TIME_S)

    spec = make_spec(a["n"], a["t1"], a["chunk"], seed=a["seed"], accuracy=a["accuracy"])
    done = []
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        table = run_sweep(spec, Path(d) / "s.parquet", workers=a["workers"], progress=False,
                          on_chunk=lambda i: done.append(time.perf_counter() - t))  # fmt: skip
        wall = time.perf_counter() - t
    ok = sum(s == "ok" for s in table.column("status").to_pylist())
    print("RESULT " + json.dumps({"wall_s": wall, "ok": ok, "n": spec.n_samples,
                                  "chunks": spec.n_chunks, "chunk_done_s": done}))  # fmt: skip


def _sweep(n, t1, workers, chunk, accuracy, seed, cache_dir=None):
    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="3")
    if cache_dir is not None:
        env["DDTS_CACHE_DIR"] = str(cache_dir)
    wargs = {"n": n, "t1": t1, "workers": workers, "chunk": chunk, "accuracy": accuracy,
             "seed": seed}  # fmt: skip
    p = subprocess.run([sys.executable, __file__, "--sweep-child", json.dumps(wargs)],
                       capture_output=True, text=True, env=env, check=True)  # fmt: skip
    line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")][-1]
    out = json.loads(line[len("RESULT "):])
    out["sim_s_per_s"] = n * t1 / out["wall_s"]
    done = out["chunk_done_s"]
    out["first_chunk_done_s"] = done[0] if done else None
    return out


def sweep_vs_engine(n=4096, t1=2.0, workers=2, chunk=128, accuracy=1e-6, *, cold=True,
                    adaptive=False, adaptive_n=512, adaptive_chunk=None, adaptive_cold=False,
                    rounds=3, sweep_repeats=2) -> dict:
    """The fixed-step sweep's throughput against its engine's, in one run (module docs).

    (a) `fixed_step_batch` (metrics at the sweep's `rate` times, as the sweep's chunks
    take them; also at the step ends only, `engine_step_end`, for the cost of the dense
    output) at B = chunk in `workers` pinned processes, after compile, for n samples of
    t1 s; (b) `run_sweep(accuracy=...)` on n samples with `workers`, wall including worker
    start-up and compile with the compilation cache warm (a one-chunk sweep of the same
    definition runs first; the best of `sweep_repeats`), and cold (a fresh empty
    DDTS_CACHE_DIR) when `cold`.  `x_engine`: the sweep's sim-s/s over the engine's (its
    best of `rounds`, all processes started together and timed until the last is done);
    `x_engine_capacity`: over the sum of the engine processes' own rates (what they deliver
    when one core is busier than the other: the sweep's workers share the chunks out as they
    finish, the engine's fixed split waits for the slowest).  (c) with
    `adaptive`, the adaptive sweep (no accuracy) against its chunk function (vmap of
    `simulate`) on `adaptive_n` samples, in chunks of `adaptive_chunk` (default `chunk`),
    warm, and cold too with `adaptive_cold`.  Each measurement runs in fresh processes; this
    one never imports JAX.
    """
    import importlib.metadata
    import tempfile

    res = {"n": n, "t1": t1, "workers": workers, "chunk": chunk, "accuracy": accuracy,
           "loadavg_before": os.getloadavg(), "cpus": os.cpu_count(),
           "jax": importlib.metadata.version("jax"),
           "commit": subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True,
                                    text=True, cwd=HERE).stdout.strip()}  # fmt: skip
    t0 = time.perf_counter()
    res["engine"] = _engine(n, t1, workers, chunk, accuracy, "fixed", rounds)
    res["engine_step_end"] = _engine(n, t1, workers, chunk, accuracy, "fixed_step_end", rounds)
    _sweep(chunk, t1, workers, chunk, accuracy, seed=99)  # the chunk function into the cache
    runs = [_sweep(n, t1, workers, chunk, accuracy, seed=0) for _ in range(sweep_repeats)]
    res["sweep_warm"] = min(runs, key=lambda r: r["wall_s"])
    res["sweep_warm"]["walls_s"] = [r["wall_s"] for r in runs]
    res["sweep_warm"]["loadavg_after"] = os.getloadavg()
    if cold:
        with tempfile.TemporaryDirectory() as d:
            res["sweep_cold"] = _sweep(n, t1, workers, chunk, accuracy, seed=0, cache_dir=d)
        res["sweep_cold"]["loadavg_after"] = os.getloadavg()
    for key in ("sweep_warm", "sweep_cold") if cold else ("sweep_warm",):
        r = res[key]
        r["x_engine"] = r["sim_s_per_s"] / res["engine"]["sim_s_per_s"]
        r["x_engine_capacity"] = r["sim_s_per_s"] / res["engine"]["capacity_sim_s_per_s"]
    # the figure benchmarks/run.py tables against its target of 0.8: warm cache
    res["ratio_to_engine"] = res["sweep_warm"]["x_engine"]
    if adaptive:
        ac = chunk if adaptive_chunk is None else adaptive_chunk
        eng = _engine(adaptive_n, t1, workers, ac, None, "adaptive", 1)
        _sweep(ac, t1, workers, ac, None, seed=99)
        sw = _sweep(adaptive_n, t1, workers, ac, None, seed=0)
        sw["x_engine"] = sw["sim_s_per_s"] / eng["sim_s_per_s"]
        res["adaptive"] = {"n": adaptive_n, "chunk": ac, "engine": eng, "sweep_warm": sw,
                           "x_fixed_sweep": res["sweep_warm"]["sim_s_per_s"]
                           / sw["sim_s_per_s"]}  # fmt: skip
        if adaptive_cold:
            with tempfile.TemporaryDirectory() as d:
                sc = _sweep(adaptive_n, t1, workers, ac, None, seed=0, cache_dir=d)
            sc["x_engine"] = sc["sim_s_per_s"] / eng["sim_s_per_s"]
            sc["loadavg_after"] = os.getloadavg()
            res["adaptive"]["sweep_cold"] = sc
    else:
        res["adaptive"] = "skipped (run with --vs-adaptive: the adaptive engine and sweep " \
                          "take several minutes more)"  # fmt: skip
    res["wall_s"] = time.perf_counter() - t0
    res["loadavg_after"] = os.getloadavg()
    return res


def write_json_key(path: Path, key: str, value) -> None:
    """Set `key` of the JSON file at `path` (its other keys kept), atomically."""
    data = json.loads(path.read_text()) if path.exists() else {}
    data[key] = value
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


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
    ap.add_argument("--vs-engine", action="store_true",
                    help="run sweep_vs_engine for each --vs-chunk and write key vs_engine")
    ap.add_argument("--vs-n", type=int, default=4096)
    ap.add_argument("--vs-t1", type=float, default=2.0)
    ap.add_argument("--vs-workers", type=int, default=2)
    ap.add_argument("--vs-chunk", type=int, nargs="+", default=[512])
    ap.add_argument("--vs-accuracy", type=float, default=1e-6)
    ap.add_argument("--vs-no-cold", action="store_true")
    ap.add_argument("--vs-adaptive", action="store_true")
    ap.add_argument("--engine-child", default=None)
    ap.add_argument("--sweep-child", default=None)
    a = ap.parse_args()
    if a.child:
        return memory_child(int(a.child[0]), a.child[1], int(a.child[2]))
    if a.engine_child:
        return _engine_child(json.loads(a.engine_child))
    if a.sweep_child:
        return _sweep_child(json.loads(a.sweep_child))
    if a.vs_engine:
        path = a.out
        old = json.loads(path.read_text()).get("vs_engine", {}) if path.exists() else {}
        runs = old if isinstance(old, dict) else {}
        for chunk in a.vs_chunk:
            r = sweep_vs_engine(a.vs_n, a.vs_t1, a.vs_workers, chunk, a.vs_accuracy,
                                cold=not a.vs_no_cold, adaptive=a.vs_adaptive)  # fmt: skip
            runs[f"chunk_{chunk}"] = r
            print(json.dumps({k: v for k, v in r.items() if k not in ("engine", "engine_step_end")}
                             , default=str)[:2000], flush=True)  # fmt: skip
            write_json_key(path, "vs_engine", runs)
        return None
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

"""Section `batch`: `jax.vmap(simulate)` and `simulate_batch` throughput for B perturbed
facilities of 2 s each, in one process and in two processes pinned one per core
(`measure_batch`, also used by the `memory` section)."""

from __future__ import annotations

import os
import statistics
import sys
import time

from _harness import Worker, emit, log, maxrss_kib, summary
from _problem import (
    N_PAIR,
    PAIR_XLA_FLAGS,
    PERTURB_AMPL,
    PERTURB_KEYS,
    RATE_BATCH,
    SEED,
    T_BATCH,
    jax_setup,
    perturbation_factors,
    perturbed,
    repeats_for,
    warmup_for,
)


def w_batch(a: dict) -> None:
    """Members [lo, hi) of the B-member perturbed batch under jit(vmap(simulate)), or with
    `engine = "shared"` under jit(simulate_batch) (one shared step for the members).

    Compiles ahead of time (trace and XLA compile timed apart), optionally runs once, prints
    READY, then runs once per GO line and answers DONE <seconds>, until EXIT."""
    if a.get("core") is not None:
        os.sched_setaffinity(0, {int(a["core"])})
    jax, d, t_import = jax_setup()
    import jax.numpy as jnp
    import numpy as np

    rss_import = maxrss_kib()
    B, lo, hi = a["B"], a["lo"], a["hi"]
    f = jnp.asarray(perturbation_factors(B)[lo:hi])
    params, command = d.load_params(), d.load_command()

    def one(p, c, fi):
        return d.simulate(perturbed(d, p, fi), c, T_BATCH, throw=False, rate=RATE_BATCH)

    def shared(p, c, fs):
        ps = jax.vmap(lambda fi: perturbed(d, p, fi))(fs)
        return d.simulate_batch(ps, c, T_BATCH, rate=RATE_BATCH)

    engine = a.get("engine", "vmap")
    fn = jax.jit(shared) if engine == "shared" else jax.jit(jax.vmap(one, in_axes=(None, None, 0)))
    t = time.perf_counter()
    lowered = fn.lower(params, command, f)
    t_trace = time.perf_counter() - t
    t = time.perf_counter()
    compiled = lowered.compile()
    t_compile = time.perf_counter() - t
    print(f"members {lo}:{hi} compiled (trace {t_trace:.1f} s, XLA {t_compile:.1f} s)", flush=True)
    out = None
    if a.get("warmup"):
        out = jax.block_until_ready(compiled(params, command, f))
    print("READY", flush=True)
    walls, cpus = [], []
    for line in sys.stdin:
        cmd = line.strip()
        if cmd == "GO":
            out = None  # free the previous outputs first: peak memory is one batch's
            t, c = time.perf_counter(), time.process_time()
            out = jax.block_until_ready(compiled(params, command, f))
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c)
            print(f"DONE {walls[-1]:.6f}", flush=True)
        elif cmd == "EXIT":
            break
    if out is None:
        emit("batch", {"error": "never ran"})
        return
    leaves = jax.tree.leaves(out)
    n_members = hi - lo
    n_samples = int(out.t.shape[-1])
    channels = sum(
        int(np.prod(x.shape[2:]))
        for x in leaves
        if x.dtype == jnp.float64 and x.ndim >= 2 and x.shape[1] == n_samples
    )
    steps = np.asarray(out.stats["num_steps"])
    status = np.asarray(out.status)
    emit(
        "batch",
        {
            "B": B,
            "lo": lo,
            "hi": hi,
            "engine": engine,
            "core": a.get("core"),
            "affinity": sorted(os.sched_getaffinity(0)),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
            "import_s": t_import,
            "trace_s": t_trace,
            "compile_s": t_compile,
            "warmup": bool(a.get("warmup")),
            "wall_s": walls,
            "cpu_s": cpus,
            "steps_sum": int(steps.sum()),
            "steps_min": int(steps.min()),
            "steps_max": int(steps.max()),
            "status_ok": int(np.sum(status == 0)),
            "status_counts": {
                str(int(k)): int(v)
                for k, v in zip(*np.unique(status, return_counts=True), strict=True)
            },
            "n_samples": n_samples,
            "float64_channels": channels,
            "output_bytes_formula": n_members * n_samples * channels * 8,
            "output_bytes_actual": int(sum(x.nbytes for x in leaves)),
            "maxrss_after_import_kib": rss_import,
            "maxrss_self_kib": maxrss_kib(),
        },
    )


def measure_batch(B: int, processes: int, engine: str = "vmap") -> dict:
    """Throughput of a B-member batch: one process (all cores, default threading, run through
    the rusage wrapper) or `processes` processes pinned one per core, B/processes each.

    Timed in the parent from the GO sent to all workers (all compiled and ready) to the last
    DONE."""
    reps, warm = repeats_for(B), warmup_for(B)
    if processes == 1:
        workers = [
            Worker(
                w_batch,
                {"B": B, "lo": 0, "hi": B, "warmup": warm, "engine": engine},
                label=f"1 proc B={B} {engine}",
                wrap=True,
            )
        ]
        cores = None
    else:
        cores = sorted(os.sched_getaffinity(0))[:processes]
        bounds = [B * k // processes for k in range(processes + 1)]
        workers = [
            Worker(
                w_batch,
                {"B": B, "lo": bounds[k], "hi": bounds[k + 1], "warmup": warm, "core": cores[k],
                 "engine": engine},
                label=f"{processes} proc B={B} {engine} #{k}",
                env={"XLA_FLAGS": PAIR_XLA_FLAGS},
            )
            for k in range(processes)
        ]
    try:
        for w in workers:
            w.expect("READY")
        walls = []
        for _ in range(reps):
            t = time.perf_counter()
            for w in workers:
                w.send("GO")
            for w in workers:
                w.expect("DONE")
            walls.append(time.perf_counter() - t)
        for w in workers:
            w.close()
    except BaseException:
        for w in workers:
            w.kill()
        raise
    kids = [w.results["batch"] for w in workers]
    med = statistics.median(walls)
    out = {
        "B": B,
        "engine": engine,
        "processes": processes,
        "cores": cores,
        "members_per_process": [k["hi"] - k["lo"] for k in kids],
        "repeats": reps,
        "warmup": warm,
        "wall_s": summary(walls),
        "sim_s_per_s": B * T_BATCH / med,
        "sim_s_per_s_best": B * T_BATCH / min(walls),
        "process_wall_s": [k["wall_s"] for k in kids],  # each worker's own timing
        "trace_s": [k["trace_s"] for k in kids],
        "compile_s": [k["compile_s"] for k in kids],
        "cpu_over_wall": sum(statistics.median(k["cpu_s"]) for k in kids) / med,
        "steps_min": min(k["steps_min"] for k in kids),
        "steps_max": max(k["steps_max"] for k in kids),
        "steps_sum": sum(k["steps_sum"] for k in kids),
        "status_ok": sum(k["status_ok"] for k in kids),
        "n_samples": kids[0]["n_samples"],
        "float64_channels": kids[0]["float64_channels"],
        "output_bytes_formula": sum(k["output_bytes_formula"] for k in kids),
        "output_bytes_actual": sum(k["output_bytes_actual"] for k in kids),
        "maxrss_self_kib": [k["maxrss_self_kib"] for k in kids],
        "maxrss_after_import_kib": [k["maxrss_after_import_kib"] for k in kids],
        "xla_flags": [k["xla_flags"] for k in kids],
    }
    if processes == 1:
        out["ru_maxrss_children_kib"] = workers[0].results["rusage"]["ru_maxrss_children_kib"]
    return out


def section(ctx: dict) -> dict:
    single, multi, shared_single, shared_multi = {}, {}, {}, {}
    res = {
        "batch": {
            "t1": T_BATCH,
            "rate": RATE_BATCH,
            "throw": False,
            "perturbed": list(PERTURB_KEYS),
            "amplitude": PERTURB_AMPL,
            "seed": SEED,
            "pair_xla_flags": PAIR_XLA_FLAGS,
            "single": single,
            "multi": multi,
            "shared_single": shared_single,
            "shared_multi": shared_multi,
        }
    }
    import numpy as np

    F = perturbation_factors(max(ctx["Bs"]))
    res["batch"]["members_distinct"] = len(np.unique(F, axis=0)) == len(F)
    n_cores = len(os.sched_getaffinity(0))
    for B in ctx["Bs"]:
        log(f"batch: B={B}, one process ({repeats_for(B)} repeats)")
        single[str(B)] = r = measure_batch(B, 1)
        log(
            f"batch: B={B} one process: {r['sim_s_per_s']:.1f} sim-s/s "
            f"(wall {r['wall_s']['median']:.3f} s, compile {r['compile_s'][0]:.1f} s, "
            f"steps {r['steps_min']}-{r['steps_max']}, ok {r['status_ok']}/{B})"
        )
        ctx["partial"](res)
        if B < N_PAIR:
            continue
        if n_cores < N_PAIR:
            multi[str(B)] = {"skipped": f"only {n_cores} core(s) available"}
            continue
        log(f"batch: B={B}, {N_PAIR} pinned processes")
        multi[str(B)] = r = measure_batch(B, N_PAIR)
        log(
            f"batch: B={B} {N_PAIR} processes: {r['sim_s_per_s']:.1f} sim-s/s "
            f"(wall {r['wall_s']['median']:.3f} s, ok {r['status_ok']}/{B})"
        )
        # Same members, so the same steps up to rounding (XLA vectorises B and B/2 apart).
        r["steps_sum_minus_single"] = r["steps_sum"] - single[str(B)]["steps_sum"]
        ctx["partial"](res)
    # simulate_batch: the same members as one system with one shared step
    for B in ctx["Bs"]:
        if B < N_PAIR:
            continue
        for procs, store in ((1, shared_single), (N_PAIR, shared_multi)):
            if procs > 1 and n_cores < N_PAIR:
                store[str(B)] = {"skipped": f"only {n_cores} core(s) available"}
                continue
            log(f"batch: B={B}, simulate_batch (shared step), {procs} process(es)")
            store[str(B)] = r = measure_batch(B, procs, engine="shared")
            log(
                f"batch: B={B} simulate_batch {procs} proc: {r['sim_s_per_s']:.1f} sim-s/s "
                f"(wall {r['wall_s']['median']:.3f} s, shared steps {r['steps_max']}, "
                f"ok {r['status_ok']}/{B})"
            )
            ctx["partial"](res)
    return res

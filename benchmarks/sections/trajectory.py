"""Section `trajectory`: one 10 s trajectory after compile (median/min/max of repeats, steps,
real-time factor): default settings, pinned to one core, with single-kernel loops (the
CLI's setting), and the lean fixed-step loop on one member; Numba's single trajectories are
in `baselines`."""

from __future__ import annotations

import os
import statistics
import time

from _harness import emit, log, run_worker, summary
from _problem import LEAN_DT, PAIR_XLA_FLAGS, T_TRAJ, jax_setup, solver_name


def w_trajectory(a: dict) -> None:
    """One 10 s trajectory (default rate 1000 Hz): compile, then >= 5 timed repeats.
    With `core`, the process is first pinned to that one core."""
    if a.get("core") is not None:
        os.sched_setaffinity(0, {int(a["core"])})
    jax, d, _ = jax_setup()
    params, command = d.load_params(), d.load_command()
    lean = a.get("lean")
    if lean:  # the fixed-step loop on one member, no outputs (as the Numba loops)
        pb = jax.tree.map(lambda x: x[None], params)
        run = jax.jit(lambda pb: d.fixed_step_batch(pb, command, T_TRAJ, lean["dt"],
                                                    method=lean["method"], save_every=None))
    t = time.perf_counter()
    sol = run(pb) if lean else d.simulate(params, command, T_TRAJ)
    jax.block_until_ready(sol)
    first = time.perf_counter() - t
    print(f"10 s trajectory first call {first:.2f} s", flush=True)
    runs = []
    for _ in range(a.get("repeats", 7)):
        t = time.perf_counter()
        sol = run(pb) if lean else d.simulate(params, command, T_TRAJ)
        jax.block_until_ready(sol)
        runs.append(time.perf_counter() - t)
    med = statistics.median(runs)
    if lean:
        emit("trajectory", {"t1": T_TRAJ, "lean": lean, "first_call_s": first,
                            "compile_s": first - med, "wall_s": summary(runs),
                            "steps": int(sol.n_steps), "status": int(sol.status[0]),
                            "xla_flags": os.environ.get("XLA_FLAGS", ""),
                            "affinity": sorted(os.sched_getaffinity(0))})  # fmt: skip
        return
    emit(
        "trajectory",
        {
            "t1": T_TRAJ,
            "rate": 1000.0,
            "first_call_s": first,
            "compile_s": first - med,
            "wall_s": summary(runs),
            "real_time_factor": T_TRAJ / med,
            "real_time_factor_best": T_TRAJ / min(runs),
            "steps": int(sol.stats["num_steps"]),
            "accepted_steps": int(sol.stats["num_accepted_steps"]),
            "rejected_steps": int(sol.stats["num_rejected_steps"]),
            "status": int(sol.status),
            "solver": solver_name(),
            "affinity": sorted(os.sched_getaffinity(0)),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
        },
    )


def section(ctx: dict) -> dict:
    log(f"trajectory: one {T_TRAJ:g} s run")
    r = run_worker(w_trajectory, {"repeats": 7}, label="trajectory")["trajectory"]
    log(
        f"trajectory: {r['wall_s']['median'] * 1e3:.1f} ms median "
        f"({r['wall_s']['min'] * 1e3:.1f}-{r['wall_s']['max'] * 1e3:.1f}), {r['steps']} steps, "
        f"real-time factor {r['real_time_factor']:.1f}"
    )
    # XLA's CPU runtime hands work between its threads inside every step when a buffer
    # exceeds 512 bytes (benchmarks/README.md); one core, one thread avoids the hand-offs.
    core = sorted(os.sched_getaffinity(0))[0]
    log(f"trajectory: the same, process pinned to core {core}")
    p = run_worker(w_trajectory, {"repeats": 7, "core": core}, label="trajectory pinned",
                   env={"XLA_FLAGS": PAIR_XLA_FLAGS})["trajectory"]  # fmt: skip
    log(f"trajectory pinned: {p['wall_s']['median'] * 1e3:.1f} ms median")
    r["pinned"] = p
    # `ddts simulate`'s setting for one trajectory: the solver loop as one XLA kernel
    # (ddts_jax/runtime/_workers.py, SINGLE_KERNEL_LOOPS), unpinned as `ddts simulate` runs
    from ddts_jax.runtime._workers import SINGLE_KERNEL_LOOPS

    for key, wargs in (("single_kernel", {}),
                       ("lean_tsit5_single_kernel", {"lean": {"method": "tsit5",
                                                              "dt": LEAN_DT["tsit5"]}}),
                       ("lean_rk4_single_kernel", {"lean": {"method": "rk4",
                                                            "dt": LEAN_DT["rk4"]}})):  # fmt: skip
        log(f"trajectory: {key}")
        q = run_worker(w_trajectory, {"repeats": 7, **wargs}, label=f"trajectory {key}",
                       env={"XLA_FLAGS": SINGLE_KERNEL_LOOPS})["trajectory"]  # fmt: skip
        log(f"trajectory {key}: {q['wall_s']['median'] * 1e3:.1f} ms median")
        r[key] = q
    return {"trajectory": r}

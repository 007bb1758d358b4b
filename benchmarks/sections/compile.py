"""Section `compile`: compile time of `simulate` (first call, t1 = 2 s) and of `jax.grad` of
a scalar loss through it, each in a fresh process; the gradient worker's timings are also
the `gradients` section of the results (`sections/gradients.py`)."""

from __future__ import annotations

import statistics
import time

from _harness import emit, log, run_worker, summary
from _problem import T_BATCH, jax_setup, solver_name

from .gradients import w_gradients


def w_compile_forward(a: dict) -> None:
    """Fresh process: first call of `simulate(params, command, t1=2)`, then steady runs."""
    jax, d, t_import = jax_setup()
    params, command = d.load_params(), d.load_command()
    t = time.perf_counter()
    sol = d.simulate(params, command, T_BATCH)
    jax.block_until_ready(sol)
    first = time.perf_counter() - t
    print(f"simulate first call (t1={T_BATCH:g} s): {first:.2f} s", flush=True)
    runs = []
    for _ in range(5):
        t = time.perf_counter()
        sol = d.simulate(params, command, T_BATCH)
        jax.block_until_ready(sol)
        runs.append(time.perf_counter() - t)
    med = statistics.median(runs)
    emit(
        "compile_forward",
        {
            "import_s": t_import,
            "t1": T_BATCH,
            "rate": 1000.0,
            "first_call_s": first,
            "run_s": summary(runs),
            "compile_s": first - med,
            "steps": int(sol.stats["num_steps"]),
            "solver": solver_name(),
            "jax_backend": jax.default_backend(),
        },
    )


def section(ctx: dict) -> dict:
    log("compile: simulate first call in a fresh process")
    fwd = run_worker(w_compile_forward, label="compile")["compile_forward"]
    log(
        f"compile: simulate first call {fwd['first_call_s']:.2f} s "
        f"(compile ~{fwd['compile_s']:.2f} s, run {fwd['run_s']['median'] * 1e3:.1f} ms)"
    )
    log("compile: jax.grad first call in a fresh process, then gradient / Jacobian timings")
    g = run_worker(w_gradients, {"repeats": 5}, label="gradients")["gradients"]
    log(
        f"compile: jax.grad first call {g['first_call_s']['grad']:.1f} s; grad/forward "
        f"{g['grad_over_forward']:.2f}, jacfwd/forward {g['jacfwd_over_forward']:.2f}"
    )
    grad_compile = {
        "first_call_s": g["first_call_s"]["grad"],
        "compile_s": g["compile_s"]["grad"],
        "run_s": g["wall_s"]["grad"],
        "loss": "mean((l_p - l_c)^2), t1 = 2 s, 20 parameters",
    }
    return {"compile": {"simulate": fwd, "grad": grad_compile}, "gradients": g}

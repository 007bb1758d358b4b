#!/usr/bin/env python
"""Throughput benchmark of ddts_jax against the NumPy/SciPy and Numba baselines.

    python benchmarks/run.py [--quick] [--out benchmarks/results.json]
                             [--plot benchmarks/throughput.png] [--only SECTION,...]

On the default facility (`ddts_jax.load_params()`) and sine command (`ddts_jax.load_command()`)
it measures, each section in its own function:

1. `compile`: compile time of `simulate` (first call, t1 = 2 s) and of `jax.grad` of a scalar
   loss through it, each in a fresh process; and (same process as the grad) the cost of
   `jax.grad` and of the forward-mode Jacobian (`jax.jacfwd`, `diffrax.ForwardMode()`)
   with respect to 20 parameters, relative to one forward solve.
2. `trajectory`: one 10 s trajectory after compile (median/min/max of repeats, steps,
   real-time factor): default settings, pinned to one core, with single-kernel loops (the
   CLI's setting), and the lean fixed-step loop on one member; Numba's single trajectories
   are in `baselines`.
3. `batch`: `jax.vmap` throughput for B perturbed facilities of 2 s each, in one process
   and in two processes pinned one per core.
4. `baselines`: SciPy `solve_ivp` (RK45, LSODA) on the NumPy port, and the Numba DP5 / RK4
   batch drivers (`prange` on all cores) at the same B with the same perturbations.
5. `matched`: throughput at matched accuracy (1e-6 m over 10 s): the lean fixed-step loop
   and `simulate_batch` against Numba RK4 / DP5 and SciPy on the same two cores
   (`matched_accuracy.py`'s throughput section, run from here).
6. `sweep`: `ddts sweep --accuracy` with two workers against its engine in the same run,
   compile included (`sweep_bench.py`, `sweep_vs_engine`).
7. `memory`: peak RSS of the largest batch (B = 4096; 256 with --quick), from
   `getrusage(RUSAGE_CHILDREN)` of a wrapper process, and the size of the saved outputs.

Every JAX measurement runs in a fresh worker process (this script re-invoked with
`--worker`), so compile times are first calls, one measurement never warms another's
caches, and the parent (which runs SciPy and Numba) never imports JAX.  Results are merged
into one dict and written atomically to `--out` after every section (`"complete": false`
until the end), then the plot and a table (`benchmarks/report.py`) are produced.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import platform
import queue
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
BASELINES = HERE / "baselines"

# ----------------------------------------------------------------------------- configuration
T_BATCH = 2.0  # s simulated per batch member (and for compile / gradient / baselines)
T_TRAJ = 10.0  # s simulated by the single-trajectory timing
RATE_BATCH = 100.0  # Hz output rate in the batch runs (fewer saved samples)
RTOL = 1e-6  # simulate's default; baselines use the same rtol, atol = rtol * typical scale
RK4_DT = 3.6e-3  # Numba RK4 step (performance-notes: within 1e-6 m of a tight reference)
#: the fixed steps of ddts_jax's lean loop that keep the leg lengths within 1e-6 m over 10 s
#: (ddts_jax.step_for_accuracy; measured in benchmarks/matched_accuracy.json)
LEAN_DT = {"tsit5": 5.5e-3, "rk4": 3.6e-3}
PERTURB_KEYS = ("hydraulics.beta_e", "hydraulics.K_c", "friction.F_f", "table.m_T")
PERTURB_NUMBA = ("I_BE", "I_KC", "I_FF", "I_MT")  # numba_model packed indices, same order
PERTURB_AMPL = 0.05  # each member's value x (1 + 0.05 * uniform(-1, 1))
SEED = 20240611
#: the 20 parameters of the gradient / Jacobian timings (raw values, SI units).
GRAD_KEYS = (
    "hydraulics.beta_e",
    "hydraulics.A_1",
    "hydraulics.A_2",
    "hydraulics.V_01",
    "hydraulics.V_02",
    "hydraulics.K_c",
    "hydraulics.C_p",
    "friction.B_p",
    "friction.F_f",
    "friction.v_bw",
    "servo.K_f",
    "servo.K_rc",
    "servo.K_r",
    "servo.K_g",
    "servo.K_pf",
    "servo.omega_v",
    "table.m_T",
    "table.I_xx",
    "table.I_yy",
    "table.I_zz",
)
B_FULL = (1, 16, 256, 1024, 4096)
B_QUICK = (1, 16, 256)
NUMBA_B_FULL = (16, 256, 1024, 4096)

def _worker_flags() -> str:
    """The flags of the sweep's pinned workers (ddts_jax/_workers.py, which this measurement
    justifies), read from the file so that this parent process never imports jax."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "ddts_jax" / "_workers.py"
    spec = importlib.util.spec_from_file_location("_ddts_workers", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.WORKER_XLA_FLAGS


#: flags of the pinned one-core worker processes (set before they import jax).
PAIR_XLA_FLAGS = _worker_flags()
N_PAIR = 2  # processes in the one-process-per-core measurement
WORKER_TIMEOUT = 1800.0  # s, any single worker wait (compile of a 4096 batch included)
SECTIONS = ("compile", "trajectory", "batch", "baselines", "matched", "sweep", "memory")


def repeats_for(B: int) -> int:
    """Timed repeats per batch size (fewer for the long runs)."""
    return 5 if B <= 16 else 3 if B <= 256 else 2 if B <= 1024 else 1


def warmup_for(B: int) -> bool:
    """An untimed run after compile for the cheap batch sizes."""
    return B <= 256


def perturbation_factors(B: int):
    """(B, 4) factors 1 + 0.05 U(-1, 1), seeded; rows are a prefix of any larger B's."""
    import numpy as np

    rng = np.random.default_rng(SEED)
    return 1.0 + PERTURB_AMPL * rng.uniform(-1.0, 1.0, size=(B, len(PERTURB_KEYS)))


def summary(xs: list[float]) -> dict:
    return {
        "median": statistics.median(xs),
        "min": min(xs),
        "max": max(xs),
        "n": len(xs),
        "all": list(xs),
    }


_T0 = time.perf_counter()


def log(msg: str) -> None:
    print(f"[{time.perf_counter() - _T0:7.1f} s] {msg}", flush=True)


# ============================================================================= worker side
# Everything below `w_*` runs in a child process (`run.py --worker NAME --wargs JSON`).  A
# worker writes progress lines to stdout, `RESULT <tag> <json>` with its numbers, and in the
# batch protocol `READY` / `DONE <seconds>` while it reads `GO` / `EXIT` from stdin.


def emit(tag: str, obj) -> None:
    print(f"RESULT {tag} {json.dumps(obj)}", flush=True)


def _maxrss_kib() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def _jax_setup():
    t = time.perf_counter()
    import jax

    try:  # no persistent compilation cache: every compile time is a real compile
        jax.config.update("jax_enable_compilation_cache", False)
    except Exception:  # noqa: BLE001 - option absent in some versions
        pass
    import ddts_jax as d

    return jax, d, time.perf_counter() - t


def _perturbed(d, params, f):
    for i, key in enumerate(PERTURB_KEYS):
        params = d.set_value(params, key, d.get_value(params, key) * f[i])
    return params


def _solver_name() -> str:
    try:
        from ddts_jax._simulate import default_solver

        return type(default_solver()).__name__
    except Exception:  # noqa: BLE001
        return "simulate default"


def w_compile_forward(a: dict) -> None:
    """Fresh process: first call of `simulate(params, command, t1=2)`, then steady runs."""
    jax, d, t_import = _jax_setup()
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
            "solver": _solver_name(),
            "jax_backend": jax.default_backend(),
        },
    )


def w_trajectory(a: dict) -> None:
    """One 10 s trajectory (default rate 1000 Hz): compile, then >= 5 timed repeats.
    With `core`, the process is first pinned to that one core."""
    if a.get("core") is not None:
        os.sched_setaffinity(0, {int(a["core"])})
    jax, d, _ = _jax_setup()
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
            "solver": _solver_name(),
            "affinity": sorted(os.sched_getaffinity(0)),
            "xla_flags": os.environ.get("XLA_FLAGS", ""),
        },
    )


def w_gradients(a: dict) -> None:
    """Fresh process.  First: `jax.jit(jax.grad(loss))` first call (the grad compile time).
    Then the forward loss, the forward-mode Jacobian of the residuals and their timings."""
    jax, d, _ = _jax_setup()
    import diffrax
    import jax.numpy as jnp
    import numpy as np

    params, command = d.load_params(), d.load_command()
    theta0 = jnp.stack([jnp.asarray(d.get_value(params, k)) for k in GRAD_KEYS])

    def with_theta(theta, p):
        for i, key in enumerate(GRAD_KEYS):
            p = d.set_value(p, key, theta[i])
        return p

    def residuals(theta, p, c, adjoint=None):
        sol = d.simulate(with_theta(theta, p), c, T_BATCH, throw=False, adjoint=adjoint)
        return (sol.l_p - sol.l_c).reshape(-1)

    def loss(theta, p, c):
        return jnp.mean(residuals(theta, p, c) ** 2)

    def residuals_fwd(theta, p, c):
        return residuals(theta, p, c, adjoint=diffrax.ForwardMode())

    fns = {
        "grad": jax.jit(jax.grad(loss)),
        "forward": jax.jit(loss),
        "jacfwd": jax.jit(jax.jacfwd(residuals_fwd)),
        "forward_fwdmode": jax.jit(residuals_fwd),
    }
    first, out = {}, {}
    for name in ("grad", "forward", "jacfwd", "forward_fwdmode"):
        t = time.perf_counter()
        out[name] = jax.block_until_ready(fns[name](theta0, params, command))
        first[name] = time.perf_counter() - t
        print(f"{name}: first call {first[name]:.2f} s", flush=True)
    runs = {k: [] for k in fns}
    for _ in range(a.get("repeats", 5)):
        for name, fn in fns.items():
            t = time.perf_counter()
            jax.block_until_ready(fn(theta0, params, command))
            runs[name].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in runs.items()}
    g = np.asarray(out["grad"])
    J = np.asarray(out["jacfwd"])
    r = np.asarray(out["forward_fwdmode"])
    g_from_J = 2.0 / r.size * (J.T @ r)  # d mean(r^2) / d theta from the Jacobian
    emit(
        "gradients",
        {
            "keys": list(GRAD_KEYS),
            "t1": T_BATCH,
            "rate": 1000.0,
            "n_residuals": int(r.size),
            "jacobian_shape": list(J.shape),
            "loss": float(np.mean(r**2)),
            "first_call_s": first,
            "compile_s": {k: first[k] - med[k] for k in fns},
            "wall_s": {k: summary(v) for k, v in runs.items()},
            "grad_over_forward": med["grad"] / med["forward"],
            "jacfwd_over_forward": med["jacfwd"] / med["forward"],
            "jacfwd_over_forward_fwdmode": med["jacfwd"] / med["forward_fwdmode"],
            "grad_finite": bool(np.all(np.isfinite(g))),
            "jacobian_finite": bool(np.all(np.isfinite(J))),
            "grad_vs_jacobian_rel_diff": float(np.linalg.norm(g - g_from_J) / np.linalg.norm(g)),
        },
    )


def w_batch(a: dict) -> None:
    """Members [lo, hi) of the B-member perturbed batch under jit(vmap(simulate)), or with
    `engine = "shared"` under jit(simulate_batch) (one shared step for the members).

    Compiles ahead of time (trace and XLA compile timed apart), optionally runs once, prints
    READY, then runs once per GO line and answers DONE <seconds>, until EXIT."""
    if a.get("core") is not None:
        os.sched_setaffinity(0, {int(a["core"])})
    jax, d, t_import = _jax_setup()
    import jax.numpy as jnp
    import numpy as np

    rss_import = _maxrss_kib()
    B, lo, hi = a["B"], a["lo"], a["hi"]
    f = jnp.asarray(perturbation_factors(B)[lo:hi])
    params, command = d.load_params(), d.load_command()

    def one(p, c, fi):
        return d.simulate(_perturbed(d, p, fi), c, T_BATCH, throw=False, rate=RATE_BATCH)

    def shared(p, c, fs):
        ps = jax.vmap(lambda fi: _perturbed(d, p, fi))(fs)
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
            "maxrss_self_kib": _maxrss_kib(),
        },
    )


def w_y0(a: dict) -> None:
    """The closed-loop equilibrium initial state of each perturbed member, flat 90-vectors
    (for the Numba baselines, so that every implementation solves the same problems)."""
    jax, d, _ = _jax_setup()
    import numpy as np

    params, command = d.load_params(), d.load_command()
    f = perturbation_factors(a["B"])
    y0 = jax.jit(
        jax.vmap(lambda fi: d.initial_state(_perturbed(d, params, fi), command).to_flat())
    )(f)
    np.save(a["path"], np.asarray(y0))
    emit("y0", {"shape": list(y0.shape)})


def w_rusage_wrap(a: dict) -> None:
    """Run `argv` as a child (stdin/stdout passed through), then report its peak RSS."""
    import resource
    import signal

    child = subprocess.Popen(a["argv"])
    signal.signal(signal.SIGTERM, lambda *_: child.terminate())
    rc = child.wait()
    emit(
        "rusage",
        {
            "ru_maxrss_children_kib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
            "rc": rc,
        },
    )
    sys.exit(rc)


WORKERS = {
    "compile_forward": w_compile_forward,
    "trajectory": w_trajectory,
    "gradients": w_gradients,
    "batch": w_batch,
    "y0": w_y0,
    "rusage_wrap": w_rusage_wrap,
}


# ============================================================================= parent side
class Worker:
    """A worker process; a reader thread collects RESULT lines and protocol events."""

    def __init__(
        self, name: str, wargs: dict, *, label: str, env: dict | None = None, wrap: bool = False
    ):
        argv = [
            sys.executable,
            str(Path(__file__).resolve()),
            "--worker",
            name,
            "--wargs",
            json.dumps(wargs),
        ]
        if wrap:
            argv = [
                sys.executable,
                str(Path(__file__).resolve()),
                "--worker",
                "rusage_wrap",
                "--wargs",
                json.dumps({"argv": argv}),
            ]
        full_env = dict(os.environ)
        full_env.update(env or {})
        self.label = label
        self.results: dict = {}
        self.events: queue.Queue = queue.Queue()
        self.proc = subprocess.Popen(
            argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1, env=full_env
        )
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            if line.startswith("RESULT "):
                _, tag, payload = line.split(" ", 2)
                self.results[tag] = json.loads(payload)
            elif line == "READY" or line.startswith("DONE "):
                self.events.put(line)
            elif line.strip():
                log(f"    [{self.label}] {line}")
        self.events.put(None)

    def expect(self, prefix: str, timeout: float = WORKER_TIMEOUT) -> str:
        deadline = time.monotonic() + timeout
        while True:
            try:
                ev = self.events.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise TimeoutError(f"{self.label}: no {prefix} within {timeout:.0f} s") from None
            if ev is None:
                raise RuntimeError(f"{self.label}: exited (rc {self.proc.wait()}) before {prefix}")
            if ev.startswith(prefix):
                return ev

    def send(self, text: str) -> None:
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def close(self, timeout: float = WORKER_TIMEOUT) -> dict:
        try:
            self.send("EXIT")
            self.proc.stdin.close()
        except (BrokenPipeError, OSError, ValueError):
            pass
        rc = self.proc.wait(timeout=timeout)
        self.thread.join(timeout=10)
        if rc != 0:
            raise RuntimeError(f"{self.label}: exit status {rc}")
        return self.results

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def run_worker(
    name: str,
    wargs: dict | None = None,
    *,
    label: str | None = None,
    timeout: float = WORKER_TIMEOUT,
    env: dict | None = None,
) -> dict:
    """Run a non-interactive worker to the end; its RESULT payloads by tag."""
    w = Worker(name, wargs or {}, label=label or name, env=env)
    try:
        return w.close(timeout)
    except BaseException:
        w.kill()
        raise


def measure_batch(B: int, processes: int, engine: str = "vmap") -> dict:
    """Throughput of a B-member batch: one process (all cores, default threading, run through
    the rusage wrapper) or `processes` processes pinned one per core, B/processes each.

    Timed in the parent from the GO sent to all workers (all compiled and ready) to the last
    DONE."""
    reps, warm = repeats_for(B), warmup_for(B)
    if processes == 1:
        workers = [
            Worker(
                "batch",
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
                "batch",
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


# ----------------------------------------------------------------------------- sections
def sec_compile(ctx: dict) -> dict:
    log("compile: simulate first call in a fresh process")
    fwd = run_worker("compile_forward", label="compile")["compile_forward"]
    log(
        f"compile: simulate first call {fwd['first_call_s']:.2f} s "
        f"(compile ~{fwd['compile_s']:.2f} s, run {fwd['run_s']['median'] * 1e3:.1f} ms)"
    )
    log("compile: jax.grad first call in a fresh process, then gradient / Jacobian timings")
    g = run_worker("gradients", {"repeats": 5}, label="gradients")["gradients"]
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


def sec_trajectory(ctx: dict) -> dict:
    log(f"trajectory: one {T_TRAJ:g} s run")
    r = run_worker("trajectory", {"repeats": 7}, label="trajectory")["trajectory"]
    log(
        f"trajectory: {r['wall_s']['median'] * 1e3:.1f} ms median "
        f"({r['wall_s']['min'] * 1e3:.1f}-{r['wall_s']['max'] * 1e3:.1f}), {r['steps']} steps, "
        f"real-time factor {r['real_time_factor']:.1f}"
    )
    # XLA's CPU runtime hands work between its threads inside every step when a buffer
    # exceeds 512 bytes (benchmarks/README.md); one core, one thread avoids the hand-offs.
    core = sorted(os.sched_getaffinity(0))[0]
    log(f"trajectory: the same, process pinned to core {core}")
    p = run_worker("trajectory", {"repeats": 7, "core": core}, label="trajectory pinned",
                   env={"XLA_FLAGS": PAIR_XLA_FLAGS})["trajectory"]  # fmt: skip
    log(f"trajectory pinned: {p['wall_s']['median'] * 1e3:.1f} ms median")
    r["pinned"] = p
    # `ddts simulate`'s setting for one trajectory: the solver loop as one XLA kernel
    # (ddts_jax/_workers.py, SINGLE_KERNEL_LOOPS), unpinned as `ddts simulate` runs
    from ddts_jax._workers import SINGLE_KERNEL_LOOPS

    for key, wargs in (("single_kernel", {}),
                       ("lean_tsit5_single_kernel", {"lean": {"method": "tsit5",
                                                              "dt": LEAN_DT["tsit5"]}}),
                       ("lean_rk4_single_kernel", {"lean": {"method": "rk4",
                                                            "dt": LEAN_DT["rk4"]}})):  # fmt: skip
        log(f"trajectory: {key}")
        q = run_worker("trajectory", {"repeats": 7, **wargs}, label=f"trajectory {key}",
                       env={"XLA_FLAGS": SINGLE_KERNEL_LOOPS})["trajectory"]  # fmt: skip
        log(f"trajectory {key}: {q['wall_s']['median'] * 1e3:.1f} ms median")
        r[key] = q
    return {"trajectory": r}


def sec_batch(ctx: dict) -> dict:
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


def _baseline_problem():
    """numpy_model / numba_model on the same files as ddts_jax.load_params()/load_command()."""
    import importlib.util

    if str(BASELINES) not in sys.path:
        sys.path.insert(0, str(BASELINES))
    import numba_model as nb
    import numpy_model as nm

    spec = importlib.util.find_spec("ddts_jax")  # locates the package without importing it
    data = Path(list(spec.submodule_search_locations)[0]) / "data"
    P = nm.load_facility(data / "ddts_reference.toml")
    C = nm.load_command(data / "command_sine.toml")
    return nm, nb, P, C


def sec_baselines(ctx: dict) -> dict:
    import numpy as np
    from scipy.integrate import solve_ivp

    nm, nb, P, C = _baseline_problem()
    import numba

    scale = nm.typical_scale()
    out = {"scipy": {}, "numba": {"dp5": {}, "rk4": {}}}
    res = {"baselines": out}
    # SciPy on the NumPy port, unperturbed facility, from the closed-loop equilibrium.
    y0 = nm.rest_state(P, C, mode="equilibrium")
    for method in ("RK45", "LSODA"):
        log(f"baselines: SciPy solve_ivp {method}, {T_BATCH:g} s")
        t = time.perf_counter()
        sol = solve_ivp(
            lambda t, y: nm.vector_field(t, y, P, C),
            (0.0, T_BATCH),
            y0,
            method=method,
            rtol=RTOL,
            atol=RTOL * scale,
        )
        wall = time.perf_counter() - t
        out["scipy"][method] = r = {
            "wall_s": wall,
            "sim_s_per_s": T_BATCH / wall,
            "status": int(sol.status),
            "nfev": int(sol.nfev),
            "njev": int(sol.njev),
            "steps": len(sol.t) - 1,
            "rtol": RTOL,
            "atol": "1e-6 * typical_scale()",
        }
        log(
            f"baselines: SciPy {method}: {wall:.2f} s, {r['sim_s_per_s']:.2f} sim-s/s, "
            f"{r['steps']} steps, {r['nfev']} calls"
        )
        ctx["partial"](res)
    # Numba: the same perturbed members as the JAX batches, from the same initial states.
    Bs = ctx["numba_Bs"]
    Bmax = max(Bs)
    log(f"baselines: initial states of {Bmax} perturbed members (JAX worker)")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "y0.npy")
        run_worker("y0", {"B": Bmax, "path": path}, label="y0")
        Y0 = np.load(path)
    F = perturbation_factors(Bmax)
    P0 = dict(P)
    for key, fac in zip(("beta_e", "K_c", "F_f", "m_T"), F[0], strict=True):
        P0[key] = P[key] * fac
    out["numba"]["y0_check_max_dy_over_scale"] = float(
        np.max(np.abs(Y0[0] - nm.rest_state(P0, C, mode="equilibrium")) / scale)
    )  # member 0: ddts_jax.initial_state vs numpy_model.rest_state(mode="equilibrium")
    p = nb.pack_params(P, C)
    idx = [getattr(nb, name) for name in PERTURB_NUMBA]
    out["numba"].update(
        {
            "threads": numba.get_num_threads(),
            "rtol": RTOL,
            "rk4_dt": RK4_DT,
            "perturbed_indices": dict(zip(PERTURB_NUMBA, idx, strict=True)),
        }
    )
    t = time.perf_counter()
    nb.simulate_batch_dp5(np.tile(p, (2, 1)), Y0[:2], 0.01, RTOL)
    nb.simulate_batch_rk4(np.tile(p, (2, 1)), Y0[:2], 0.01, RK4_DT)
    out["numba"]["first_call_s"] = time.perf_counter() - t  # compile or cache load
    try:
        out["numba"]["threading_layer"] = numba.threading_layer()
    except Exception:  # noqa: BLE001
        pass
    # one 10 s trajectory of the unperturbed facility from the NumPy port's equilibrium
    # (a batch of one: one thread), against ddts_jax's `trajectory` section
    y_rest = np.ascontiguousarray(y0[None, :])
    for name, fn, arg in (("dp5", nb.simulate_batch_dp5, RTOL), ("rk4", nb.simulate_batch_rk4,
                                                                 RK4_DT)):  # fmt: skip
        walls = []
        for _ in range(7):
            t = time.perf_counter()
            Y, steps = fn(p[None, :], y_rest, T_TRAJ, arg)
            walls.append(time.perf_counter() - t)
        out["numba"].setdefault("trajectory", {})[name] = {
            "t1": T_TRAJ, "wall_s": summary(walls), "steps": int(steps[0]),
            "finite": bool(np.all(np.isfinite(Y)))}  # fmt: skip
        log(f"baselines: Numba {name} one {T_TRAJ:g} s trajectory: "
            f"{statistics.median(walls) * 1e3:.1f} ms ({int(steps[0])} steps)")  # fmt: skip
    for B in Bs:
        pb = np.tile(p, (B, 1))
        pb[:, idx] *= F[:B]
        yb = np.ascontiguousarray(Y0[:B])
        for name, fn, arg in (
            ("dp5", nb.simulate_batch_dp5, RTOL),
            ("rk4", nb.simulate_batch_rk4, RK4_DT),
        ):
            walls = []
            for _ in range(repeats_for(B)):
                t = time.perf_counter()
                Y, steps = fn(pb, yb, T_BATCH, arg)
                walls.append(time.perf_counter() - t)
            med = statistics.median(walls)
            out["numba"][name][str(B)] = r = {
                "B": B,
                "wall_s": summary(walls),
                "sim_s_per_s": B * T_BATCH / med,
                "sim_s_per_s_best": B * T_BATCH / min(walls),
                "steps_min": int(steps.min()),
                "steps_max": int(steps.max()),
                "all_finite": bool(np.all(np.isfinite(Y))),
            }
            log(
                f"baselines: Numba {name} B={B}: {r['sim_s_per_s']:.0f} sim-s/s "
                f"(wall {med:.3f} s, steps {r['steps_min']}-{r['steps_max']})"
            )
        ctx["partial"](res)
    return res


def sec_memory(ctx: dict) -> dict:
    B = max(ctx["Bs"])
    r = ctx["results"].get("batch", {}).get("single", {}).get(str(B))
    if not r or "ru_maxrss_children_kib" not in r:
        log(f"memory: B={B} not measured by the batch section; running it now")
        r = measure_batch(B, 1)
    m = {
        "B": B,
        "processes": 1,
        "ru_maxrss_children_kib": r["ru_maxrss_children_kib"],
        "maxrss_after_import_kib": r["maxrss_after_import_kib"][0],
        "n_samples": r["n_samples"],
        "float64_channels": r["float64_channels"],
        "output_bytes_formula": r["output_bytes_formula"],
        "output_bytes_actual": r["output_bytes_actual"],
        "formula": "B * n_samples * float64 channels * 8 bytes",
    }
    log(
        f"memory: B={B} peak RSS {m['ru_maxrss_children_kib'] / 2**20:.2f} GiB "
        f"(after import {m['maxrss_after_import_kib'] / 2**20:.2f} GiB), outputs "
        f"{m['output_bytes_formula'] / 2**20:.1f} MiB"
    )
    return {"memory": m}


def sec_matched(ctx: dict) -> dict:
    """Throughput at matched accuracy (issue 11): `benchmarks/matched_accuracy.py`'s
    throughput section (two pinned JAX processes of 512 members each, against Numba RK4 /
    DP5 on both cores and SciPy RK45 one process per core, in interleaved rounds)."""
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    import matched_accuracy as M

    res: dict = {}
    M.sec_throughput(res, M.TP_METHODS, M.ROUNDS)
    return {"matched": res["throughput"]}


def sec_sweep(ctx: dict) -> dict:
    """`ddts sweep --accuracy 1e-6 --workers 2` on n = 4096 samples of 2 s against the engine
    (`fixed_step_batch` in two pinned processes) in the same run, compile included
    (`benchmarks/sweep_bench.py`, `sweep_vs_engine`)."""
    if str(HERE) not in sys.path:
        sys.path.insert(0, str(HERE))
    import sweep_bench

    n = 1024 if ctx.get("quick") else 4096
    return {"sweep": sweep_bench.sweep_vs_engine(n=n, t1=T_BATCH, workers=N_PAIR)}


SECTION_FUNCS = {
    "compile": sec_compile,
    "trajectory": sec_trajectory,
    "batch": sec_batch,
    "baselines": sec_baselines,
    "matched": sec_matched,
    "sweep": sec_sweep,
    "memory": sec_memory,
}


def _median(d: dict | None) -> float | None:
    return d["wall_s"]["median"] if d and "wall_s" in d else None


def derive_targets(results: dict) -> dict:
    """Issue 11's targets, each a ratio measured in this run, with its target value."""
    out: dict = {}
    rows = results.get("matched", {}).get("rows", {})
    lean = [k for k in rows if k.startswith("lean") and "metrics" not in k]
    if lean:
        best = max(lean, key=lambda k: rows[k]["sim_s_per_s"])
        out["batched_matched_accuracy_vs_numba_rk4"] = {
            "method": best, "ratio": rows[best]["x_numba_rk4"], "target": 1.0, "aim": 2.0,
            "note": "1e-6 m over 10 s; one pinned process per core; Numba prange on both"}
        out["scipy_rk45_same_cores"] = {"method": best, "ratio":
                                        rows[best]["x_scipy_rk45_2proc"], "target": 1000.0}
    d = rows.get("diffrax_batch_I_rtol1e-6")
    if d:
        out["batched_default_tolerance_vs_numba_dp5"] = {
            "method": "simulate_batch rtol 1e-6", "ratio": d["x_numba_dp5"], "target": None}
    traj = results.get("trajectory", {})
    nbt = results.get("baselines", {}).get("numba", {}).get("trajectory", {})
    dp5, rk4 = _median(nbt.get("dp5")), _median(nbt.get("rk4"))
    if dp5:
        for key in ("single_kernel", "pinned"):
            w = _median(traj.get(key))
            if w:
                out[f"trajectory_{key}_vs_numba_dp5"] = {"ratio": w / dp5, "target": 5.0,
                                                         "aim": 2.0, "lower_is_better": True}
        w = _median(traj)
        if w:
            out["trajectory_default_settings_vs_numba_dp5"] = {
                "ratio": w / dp5, "target": 5.0, "aim": 2.0, "lower_is_better": True}
    if rk4:
        for key in ("lean_tsit5_single_kernel", "lean_rk4_single_kernel"):
            w = _median(traj.get(key))
            if w:
                out[f"trajectory_{key}_vs_numba_rk4"] = {"ratio": w / rk4, "target": None,
                                                         "lower_is_better": True}
    g = results.get("gradients")
    if g and "grad_over_forward" in g:
        out["grad_20_parameters_vs_forward"] = {"ratio": g["grad_over_forward"], "target": 4.0,
                                                "lower_is_better": True}
    sw = results.get("sweep", {})
    if "ratio_to_engine" in sw:
        out["sweep_vs_engine"] = {"ratio": sw["ratio_to_engine"], "target": 0.8}
    for row in out.values():
        t = row.get("target")
        if t is not None:
            row["met"] = row["ratio"] <= t if row.get("lower_is_better") else row["ratio"] >= t
    return out


def derive_ratios(results: dict) -> dict:
    """ddts_jax throughput over each baseline's, at each B (ratio > 1: ddts_jax faster)."""
    batch = results.get("batch", {})
    base = results.get("baselines", {})
    out = {}
    for mode in ("single", "multi"):
        for B, r in batch.get(mode, {}).items():
            if "sim_s_per_s" not in r:
                continue
            row = {}
            for m, s in base.get("scipy", {}).items():
                row[f"scipy_{m}"] = r["sim_s_per_s"] / s["sim_s_per_s"]
            for name in ("dp5", "rk4"):
                nbr = base.get("numba", {}).get(name, {}).get(B)
                if nbr:
                    row[f"numba_{name}"] = r["sim_s_per_s"] / nbr["sim_s_per_s"]
            out.setdefault(mode, {})[B] = row
    return out


def machine_info() -> dict:
    from importlib import metadata

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = int(line.split()[1])
    except OSError:
        pass
    versions = {"python": platform.python_version()}
    for pkg in (
        "jax",
        "jaxlib",
        "diffrax",
        "equinox",
        "optimistix",
        "numpy",
        "scipy",
        "numba",
        "llvmlite",
        "matplotlib",
        "ddts_jax",
    ):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    commit = None
    try:
        git = ["git", "-C", str(HERE.parent)]
        commit = (
            subprocess.run(
                git + ["rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
            ).stdout.strip()
            or None
        )
        dirty = subprocess.run(
            git + ["status", "--porcelain", "ddts_jax"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
        if commit and dirty:
            commit += " (ddts_jax/ modified)"
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_available": len(os.sched_getaffinity(0)),
        "mem_total_kib": mem,
        "platform": platform.platform(),
        "versions": versions,
        "git_commit": commit,
        "xla_flags_env": os.environ.get("XLA_FLAGS", ""),
        "numba_num_threads_env": os.environ.get("NUMBA_NUM_THREADS"),
    }


def write_json(path: Path, obj: dict) -> None:
    """Write atomically: a temporary file beside `path`, then a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=1)
            fh.write("\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    batch = results.get("batch", {})
    base = results.get("baselines", {})

    def series(d):
        pts = sorted((int(B), r["sim_s_per_s"]) for B, r in d.items() if "sim_s_per_s" in r)
        return [p[0] for p in pts], [p[1] for p in pts]

    for key, label, style, color in (
        ("single", "ddts_jax vmap(simulate), 1 process", "o-", "C0"),
        ("multi", f"ddts_jax vmap(simulate), {N_PAIR} pinned processes", "s-", "C1"),
        ("shared_single", "ddts_jax simulate_batch, 1 process", "o-", "C6"),
        ("shared_multi", f"ddts_jax simulate_batch, {N_PAIR} pinned processes", "s-", "C9"),
    ):
        x, y = series(batch.get(key, {}))
        if x:
            ax.plot(x, y, style, color=color, label=label)
    for key, label, color in (
        ("dp5", "Numba DP5 (prange)", "C2"),
        ("rk4", "Numba RK4 dt 3.6 ms", "C3"),
    ):
        x, y = series(base.get("numba", {}).get(key, {}))
        if x:
            ax.plot(x, y, "^--", color=color, label=label)
    for (m, s), color, ls in zip(
        base.get("scipy", {}).items(), ("C4", "C5"), (":", "-."), strict=False
    ):
        ax.axhline(s["sim_s_per_s"], ls=ls, color=color, label=f"SciPy {m} (NumPy port, 1 run)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("batch size B (trajectories of 2 s)")
    ax.set_ylabel("throughput, simulated s per wall s")
    machine = results.get("machine", {})
    quick = " (quick run)" if results.get("config", {}).get("quick") else ""
    ax.set_title(
        f"DDTS throughput, {machine.get('cores_available')} cores, {machine.get('cpu', '')}, "
        f"{results.get('date', '')[:10]}{quick}",
        fontsize=9,
    )
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="only B = 1, 16, 256")
    ap.add_argument(
        "--batch-sizes",
        metavar="B,B,...",
        help="batch sizes instead of the default (or --quick) list",
    )
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    ap.add_argument(
        "--plot",
        type=Path,
        default=None,
        help="throughput plot (default: throughput.png beside --out)",
    )
    ap.add_argument(
        "--only",
        default=",".join(SECTIONS),
        help=f"comma-separated sections to run (default all: {','.join(SECTIONS)})",
    )
    ap.add_argument(
        "--update",
        action="store_true",
        help="rerun only the --only sections into the existing --out file, keeping its other "
        "sections (each section's date and commit are recorded under 'section_runs')",
    )
    ap.add_argument("--worker", help=argparse.SUPPRESS)
    ap.add_argument("--wargs", default="{}", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        WORKERS[args.worker](json.loads(args.wargs))
        return 0

    sections = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in sections if s not in SECTION_FUNCS]
    if unknown:
        ap.error(f"unknown section(s) {unknown}; choose from {list(SECTIONS)}")
    plot_path = args.plot or args.out.with_name("throughput.png")
    Bs = B_QUICK if args.quick else B_FULL
    if args.batch_sizes:
        try:
            Bs = tuple(sorted({int(x) for x in args.batch_sizes.split(",") if x.strip()}))
        except ValueError:
            ap.error(f"--batch-sizes: expected integers, got {args.batch_sizes!r}")
        if not Bs or min(Bs) < 1:
            ap.error(f"--batch-sizes: expected positive integers, got {args.batch_sizes!r}")
    numba_Bs = tuple(B for B in Bs if B > 1) or (16,)  # Numba: every B but 1
    started = datetime.datetime.now(datetime.UTC)
    results: dict = {
        "complete": False,
        "date": started.isoformat(timespec="seconds"),
        "command": " ".join(
            [Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:])
        ),
        "machine": machine_info(),
        "config": {
            "quick": args.quick,
            "sections": sections,
            "batch_sizes": list(Bs),
            "numba_batch_sizes": list(numba_Bs),
            "t_batch": T_BATCH,
            "t_trajectory": T_TRAJ,
            "rate_batch": RATE_BATCH,
            "rtol": RTOL,
            "atol": "rtol * typical scale (simulate default)",
            "rk4_dt": RK4_DT,
            "perturbed": list(PERTURB_KEYS),
            "amplitude": PERTURB_AMPL,
            "seed": SEED,
            "grad_keys": list(GRAD_KEYS),
            "pair_processes": N_PAIR,
            "pair_xla_flags": PAIR_XLA_FLAGS,
            "repeats": {str(B): repeats_for(B) for B in Bs},
            "facility": "ddts_jax.load_params() (data/ddts_reference.toml)",
            "command": "ddts_jax.load_command() (data/command_sine.toml)",
        },
        "load_average": {"start": list(os.getloadavg())},
        "errors": {},
    }

    if args.update and args.out.exists():
        kept = json.loads(args.out.read_text())
        kept.setdefault("section_runs", {s: {"date": kept.get("date"),
                                             "commit": kept.get("machine", {}).get("git_commit")}
                                         for s in kept.get("config", {}).get("sections", [])})
        for name in sections:  # what this run redoes
            kept.pop(name, None)
            kept.get("errors", {}).pop(name, None)
        kept["load_average"] = {**kept.get("load_average", {}), "update_start":
                                results["load_average"]["start"]}  # fmt: skip
        kept["complete"] = False
        results = kept
    results.setdefault("section_runs", {})

    def partial(update: dict) -> None:
        results.update(update)
        write_json(args.out, results)

    ctx = {"Bs": Bs, "numba_Bs": numba_Bs, "results": results, "partial": partial,
           "quick": args.quick}
    log(
        f"ddts_jax benchmark ({'quick' if args.quick else 'full'}): sections {sections}, "
        f"B = {list(Bs)}; {results['machine']['cpu']}, "
        f"{results['machine']['cores_available']} cores; load {os.getloadavg()[0]:.2f}"
    )
    write_json(args.out, results)
    for name in sections:
        t = time.perf_counter()
        try:
            results.update(SECTION_FUNCS[name](ctx))
        except Exception as exc:  # noqa: BLE001 - record it, go on with the next section
            results["errors"][name] = "".join(traceback.format_exception(exc))
            log(f"{name}: FAILED: {exc!r} (traceback in the JSON 'errors')")
        results.setdefault("section_wall_s", {})[name] = time.perf_counter() - t
        results["section_runs"][name] = {
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "commit": machine_info().get("git_commit")}  # fmt: skip
        results["load_average"][name] = list(os.getloadavg())
        write_json(args.out, results)
    results["ratios"] = derive_ratios(results)
    results["targets"] = derive_targets(results)
    results["total_wall_s"] = time.perf_counter() - _T0
    results["complete"] = not results["errors"]
    write_json(args.out, results)
    try:
        plot(results, plot_path)
        log(f"plot written to {plot_path}")
    except Exception as exc:  # noqa: BLE001
        log(f"plot FAILED: {exc!r}")
    log(f"results written to {args.out} ({results['total_wall_s']:.0f} s in all)")
    sys.path.insert(0, str(HERE))
    import report

    print()
    print(report.markdown(results))
    return 0 if not results["errors"] else 1


if __name__ == "__main__":
    sys.exit(main())

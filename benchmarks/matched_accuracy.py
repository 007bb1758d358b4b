"""Throughput at matched accuracy (issue 11): every method's leg-length error over 10 s and
its batched throughput over 2 s, so that methods are compared at equal error.

Sections (``--sections``, comma-separated; default all but etd):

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
- ``etd``: accuracy of the exponential integrator (slow compile; opt-in).

Writes benchmarks/matched_accuracy.json (``--out``), with the load average before and after
each section.  The parent never imports JAX.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import run as R  # noqa: E402  (perturbations, baselines, worker protocol)

T_ACC = 10.0
T_TP = 2.0
B_PROC = 512
N_PROC = 2
ROUNDS = 3
RATE_OUT = 100.0
BASE_FLAGS = R.PAIR_XLA_FLAGS  # the sweep workers' flags (ddts_jax/_workers.py): each variant
# below adds its flag after them, and every token is a flag, so each variant is in effect
NUMBA_RK4_DT = 3.6e-3

#: throughput methods: name -> spec (interpreted by the worker)
TP_METHODS = {
    "diffrax_batch_I_rtol1e-6": {"kind": "batch", "rtol": 1e-6, "ctrl": "I"},
    "diffrax_batch_PI_rtol1e-5": {"kind": "batch", "rtol": 1e-5, "ctrl": "hairer"},
    "lean_rk4_dt3.6ms": {"kind": "lean", "method": "rk4", "dt": 3.6e-3},
    "lean_tsit5_dt5.5ms": {"kind": "lean", "method": "tsit5", "dt": 5.5e-3},
    "lean_rk4_dt3.6ms_metrics": {"kind": "lean", "method": "rk4", "dt": 3.6e-3,
                                 "metrics": True},
    # the same 512 members in 4 chunks of 128 run one after another (lax.map): the stage
    # buffers of a chunk stay in the core's cache (a sweep runs chunks the same way)
    "lean_tsit5_dt5.5ms_chunk128": {"kind": "lean", "method": "tsit5", "dt": 5.5e-3,
                                    "chunk": 128},
    "lean_tsit5_dt5.5ms_metrics_chunk128": {"kind": "lean", "method": "tsit5", "dt": 5.5e-3,
                                            "metrics": True, "chunk": 128},
}  # fmt: skip

#: accuracy methods (10 s, one member)
ACC_METHODS = {
    "diffrax_tsit5_I_rtol1e-5": {"kind": "sim", "rtol": 1e-5, "ctrl": "I"},
    "diffrax_tsit5_I_rtol1e-6": {"kind": "sim", "rtol": 1e-6, "ctrl": "I"},
    "diffrax_tsit5_PI_rtol1e-5": {"kind": "sim", "rtol": 1e-5, "ctrl": "hairer"},
    "diffrax_tsit5_PI_rtol1e-6": {"kind": "sim", "rtol": 1e-6, "ctrl": "hairer"},
    "diffrax_tsit5_H211PI_rtol1e-5": {"kind": "sim", "rtol": 1e-5, "ctrl": "H211PI"},
    "diffrax_tsit5_fixed_dt4ms": {"kind": "sim", "dt": 4e-3},
    "diffrax_tsit5_fixed_dt5ms": {"kind": "sim", "dt": 5e-3},
    "diffrax_batch_I_rtol1e-6": {"kind": "batch", "rtol": 1e-6, "ctrl": "I"},
    "diffrax_batch_PI_rtol1e-5": {"kind": "batch", "rtol": 1e-5, "ctrl": "hairer"},
    "lean_rk4_dt3.6ms": {"kind": "lean", "method": "rk4", "dt": 3.6e-3},
    "lean_rk4_dt4ms": {"kind": "lean", "method": "rk4", "dt": 4e-3},
    "lean_rk4_dt4.5ms": {"kind": "lean", "method": "rk4", "dt": 4.5e-3},
    "lean_tsit5_dt4ms": {"kind": "lean", "method": "tsit5", "dt": 4e-3},
    "lean_tsit5_dt5ms": {"kind": "lean", "method": "tsit5", "dt": 5e-3},
    "lean_tsit5_dt5.5ms": {"kind": "lean", "method": "tsit5", "dt": 5.5e-3},
}
ETD_METHODS = {
    f"lean_etdrk4_{g}_dt{dt}ms": {"kind": "lean", "method": "etdrk4", "dt": dt * 1e-3,
                                   "groups": g}
    for g, dts in (("servo", (4, 6, 8)), ("fast", (4,)))
    for dt in dts
}  # fmt: skip

XLA_SETS = {
    "base": BASE_FLAGS,
    "vector_width_512": BASE_FLAGS + " --xla_cpu_prefer_vector_width=512",
    "no_multi_output_fusion": BASE_FLAGS + " --xla_cpu_use_multi_output_fusion=false",
    "small_while_loop_1e9": BASE_FLAGS + " --xla_backend_extra_options="
    "xla_cpu_small_while_loop_byte_threshold=1000000000",
}


def load() -> list[float]:
    return list(os.getloadavg())


def log(msg: str) -> None:
    R.log(msg)


# ================================================================= worker side (JAX)


#: (pcoeff, icoeff) of diffrax's PIDController (both divided by the solver's order + 1)
PI_COEFFS = {
    "I": (0.0, 1.0),  # diffrax's default
    "hairer": (0.4, 0.3),  # Hairer & Wanner, as recommended in diffrax's docs
    "H211PI": (-1.0 / 6.0, 1.0 / 3.0),  # Soederlind's H211PI (b1 = b2 = 1/6)
}


def _controller_patch(kind):
    """A context in which diffrax.PIDController(...) gets the PI coefficients of `kind`
    (used while tracing simulate / simulate_batch, which build their own controller)."""
    import contextlib

    import diffrax

    @contextlib.contextmanager
    def ctx():
        orig = diffrax.PIDController
        if kind in (None, "I"):
            yield
            return
        pc, ic = PI_COEFFS[kind]
        diffrax.PIDController = lambda **kw: orig(**{**kw, "pcoeff": pc, "icoeff": ic})
        try:
            yield
        finally:
            diffrax.PIDController = orig

    return ctx()


def _build(spec, d, jax, jnp, t1, batch: bool):
    """(fn(params, command, f) -> (leg-length array, steps), description)."""
    import ddts_jax._fixed_batch as fb

    kind = spec["kind"]
    if kind == "sim":

        def fn(p, c, f):
            sol = d.simulate(p, c, t1, rtol=spec.get("rtol", 1e-6), dt=spec.get("dt"),
                             throw=False)  # fmt: skip
            return sol.l_p, sol.stats["num_steps"], sol.stats["num_rejected_steps"]

        return fn
    if kind == "batch":

        def fn(p, c, f):
            ps = jax.vmap(lambda fi: R._perturbed(d, p, fi))(f)
            rate = RATE_OUT if batch else 1000.0
            sol = d.simulate_batch(ps, c, t1, rtol=spec["rtol"], rate=rate)
            return sol.l_p, sol.stats["num_steps"], sol.stats["num_rejected_steps"]

        return fn

    def one(p, c, f):
        ps = jax.vmap(lambda fi: R._perturbed(d, p, fi))(f)
        kw = {}
        if "groups" in spec:
            kw["linear_groups"] = {"servo": fb.SERVO_GROUPS, "fast": fb.FAST_GROUPS}[
                spec["groups"]]  # fmt: skip
        if spec.get("metrics"):
            kw.update(metrics=True, save_every=None, settle=1.0)
        elif batch:
            kw.update(save_every=max(1, round(1.0 / RATE_OUT / spec["dt"])))
        else:
            kw.update(save_every=1)
        r = fb.fixed_step_batch(ps, c, t1, spec["dt"], method=spec["method"], **kw)
        out = r.channels.get("l_p", r.metrics.get("max_leg_error"))
        return out, jnp.asarray(r.n_steps), r.t

    chunk = spec.get("chunk")
    if not chunk:
        return one

    def fn(p, c, f):
        if f.shape[0] % chunk:
            raise ValueError(f"{f.shape[0]} members are not a whole number of chunks of {chunk}")
        out, n, ts = jax.lax.map(lambda fc: one(p, c, fc), f.reshape(-1, chunk, f.shape[-1]))
        return out.reshape((-1,) + out.shape[2:]), n[0], ts[0]

    return fn


def w_accuracy(a: dict) -> None:
    jax, d, _ = R._jax_setup()
    import diffrax
    import jax.numpy as jnp
    import numpy as np
    from scipy.interpolate import CubicSpline

    params, command = d.load_params(), d.load_command()
    t = time.perf_counter()
    ref = d.simulate(params, command, T_ACC, solver=diffrax.Dopri8(), rtol=1e-12, throw=False)
    ref_lp = np.asarray(ref.l_p)
    ref_t = np.asarray(ref.t)
    R.emit("reference", {"wall_s": time.perf_counter() - t, "steps": int(ref.stats["num_steps"]),
                         "status": int(ref.status)})  # fmt: skip
    np.save(a["ref_path"], np.concatenate([ref_t[:, None], ref_lp], axis=1))
    y0 = jax.jit(lambda: d.initial_state(params, command).to_flat())()
    np.save(a["y0_path"], np.asarray(y0))
    spl = CubicSpline(ref_t, ref_lp, axis=0)
    f1 = jnp.ones((1, len(R.PERTURB_KEYS)))
    rows = {}
    methods = a["methods"]
    for name, spec in methods.items():
        jax.clear_caches()  # simulate's inner jit would reuse a trace made under another patch
        t = time.perf_counter()
        try:
            with _controller_patch(spec.get("ctrl")):
                fn = jax.jit(_build(spec, d, jax, jnp, T_ACC, batch=False))
                out = jax.block_until_ready(fn(params, command, f1))
            first = time.perf_counter() - t
            if spec["kind"] == "lean":
                lp, n, ts = out
                lp, ts = np.asarray(lp)[0], np.asarray(ts)
                steps, rej = int(n), 0
            else:
                lp, n, rej = out
                lp = np.asarray(lp)
                lp = lp[0] if lp.ndim == 3 else lp
                ts = ref_t
                steps, rej = int(np.max(n)), int(np.max(rej))
            err = float(np.nanmax(np.abs(lp - spl(ts)))) if np.all(np.isfinite(lp)) else float("inf")
            rows[name] = {**spec, "max_leg_error_m": err, "steps": steps, "rejected": rej,
                          "first_call_s": first}  # fmt: skip
            log(f"accuracy {name}: {err:.3g} m, {steps} steps ({rej} rejected), "
                f"first call {first:.1f} s")  # fmt: skip
        except Exception as exc:  # noqa: BLE001
            rows[name] = {**spec, "error": repr(exc)[:400]}
            log(f"accuracy {name}: FAILED {exc!r}"[:300])
    R.emit("accuracy", rows)


def w_tp(a: dict) -> None:
    """Members [lo, hi) of the perturbed batch for every method; protocol as run.py's batch
    worker, but GO <name> runs one method."""
    jax, d, t_import = R._jax_setup()
    import jax.numpy as jnp
    import numpy as np

    params, command = d.load_params(), d.load_command()
    f = jnp.asarray(R.perturbation_factors(a["B"])[a["lo"] : a["hi"]])
    compiled, info = {}, {}
    for name, spec in a["methods"].items():
        jax.clear_caches()  # (see w_accuracy)
        t = time.perf_counter()
        with _controller_patch(spec.get("ctrl")):
            low = jax.jit(_build(spec, d, jax, jnp, T_TP, batch=True)).lower(params, command, f)
        t_trace = time.perf_counter() - t
        t = time.perf_counter()
        compiled[name] = low.compile()
        out = jax.block_until_ready(compiled[name](params, command, f))
        info[name] = {"trace_s": t_trace, "compile_s": time.perf_counter() - t,
                      "steps": int(np.max(np.asarray(out[1]))),
                      "finite": bool(np.all(np.isfinite(np.asarray(out[0]))))}  # fmt: skip
        print(f"{name}: trace {t_trace:.1f} s, compile+1st run {info[name]['compile_s']:.1f} s",
              flush=True)  # fmt: skip
    if a.get("core") is not None:
        os.sched_setaffinity(0, {int(a["core"])})
    print("READY", flush=True)
    walls = {k: [] for k in compiled}
    for line in sys.stdin:
        cmd = line.split()
        if cmd and cmd[0] == "GO":
            t = time.perf_counter()
            jax.block_until_ready(compiled[cmd[1]](params, command, f))
            walls[cmd[1]].append(time.perf_counter() - t)
            print(f"DONE {walls[cmd[1]][-1]:.6f}", flush=True)
        elif cmd and cmd[0] == "EXIT":
            break
    R.emit("tp", {"info": info, "walls": walls, "xla_flags": os.environ.get("XLA_FLAGS", ""),
                  "affinity": sorted(os.sched_getaffinity(0))})  # fmt: skip


def w_scipy(a: dict) -> None:
    os.sched_setaffinity(0, {int(a["core"])})
    import numpy as np  # noqa: F401
    from scipy.integrate import solve_ivp

    nm, nb, P, C = R._baseline_problem()
    y0 = nm.rest_state(P, C, mode="equilibrium")
    scale = nm.typical_scale()
    t = time.perf_counter()
    sol = solve_ivp(lambda t, y: nm.vector_field(t, y, P, C), (0.0, T_TP), y0, method="RK45",
                    rtol=1e-6, atol=1e-6 * scale)  # fmt: skip
    R.emit("scipy", {"wall_s": time.perf_counter() - t, "nfev": int(sol.nfev),
                     "status": int(sol.status)})  # fmt: skip


R.WORKERS.update({"ma_accuracy": w_accuracy, "ma_tp": w_tp, "ma_scipy": w_scipy})


# ================================================================= parent side


class _W(R.Worker):
    def __init__(self, name, wargs, *, label, env=None):
        argv = [sys.executable, str(Path(__file__).resolve()), "--worker", name, "--wargs",
                json.dumps(wargs)]  # fmt: skip
        full_env = dict(os.environ)
        full_env.update(env or {})
        self.label = label
        self.results = {}
        import queue
        import threading

        self.events = queue.Queue()
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     text=True, bufsize=1, env=full_env)  # fmt: skip
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()


def _run(name, wargs, label, env=None):
    w = _W(name, wargs, label=label, env=env)
    try:
        return w.close()
    except BaseException:
        w.kill()
        raise


def _numba_errors(ref_path, y0_path):
    import numpy as np
    from scipy.interpolate import CubicSpline

    nm, nb, P, C = R._baseline_problem()
    ref = np.load(ref_path)
    spl = CubicSpline(ref[:, 0], ref[:, 1:], axis=0)
    y0 = np.load(y0_path)
    p = nb.pack_params(P, C)
    out = {"y0_vs_numpy_rest_state_max_scaled": float(
        np.max(np.abs(y0 - nm.rest_state(P, C, mode="equilibrium")) / nm.typical_scale()))}  # fmt: skip
    n = int(round(T_ACC / NUMBA_RK4_DT))
    rec = np.zeros((n + 1, 6))
    nb.rk4_integrate(p, y0, 0.0, T_ACC, NUMBA_RK4_DT, NUMBA_RK4_DT, rec)
    ts = np.arange(n + 1) * NUMBA_RK4_DT
    on = ts <= T_ACC + 1e-12
    out["numba_rk4_dt3.6ms"] = {"max_leg_error_m": float(np.max(np.abs(rec[on] - spl(ts[on])))),
                                "steps": n, "note": "error at its step ends <= 10 s"}  # fmt: skip
    nrec = int(round(T_ACC * 1000)) + 1
    rec = np.zeros((nrec, 6))
    scale = nm.typical_scale() if hasattr(nm, "typical_scale") else None
    y1, na, nr, nf = nb.dp5_integrate(p, y0, 0.0, T_ACC, 1e-6, 1e-6 * scale, 1e-3, rec, 0.04,
                                      10_000_000)  # fmt: skip
    ts = np.arange(nrec) * 1e-3
    out["numba_dp5_rtol1e-6"] = {"max_leg_error_m": float(np.max(np.abs(rec - spl(ts)))),
                                 "steps": int(na), "rejected": int(nr)}  # fmt: skip
    return out


def sec_accuracy(res, methods):
    with tempfile.TemporaryDirectory() as tmp:
        ref_path, y0_path = os.path.join(tmp, "ref.npy"), os.path.join(tmp, "y0.npy")
        r = _run("ma_accuracy", {"methods": methods, "ref_path": ref_path, "y0_path": y0_path},
                 "accuracy")  # fmt: skip
        res.setdefault("accuracy", {}).update(r["accuracy"])
        res["reference"] = r["reference"]
        res["accuracy"].update(_numba_errors(ref_path, y0_path))


def _numba_batch(B):
    import numpy as np

    nm, nb, P, C = R._baseline_problem()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "y0.npy")
        R.run_worker("y0", {"B": B, "path": path}, label="y0")
        Y0 = np.load(path)
    p = nb.pack_params(P, C)
    idx = [getattr(nb, n) for n in R.PERTURB_NUMBA]
    pb = np.tile(p, (B, 1))
    pb[:, idx] *= R.perturbation_factors(B)
    nb.simulate_batch_dp5(pb[:2], Y0[:2], 0.01, 1e-6)
    nb.simulate_batch_rk4(pb[:2], Y0[:2], 0.01, NUMBA_RK4_DT)

    def run(name):
        t = time.perf_counter()
        if name == "numba_rk4_dt3.6ms":
            nb.simulate_batch_rk4(pb, Y0, T_TP, NUMBA_RK4_DT)
        else:
            nb.simulate_batch_dp5(pb, Y0, T_TP, 1e-6)
        return time.perf_counter() - t

    return run


def _pair(methods, env_flags, label):
    B = B_PROC * N_PROC
    ws = []
    for k in range(N_PROC):
        ws.append(_W("ma_tp", {"B": B, "lo": k * B_PROC, "hi": (k + 1) * B_PROC, "core": k,
                               "methods": methods}, label=f"{label}{k}",
                     env={"XLA_FLAGS": env_flags}))  # fmt: skip
    for w in ws:
        w.expect("READY")
    return ws


def sec_throughput(res, methods, rounds):
    import numba

    B = B_PROC * N_PROC
    out = res.setdefault("throughput", {"B_per_process": B_PROC, "processes": N_PROC,
                                        "t1": T_TP, "rounds": rounds})  # fmt: skip
    out["load_before_compile"] = load()
    ws = _pair(methods, BASE_FLAGS, "tp")
    numba_run = _numba_batch(B)
    out["numba_threads"] = numba.get_num_threads()
    out["load_at_start"] = load()
    walls = {k: [] for k in list(methods) + ["numba_rk4_dt3.6ms", "numba_dp5_rtol1e-6"]}
    for r in range(rounds):
        order = list(walls) if r % 2 == 0 else list(walls)[::-1]
        for name in order:
            if name.startswith("numba"):
                walls[name].append(numba_run(name))
            else:
                t = time.perf_counter()
                for w in ws:
                    w.send(f"GO {name}")
                for w in ws:
                    w.expect("DONE")
                walls[name].append(time.perf_counter() - t)
            log(f"round {r} {name}: {B * T_TP / walls[name][-1]:.0f} sim-s/s")
    kids = [w.close() for w in ws]
    out["workers"] = [k["tp"] for k in kids]
    # SciPy RK45, one process per core, both at once
    t = time.perf_counter()
    sc = [_W("ma_scipy", {"core": k}, label=f"scipy{k}") for k in range(N_PROC)]
    sc_res = [w.close() for w in sc]
    sc_wall = time.perf_counter() - t
    out["scipy_rk45"] = {"wall_s": sc_wall, "per_process": [x["scipy"] for x in sc_res],
                         "sim_s_per_s": N_PROC * T_TP / sc_wall}  # fmt: skip
    out["load_at_end"] = load()
    rows = {}
    for name, w in walls.items():
        med = statistics.median(w)
        rows[name] = {"wall_s": w, "median_s": med, "sim_s_per_s": B * T_TP / med}
        if name in methods:
            rows[name].update(methods[name])
            rows[name]["compile_s"] = [k["tp"]["info"][name] for k in kids]
    out["rows"] = rows
    base = {k: rows[k]["sim_s_per_s"] for k in ("numba_rk4_dt3.6ms", "numba_dp5_rtol1e-6")}
    for name, row in rows.items():
        row["x_numba_rk4"] = row["sim_s_per_s"] / base["numba_rk4_dt3.6ms"]
        row["x_numba_dp5"] = row["sim_s_per_s"] / base["numba_dp5_rtol1e-6"]
        row["x_scipy_rk45_2proc"] = row["sim_s_per_s"] / out["scipy_rk45"]["sim_s_per_s"]


def sec_xla(res, rounds):
    method = {"lean_rk4_dt3.6ms": TP_METHODS["lean_rk4_dt3.6ms"]}
    out = res.setdefault("xla_flags", {"method": "lean_rk4_dt3.6ms", "B": B_PROC,
                                       "pinned_core": 0, "rounds": rounds})  # fmt: skip
    out["load_at_start"] = load()
    ws = {}
    for name, flags in XLA_SETS.items():
        ws[name] = _W("ma_tp", {"B": B_PROC, "lo": 0, "hi": B_PROC, "core": 0,
                                "methods": method}, label=f"xla-{name}",
                      env={"XLA_FLAGS": flags})  # fmt: skip
        ws[name].expect("READY")  # compile one at a time (both cores)
    walls = {k: [] for k in ws}
    for r in range(rounds):
        order = list(ws) if r % 2 == 0 else list(ws)[::-1]
        for name in order:
            t = time.perf_counter()
            ws[name].send("GO lean_rk4_dt3.6ms")
            ws[name].expect("DONE")
            walls[name].append(time.perf_counter() - t)
    kids = {k: w.close() for k, w in ws.items()}
    out["load_at_end"] = load()
    base = statistics.median(walls["base"])
    out["rows"] = {k: {"flags": XLA_SETS[k], "wall_s": walls[k],
                       "median_s": statistics.median(walls[k]),
                       "sim_s_per_s": B_PROC * T_TP / statistics.median(walls[k]),
                       "speedup_vs_base": base / statistics.median(walls[k]),
                       "compile": kids[k]["tp"]["info"]} for k in ws}  # fmt: skip
    for k, row in out["rows"].items():
        log(f"xla {k}: {row['sim_s_per_s']:.0f} sim-s/s ({row['speedup_vs_base']:.3f}x)")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--worker")
    ap.add_argument("--wargs", default="{}")
    ap.add_argument("--sections", default="accuracy,throughput,xla")
    ap.add_argument("--rounds", type=int, default=ROUNDS)
    ap.add_argument("--only", default="", help="comma-separated method names (subset)")
    ap.add_argument("--out", default=str(HERE / "matched_accuracy.json"))
    args = ap.parse_args()
    if args.worker:
        R.WORKERS[args.worker](json.loads(args.wargs))
        return
    out_path = Path(args.out)
    res = json.loads(out_path.read_text()) if out_path.exists() else {}
    res["meta"] = {
        "started": datetime.datetime.now(datetime.timezone.utc).isoformat(),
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
            elif sec == "etd":
                sec_accuracy(res, pick(ETD_METHODS))
            elif sec == "throughput":
                sec_throughput(res, pick(TP_METHODS), args.rounds)
            elif sec == "xla":
                sec_xla(res, args.rounds)
            else:
                raise SystemExit(f"unknown section {sec}")
        finally:
            res.setdefault("section_load", {})[sec] = {"before": la, "after": load(),
                                                       "wall_s": time.perf_counter() - t}  # fmt: skip
            out_path.write_text(json.dumps(res, indent=1))
        log(f"section {sec} done in {time.perf_counter() - t:.0f} s")


if __name__ == "__main__":
    main()

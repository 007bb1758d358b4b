"""Section `matched`: throughput at matched accuracy (issue 11), and the parent side of
`benchmarks/matched_accuracy.py` (its sections `accuracy`, `throughput`, `xla`; the
methods are described there).  `run.py` runs the throughput section only."""

from __future__ import annotations

import datetime
import os
import statistics
import subprocess
import sys
import tempfile
import time

from _harness import Worker, log, run_worker
from _problem import PAIR_XLA_FLAGS, PERTURB_NUMBA, baseline_problem, perturbation_factors, w_y0

from ._matched_workers import T_ACC, T_TP, w_accuracy, w_scipy, w_tp

B_PROC = 512
N_PROC = 2
ROUNDS = 3
BASE_FLAGS = PAIR_XLA_FLAGS  # the sweep workers' flags (ddts_jax/runtime/_workers.py): each variant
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

XLA_SETS = {
    "base": BASE_FLAGS,
    "vector_width_512": BASE_FLAGS + " --xla_cpu_prefer_vector_width=512",
    "no_multi_output_fusion": BASE_FLAGS + " --xla_cpu_use_multi_output_fusion=false",
    "small_while_loop_1e9": BASE_FLAGS + " --xla_backend_extra_options="
    "xla_cpu_small_while_loop_byte_threshold=1000000000",
}


def load() -> list[float]:
    return list(os.getloadavg())


def _numba_errors(ref_path, y0_path):
    import numpy as np
    from scipy.interpolate import CubicSpline

    nm, nb, P, C = baseline_problem()
    ref = np.load(ref_path)
    spl = CubicSpline(ref[:, 0], ref[:, 1:], axis=0)
    y0 = np.load(y0_path)
    p = nb.pack_params(P, C)
    rest = nm.rest_state(P, C, mode="equilibrium")
    out = {"y0_vs_numpy_rest_state_max_scaled": float(
        np.max(np.abs(y0 - rest) / nm.typical_scale()))}  # fmt: skip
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
        r = run_worker(w_accuracy, {"methods": methods, "ref_path": ref_path,
                                    "y0_path": y0_path}, label="accuracy")  # fmt: skip
        res.setdefault("accuracy", {}).update(r["accuracy"])
        res["reference"] = r["reference"]
        res["accuracy"].update(_numba_errors(ref_path, y0_path))


def _numba_batch(B):
    import numpy as np

    nm, nb, P, C = baseline_problem()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "y0.npy")
        run_worker(w_y0, {"B": B, "path": path}, label="y0")
        Y0 = np.load(path)
    p = nb.pack_params(P, C)
    idx = [getattr(nb, n) for n in PERTURB_NUMBA]
    pb = np.tile(p, (B, 1))
    pb[:, idx] *= perturbation_factors(B)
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
        ws.append(Worker(w_tp, {"B": B, "lo": k * B_PROC, "hi": (k + 1) * B_PROC, "core": k,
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
    sc = [Worker(w_scipy, {"core": k}, label=f"scipy{k}") for k in range(N_PROC)]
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
    for row in rows.values():
        row["x_numba_rk4"] = row["sim_s_per_s"] / base["numba_rk4_dt3.6ms"]
        row["x_numba_dp5"] = row["sim_s_per_s"] / base["numba_dp5_rtol1e-6"]
        row["x_scipy_rk45_2proc"] = row["sim_s_per_s"] / out["scipy_rk45"]["sim_s_per_s"]


def sec_xla(res, rounds):
    method = {"lean_rk4_dt3.6ms": TP_METHODS["lean_rk4_dt3.6ms"]}
    out = res.setdefault("xla_flags", {"method": "lean_rk4_dt3.6ms", "B": B_PROC,
                                       "pinned_core": 0, "rounds": rounds})  # fmt: skip
    out["load_at_start"] = load()
    out["date"] = datetime.datetime.now(datetime.UTC).isoformat()
    out["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True,
                                   text=True).stdout.strip()  # fmt: skip
    ws, refused = {}, {}
    for name, flags in XLA_SETS.items():
        # XLA parses the whole of XLA_FLAGS and aborts on a flag it does not know (a stray
        # token without "--" ended the parsing before issue 21, hiding every later flag)
        probe = subprocess.run([sys.executable, "-c", "import jax; jax.numpy.zeros(1)"],
                               env={**os.environ, "XLA_FLAGS": flags}, capture_output=True,
                               text=True)  # fmt: skip
        if probe.returncode:
            lines = [x for x in probe.stderr.splitlines() if "XLA_FLAGS" in x]
            refused[name] = {"flags": flags, "refused_by_xla": (lines or [probe.stderr])[-1]}
            log(f"xla {name}: refused by XLA: {refused[name]['refused_by_xla']}")
            continue
        ws[name] = Worker(w_tp, {"B": B_PROC, "lo": 0, "hi": B_PROC, "core": 0,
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
    out["rows"].update(refused)
    for k, row in out["rows"].items():
        if k in refused:
            continue
        row["xla_flags_seen"] = kids[k]["tp"]["xla_flags"]
        log(f"xla {k}: {row['sim_s_per_s']:.0f} sim-s/s ({row['speedup_vs_base']:.3f}x), "
            f"small_call {row['compile']['lean_rk4_dt3.6ms'].get('small_call_in_compiled_text')}")


def section(ctx: dict) -> dict:
    """Throughput at matched accuracy (issue 11): `benchmarks/matched_accuracy.py`'s
    throughput section (two pinned JAX processes of 512 members each, against Numba RK4 /
    DP5 on both cores and SciPy RK45 one process per core, in interleaved rounds)."""
    res: dict = {}
    sec_throughput(res, TP_METHODS, ROUNDS)
    return {"matched": res["throughput"]}

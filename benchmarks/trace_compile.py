"""Trace, lower and compile time of each computation of ddts_jax, and whether a second
process gets it from the persistent compilation cache.

Each computation runs in a fresh process (first call only), twice with one empty cache
folder: `cold` compiles and writes the cache, `warm` is the next process (what a second
`ddts simulate` pays).  JAX's monitoring events give, per jitted function, the seconds
spent tracing to a jaxpr, lowering to StableHLO and compiling (or loading) with XLA; JAX's
cache log says which were loaded, written, or refused because they use host callbacks.

    python benchmarks/trace_compile.py                       # this checkout -> "after"
    python benchmarks/trace_compile.py --src /tmp/base --label before   # another tree

writes (merges into) `benchmarks/trace_compile.json`.  Run it on a quiet machine: every
figure is wall-clock time; `load_average` records how quiet it was.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
T1 = 2.0  # s of simulated time (as benchmarks/run.py's compile section)

CHILD = r'''
import json, logging, os, sys, time
from collections import defaultdict

records = []


class Grab(logging.Handler):
    def emit(self, record):
        records.append(record.getMessage())


for name in ("jax._src.compiler", "jax._src.compilation_cache"):
    lg = logging.getLogger(name)
    lg.setLevel(logging.DEBUG)
    lg.addHandler(Grab())
import jax
import jax.monitoring as mon

jax.config.update("jax_enable_x64", True)
events = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
          "/jax/core/compile/backend_compile_duration": "compile_s"}
per = defaultdict(lambda: {"trace_s": 0.0, "lower_s": 0.0, "compile_s": 0.0})


def listener(event, duration, **kw):
    if event in events:
        per[kw.get("fun_name", "?")][events[event]] += duration


mon.register_event_duration_secs_listener(listener)
import ddts_jax as ddts

try:
    from ddts_jax.runtime._cache import enable_compilation_cache

    enable_compilation_cache(min_compile_time_s=0.0)  # (the library does not turn it on)
except ImportError:  # a version without it: configure JAX's cache directly
    jax.config.update("jax_compilation_cache_dir", os.environ["DDTS_CACHE_DIR"])
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.2)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
which, T1 = sys.argv[1], float(sys.argv[2])
params, command = ddts.load_params(), ddts.load_command()
t = time.perf_counter()
if which == "simulate":
    out = ddts.simulate(params, command, T1)
elif which == "initial_state":
    out = ddts.initial_state(params, command)
elif which == "simulate_batch":
    ps = jax.vmap(lambda b: ddts.set_value(params, "hydraulics.beta_e", b))(
        jax.numpy.linspace(6e8, 8e8, 16))
    out = ddts.simulate_batch(ps, command, T1, rate=100.0)
elif which == "jacobian":
    import equinox as eqx
    from ddts_jax.identify import load_log
    from ddts_jax.identify._loss import build_problem, residuals_and_jacobian
    from ddts_jax.io import results_table, write_table

    sol = ddts.simulate(params, command, T1)
    cols, data = results_table(sol)
    write_table(sys.argv[3], cols, data)
    keys = ["hydraulics.beta_e", "hydraulics.K_c", "friction.F_f"]
    problem, _ = build_problem([load_log(sys.argv[3])], params, keys, channels=["l_p", "dp"])
    mon.unregister_event_duration_listener(listener)  # count the Jacobian only
    per.clear()
    records.clear()
    mon.register_event_duration_secs_listener(listener)
    t = time.perf_counter()
    theta = jax.numpy.log(jax.numpy.asarray([float(ddts.get_value(params, k)) for k in keys]))
    out = eqx.filter_jit(residuals_and_jacobian)(theta, problem)
elif which == "sweep_chunk":
    from ddts_jax.sweep._chunk import ChunkRunner

    spec = ddts.SweepSpec(params, command, T1, {"hydraulics.beta_e": "uniform:6e8:8e8"}, n=4,
                          chunk=4)
    out = ChunkRunner(spec).run(0)
jax.block_until_ready(jax.tree.leaves(out) if not isinstance(out, dict) else
                      [v for v in out.values() if hasattr(v, "shape")])
wall = time.perf_counter() - t
big = {k: v for k, v in per.items() if v["compile_s"] + v["trace_s"] > 0.05}
hits = [m.split("'")[1] for m in records if m.startswith("Persistent compilation cache hit")]
refused = sorted({m.split("'")[1] for m in records if "host callbacks" in m})
def module(k):  # monitoring says 'jit(f)', the cache log 'jit_f'
    return k.replace("jit(", "jit_").rstrip(")")


print(json.dumps({"first_call_s": wall, "computations": {
    k: dict(v, cache_hit=module(k) in hits, refused_host_callbacks=module(k) in refused)
    for k, v in big.items()}, "refused": refused, "hits": hits,
    "n_jitted": len(per), "trace_s": sum(v["trace_s"] for v in per.values()),
    "lower_s": sum(v["lower_s"] for v in per.values()),
    "compile_s": sum(v["compile_s"] for v in per.values())}))
'''

ENTRIES = ("initial_state", "simulate", "simulate_batch", "jacobian", "sweep_chunk")


def run_child(src: Path, which: str, cache: Path, tmp: Path) -> dict:
    env = dict(os.environ, DDTS_CACHE_DIR=str(cache), PYTHONPATH=str(src), EQX_ON_ERROR="nan")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    proc = subprocess.run([sys.executable, "-c", CHILD, which, str(T1), str(tmp / "log.csv")],
                          env=env, capture_output=True, text=True, cwd=tmp)  # fmt: skip
    if proc.returncode != 0:
        return {"error": proc.stderr[-2000:]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--src", type=Path, default=HERE.parent, help="tree to import ddts_jax from")
    ap.add_argument("--label", default="after")
    ap.add_argument("--only", default=",".join(ENTRIES))
    ap.add_argument("--out", type=Path, default=HERE / "trace_compile.json")
    args = ap.parse_args()
    commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=args.src, capture_output=True,
                            text=True).stdout.strip() or None  # fmt: skip
    result = {"src": str(args.src), "commit": commit,
              "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
              "load_average_start": os.getloadavg(), "entries": {}}  # fmt: skip
    for which in args.only.split(","):
        with tempfile.TemporaryDirectory() as d:
            d = Path(d)
            cold = run_child(args.src, which, d / "cache", d)
            warm = run_child(args.src, which, d / "cache", d)
        result["entries"][which] = {"cold": cold, "warm": warm}
        summary = {k: (v.get("first_call_s"), v.get("compile_s"))
                   for k, v in result["entries"][which].items()}  # fmt: skip
        print(which, json.dumps(summary), flush=True)
    result["load_average_end"] = os.getloadavg()
    data = json.loads(args.out.read_text()) if args.out.exists() else {}
    data.update({
        "what": "per entry point, in a fresh process: first-call wall s, and per jitted "
                "computation trace_s (to jaxpr), lower_s (to StableHLO), compile_s (XLA "
                "compile, or cache load when cache_hit); cold = empty cache folder, warm = the "
                f"next process with the same folder; T1 = {T1:g} s",
        "machine": {"cpu": platform.processor() or platform.machine(),
                    "cores": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity")
                    else os.cpu_count(), "python": platform.python_version()},
    })  # fmt: skip
    data[args.label] = result
    args.out.write_text(json.dumps(data, indent=1) + "\n")


if __name__ == "__main__":
    main()

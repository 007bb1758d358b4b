"""Where a `ddts simulate` spends its time (issue 20): import, trace, lower, compile or load
from the cache, and the rest (running, I/O, Python), cold (empty cache) and warm, each in a
fresh process set up as the `ddts` command sets itself up, with JAX's monitoring events.

    python benchmarks/latency_split.py [--t1 0.1] [--repeats 2] [--out FILE]

Writes benchmarks/latency_split.json (default) and prints one line per run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHILD = r"""
import json, sys, time
t_start = time.perf_counter()
from ddts_jax.cli import main, own_process_settings
own_process_settings(True)  # as the `ddts simulate` process, before JAX is imported
t0 = time.perf_counter()
import jax, jax.monitoring as mon  # the imports a run pays (the library's come below)
import diffrax, equinox, optimistix  # noqa: F401
import ddts_jax._simulate, ddts_jax.io  # noqa: F401
t_import = time.perf_counter() - t0
EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
          "/jax/core/compile/backend_compile_duration": "compile_or_load_s",
          "/jax/compilation_cache/cache_retrieval_time_sec": "cache_load_s"}
split = {v: 0.0 for v in EVENTS.values()}
counts = {v: 0 for v in EVENTS.values()}
def listener(event, duration, **kw):
    if event in EVENTS:
        split[EVENTS[event]] += duration
        counts[EVENTS[event]] += 1
mon.register_event_duration_secs_listener(listener)
t1 = time.perf_counter()
code = main(sys.argv[1:])
t_main = time.perf_counter() - t1
out = {"rc": code, "total_s": time.perf_counter() - t_start, "import_s": t_import,
       "cli_import_s": t0 - t_start, "main_s": t_main, **split,
       "counts": counts}
out["rest_s"] = t_main - split["trace_s"] - split["lower_s"] - split["compile_or_load_s"]
print("SPLIT " + json.dumps(out))
"""


def run(argv, env, cwd) -> dict:
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-c", CHILD, *argv], env=env, cwd=cwd,
                       capture_output=True, text=True, check=True)  # fmt: skip
    wall = time.perf_counter() - t
    line = [x for x in p.stdout.splitlines() if x.startswith("SPLIT ")][-1]
    return {"wall_s": wall, **json.loads(line[6:])}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=0.1)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "latency_split.json")
    a = ap.parse_args()
    argv = ["simulate", "--t1", f"{a.t1:g}", "--out", "a.csv"]
    res = {"argv": ["ddts", *argv], "loadavg_before": os.getloadavg(),
           "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "runs": []}  # fmt: skip
    with tempfile.TemporaryDirectory() as work:
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "EQX_ON_ERROR")}
        env.update(DDTS_CACHE_DIR=str(Path(work) / "cache"), PYTHONPATH=str(ROOT))
        t = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import jax; jax.numpy.zeros(1).block_until_ready()"],
                       env=env, check=True)  # fmt: skip
        res["floor_s"] = time.perf_counter() - t
        for k in range(1 + a.repeats):
            r = run(argv, env, work)
            r["cache"] = "cold" if k == 0 else "warm"
            res["runs"].append(r)
            print(json.dumps({x: (round(v, 3) if isinstance(v, float) else v)
                              for x, v in r.items()}))  # fmt: skip
    res["loadavg_after"] = os.getloadavg()
    a.out.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()

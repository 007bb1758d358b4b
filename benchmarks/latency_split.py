"""Where a `ddts simulate`, `ddts freqresp --method both` and `ddts modes` spend their time
(issue 20): import, trace, lower, compile or load from the cache, and the rest (running, I/O,
Python), each in a fresh process set up as the `ddts` command sets itself up, with JAX's
monitoring events: cold (empty cache: the programs are traced, exported to disk,
`ddts_jax/runtime/_export.py`, and compiled), warm (the same command again: the exported
programs are read, not traced), and warm after a small change (simulate `--t1 CHANGED`,
freqresp `--fmin 0.4`: the same programs, `analysis/_dwell.py`; modes and `linear`, which
is `ddts freqresp --method linear`, have none).  The floor
(`python -c "import jax; jax.numpy.zeros(1).block_until_ready()"`, the fastest of 3) is timed
in the same run, and so are the imports the warm path pays (`python -X importtime`,
cumulative per top-level package).
`model_traces` counts calls of the model's vector field and equilibrium while JAX traces
(and the fixed-step engine's vector field, the dwells'; 0: no program of the model was
traced; the linearisation of `modes` and of `freqresp`'s linear method is not counted there,
`traced` names its programs); `by_program`: the twelve programs with the most trace +
lower + compile seconds, each
split; `identify` is benchmarks/latency.py's six-key fit of a 10 s log.
`traced` names the programs JAX traced (a warm
run traces only the wrapper that calls the exported program, under the program's name:
milliseconds of `trace_s`).

    python benchmarks/latency_split.py [--t1 0.1] [--changed 0.2] [--repeats 2]
        [--verbs simulate,freqresp,modes,linear,identify,
         simulate_plot,modes_plot,linear_plot] [--source DIR] [--out FILE]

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
#: `ddts identify` as benchmarks/latency.py runs it (its inputs made by its recipe)
IDENTIFY = ["identify", "--log", "log.csv", "--params", "init.toml", "--fit",
            "hydraulics.beta_e,hydraulics.K_c,friction.B_p,friction.F_f,servo.K_g,table.m_T",
            "--channels", "l_p,dp", "--max-iter", "30", "--out", "fitted.toml"]  # fmt: skip
CHILD = r"""
import json, sys, time
t_start = time.perf_counter()
from ddts_jax.cli import main, own_process_settings
own_process_settings(True)  # as the `ddts simulate` process, before JAX is imported
t0 = time.perf_counter()
import jax, jax.monitoring as mon  # the imports a run pays (the library's come below)
import diffrax, equinox, optimistix  # noqa: F401
import ddts_jax.solving._simulate as S, ddts_jax.io  # noqa: F401
t_import = time.perf_counter() - t0
model = {"traces": 0}
def counting(fn):
    def wrapped(*args, **kwargs):
        model["traces"] += 1
        return fn(*args, **kwargs)
    return wrapped
S.scaled_field = counting(S.scaled_field)
S.equilibrium = counting(S.equilibrium)
import ddts_jax.solving._fixed_batch as FB
FB.vector_field = counting(FB.vector_field)
traced = []
EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
          "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
          "/jax/core/compile/backend_compile_duration": "compile_or_load_s",
          "/jax/compilation_cache/cache_retrieval_time_sec": "cache_load_s"}
split = {v: 0.0 for v in EVENTS.values()}
counts = {v: 0 for v in EVENTS.values()}
by_program = {}
def listener(event, duration, **kw):
    if event == "/jax/core/compile/jaxpr_trace_duration":
        traced.append(kw.get("fun_name"))
    if event in EVENTS and event != "/jax/compilation_cache/cache_retrieval_time_sec":
        row = by_program.setdefault(str(kw.get("fun_name")), {})
        row[EVENTS[event]] = row.get(EVENTS[event], 0.0) + duration
        row["n_" + EVENTS[event]] = row.get("n_" + EVENTS[event], 0) + 1
    if event in EVENTS:
        split[EVENTS[event]] += duration
        counts[EVENTS[event]] += 1
mon.register_event_duration_secs_listener(listener)
t1 = time.perf_counter()
code = main(sys.argv[1:])
t_main = time.perf_counter() - t1
out = {"rc": code, "total_s": time.perf_counter() - t_start, "import_s": t_import,
       "cli_import_s": t0 - t_start, "main_s": t_main, **split,
       "counts": counts, "model_traces": model["traces"],
       "traced": sorted(set(traced) - {"convert_element_type", "stage", "_fn"}),
       "by_program": {k: v for k, v in sorted(by_program.items(),
                      key=lambda kv: -sum(v for n, v in kv[1].items()
                                               if not n.startswith("n_")))[:12]}}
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


def import_times(env, cwd) -> dict:
    """`python -X importtime` of what a warm `ddts simulate` imports (in this order: jax,
    diffrax, equinox, optimistix, lineax, ddts_jax): cumulative seconds of each top-level
    package where it is first imported, so a package imported by an earlier one (equinox,
    optimistix, lineax by diffrax) is counted in that one's too."""
    code = ("import jax, diffrax, equinox, optimistix, lineax, ddts_jax.solving._simulate, "
            "ddts_jax.io")
    p = subprocess.run([sys.executable, "-X", "importtime", "-c", code], env=env, cwd=cwd,
                       capture_output=True, text=True, check=True)  # fmt: skip
    out: dict[str, float] = {}
    for line in p.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, cumulative, name = (x.strip() for x in line[len("import time:"):].split("|"))
        if not cumulative.isdigit():
            continue
        top = name.strip().split(".")[0]
        if "." not in name.strip():
            out[top] = max(out.get(top, 0.0), int(cumulative) / 1e6)
    keep = ("jax", "jaxlib", "numpy", "scipy", "equinox", "diffrax", "optimistix", "lineax",
            "jaxtyping", "ddts_jax")
    return {k: round(out[k], 4) for k in keep if k in out}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=0.1)
    ap.add_argument("--changed", type=float, default=0.2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--source", type=Path, default=ROOT,
                    help="the folder whose ddts_jax is measured (default: this checkout; "
                         "e.g. `git archive REF ddts_jax` unpacked, for a before/after)")
    ap.add_argument("--verbs", default="simulate,freqresp,modes",
                    help="which commands (comma-separated; default all three)")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "latency_split.json")
    a = ap.parse_args()
    argv = ["simulate", "--t1", f"{a.t1:g}", "--out", "a.csv"]
    fr = ["freqresp", "--axis", "x_I", "--amplitude", "1e-3", "--method", "both"]
    verbs = {"simulate": (argv, ["simulate", "--t1", f"{a.changed:g}", "--out", "b.csv"]),
             "freqresp": (fr + ["--out", "fa.csv"], fr + ["--fmin", "0.4", "--out", "fb.csv"]),
             "modes": (["modes"], None),
             "linear": (fr[:-1] + ["linear", "--out", "la.csv"], None),
             "identify": (IDENTIFY, None),
             # latency.py's rows with files and figures (issue 20: warm <= 3x the floor)
             "simulate_plot": (["simulate", "--out", "o.csv", "--plot", "o.png"], None),
             "modes_plot": (["modes", "--out", "m.csv", "--plot", "m.png"], None),
             "linear_plot": (fr[:-1] + ["linear", "--out", "l.csv", "--plot", "l.png"], None)}
    # fmt: skip
    chosen = a.verbs.split(",")
    bad = [v for v in chosen if v not in verbs]
    if bad:
        ap.error(f"--verbs: unknown {bad}; use some of {', '.join(verbs)}")
    res = {"argv": ["ddts", *argv], "source": str(a.source), "loadavg_before": os.getloadavg(),
           "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "runs": []}  # fmt: skip
    with tempfile.TemporaryDirectory() as work:
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "EQX_ON_ERROR")}
        env.update(DDTS_CACHE_DIR=str(Path(work) / "cache"), PYTHONPATH=str(a.source))
        floors = []
        for _ in range(3):
            t = time.perf_counter()
            subprocess.run([sys.executable, "-c",
                            "import jax; jax.numpy.zeros(1).block_until_ready()"],
                           env=env, check=True)  # fmt: skip
            floors.append(time.perf_counter() - t)
        res["floor_s"], res["floor_runs_s"] = min(floors), floors
        res["import_times_s"] = import_times(env, work)
        if "identify" in chosen:  # latency.py's recipe: a 10 s log, six keys 10 % off
            sys.path.insert(0, str(ROOT / "benchmarks"))
            from latency import make_identify_inputs

            make_identify_inputs(Path(work), {**env, "DDTS_CACHE_DIR": ""})
        plan = []
        for verb in chosen:
            first, changed = verbs[verb]
            plan += [(verb, first, "cold")] + [(verb, first, "warm")] * a.repeats
            plan += [(verb, changed, "warm, changed")] if changed else []
        for verb, args, cache in plan:  # a cache folder per verb: each one's "cold" is cold
            env["DDTS_CACHE_DIR"] = str(Path(work) / f"cache-{verb}")
            r = run(args, env, work)
            r["verb"], r["cache"], r["argv"] = verb, cache, ["ddts", *args]
            r["ratio_to_floor"] = r["wall_s"] / res["floor_s"]
            res["runs"].append(r)
            print(json.dumps({x: (round(v, 3) if isinstance(v, float) else v)
                              for x, v in r.items()}))  # fmt: skip
    res["loadavg_after"] = os.getloadavg()
    a.out.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()

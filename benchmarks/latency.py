"""Time to first result: every CLI verb and the README's Python example, cold (empty
compilation cache) and warm (the cache filled by the cold run), each in a fresh process,
beside the floor every JAX program pays (`import jax; jax.numpy.zeros(1)`) measured in the
same run.  Targets are ratios to that floor (issue "Time to first result").

    python benchmarks/latency.py [--repeats 3] [--readme] [--only small-changes|sweep]
    python benchmarks/latency.py --only freqresp [--before main]

Writes `benchmarks/latency.json`; `--readme` also puts the table into README.md between
the `latency:start` / `latency:end` markers.

Section `small_changes` (issue 20, "a small change must not recompile"): the commands of the
issue's table one after the other, each in a fresh process, on one cache folder that starts
empty: `ddts simulate --t1 0.1` (cold), the same again, then another end time, another
output rate and a facility file with only `beta_e` changed, each the first run after its
change.  Target: <= 3x the floor, as a warm repeat.  `--only small-changes` measures the
floor and this section only, and keeps the other sections of the JSON as they were.

Section `sweep` (issue 20): `ddts sweep --workers 2` of 4096 samples x 2 s, the adaptive
default and `--accuracy 1e-6`, each at its default chunk, warm and cold (empty cache),
against its engine (the same chunks in two pinned processes after compile):
`benchmarks/sweep_bench.py`'s `sweep_vs_engine`; targets >= 0.8 warm and >= 0.4 cold.
`--only sweep` runs this section alone (about 8 minutes), `--skip-sweep` leaves it out.

`--only freqresp` measures the floor and the row `ddts freqresp ... --method both` (cold and
warm), replaces that row of the JSON (the row then carries its own `floor_s`) and keeps the
rest; with `--before REF` the same command is measured first with the package of git commit
REF (`git archive` into a temporary folder, run with PYTHONPATH there, its own empty cache),
in the same run, as section `freqresp_before`.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "benchmarks" / "latency.json"
FLOOR = [sys.executable, "-c", "import jax; jax.numpy.zeros(1).block_until_ready()"]
DDTS = [sys.executable, "-m", "ddts_jax"]
SIX_KEYS = ("hydraulics.beta_e", "hydraulics.K_c", "friction.B_p", "friction.F_f",
            "servo.K_g", "table.m_T")  # fmt: skip

#: the README's dwell line (30 sine dwells and the linear response; issue 20, "Frequency
#: response by dwells": warm <= 8x the floor)
FREQRESP_BOTH = "ddts freqresp --axis x_I --amplitude 0.001 --method both"
FREQRESP_BOTH_ARGV = ["freqresp", "--axis", "x_I", "--amplitude", "0.001", "--method", "both",
                      "--out", "bode.csv", "--plot", "bode.png"]  # fmt: skip

#: (name, argv after `ddts`, target ratio to the floor when warm or None, cold target or
#: None): issue 20's targets (`ddts workspace` has none there; it keeps the earlier 4x)
VERBS = [
    ("ddts --help", ["--help"], 0.5, None),
    ("ddts simulate --t1 0.1 --out a.csv", ["simulate", "--t1", "0.1", "--out", "a.csv"], 2.5,
     5.0),
    ("ddts simulate --out ddts_out.csv --plot ddts_out.png (10 s)",
     ["simulate", "--out", "ddts_out.csv", "--plot", "ddts_out.png"], 3.0, None),
    ("ddts modes --out modes.csv --plot modes.png",
     ["modes", "--out", "modes.csv", "--plot", "modes.png"], 3.0, None),
    ("ddts freqresp --axis x_I --amplitude 0.001 --method linear",
     ["freqresp", "--axis", "x_I", "--amplitude", "0.001", "--method", "linear",
      "--out", "bode.csv", "--plot", "bode.png"], 3.0, None),
    (FREQRESP_BOTH, FREQRESP_BOTH_ARGV, 8.0, None),
    ("ddts workspace --plot workspace.png", ["workspace", "--plot", "workspace.png"], 4.0, None),
]  # fmt: skip
#: identification (six keys, 10 s log) against one 10 s simulate after compile: warm, cold
IDENTIFY_TARGETS = (100.0, 150.0)
#: section `sweep`: `ddts sweep --workers 2` of n x t1 s against its engine (the same work in
#: two pinned processes after compile; `benchmarks/sweep_bench.py`, `sweep_vs_engine`):
#: at least these fractions of the engine's throughput, warm and cold (empty cache)
SWEEP_N, SWEEP_T1, SWEEP_ACCURACY = 4096, 2.0, 1e-6
SWEEP_TARGETS = (0.8, 0.4)


#: (name, argv after `ddts`) of section `small_changes`, in order, on one cache folder
SMALL_CHANGES = [
    ("--t1 0.1 (first: empty cache)", ["--t1", "0.1"]),
    ("--t1 0.1 again", ["--t1", "0.1"]),
    ("--t1 0.2", ["--t1", "0.2"]),
    ("--t1 0.35", ["--t1", "0.35"]),
    ("--t1 2", ["--t1", "2"]),
    ("--t1 2.5", ["--t1", "2.5"]),
    ("--t1 2 --rate 500", ["--t1", "2", "--rate", "500"]),
    ("--t1 2 --rate 500 again", ["--t1", "2", "--rate", "500"]),
    ("--t1 2 --params mine.toml (only beta_e changed)", ["--t1", "2", "--params", "mine.toml"]),
    ("--t1 2 again (without it)", ["--t1", "2"]),
]
SMALL_CHANGE_TARGET = 3.0


def wall(argv, cwd, env, timeout=1800) -> tuple[float, int, str]:
    t = time.perf_counter()
    p = subprocess.run(argv, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    return time.perf_counter() - t, p.returncode, (p.stderr or "")[-400:]


def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    m = re.search(r"## Python example\s+```python\n(.*?)```", text, re.S)
    if not m:
        raise SystemExit("README.md has no ```python block under '## Python example'")
    return m.group(1)


def make_identify_inputs(work: Path, env) -> list[str]:
    """A 10 s, 1 kHz log of the reference facility and an initial file 10 % off on six keys."""
    subprocess.run(DDTS + ["simulate", "--t1", "10", "--out", "log.csv"], cwd=work, env=env,
                   check=True, capture_output=True)  # fmt: skip
    subprocess.run(DDTS + ["params", "--write", "init.toml"], cwd=work, env=env, check=True,
                   capture_output=True)  # fmt: skip
    init = (work / "init.toml").read_text()
    for key in SIX_KEYS:
        name = key.split(".")[1]
        m = re.search(rf"^({re.escape(name)}\s*=\s*)([-+0-9.eE]+)", init, re.M)
        init = init[: m.start(2)] + repr(float(m.group(2)) * 1.1) + init[m.end(2):]
    (work / "init.toml").write_text(init)
    return ["identify", "--log", "log.csv", "--params", "init.toml", "--fit", ",".join(SIX_KEYS),
            "--channels", "l_p,dp", "--max-iter", "30", "--out", "fitted.toml"]  # fmt: skip


_ONE_RUN = """
import time, jax
jax.config.update("jax_enable_x64", True)
import ddts_jax as d
p, c = d.load_params(), d.load_command()
d.simulate(p, c, 10.0).l_p.block_until_ready()
ts = []
for _ in range(3):
    t = time.perf_counter(); d.simulate(p, c, 10.0).l_p.block_until_ready()
    ts.append(time.perf_counter() - t)
print(min(ts))
"""


def small_changes(work: Path, env, floor: float) -> list[dict]:
    """Section `small_changes` (module docs): one row per command, wall and ratio to floor."""
    cache = Path(env["DDTS_CACHE_DIR"])
    shutil.rmtree(cache, ignore_errors=True)
    subprocess.run(DDTS + ["params", "--write", "mine.toml"], cwd=work, env=env, check=True,
                   capture_output=True)  # fmt: skip
    text = (work / "mine.toml").read_text()
    m = re.search(r"^(beta_e\s*=\s*)([-+0-9.eE]+)", text, re.M)
    (work / "mine.toml").write_text(text[: m.start(2)] + repr(float(m.group(2)) * 1.05)
                                    + text[m.end(2):])  # fmt: skip
    rows = []
    for k, (name, argv) in enumerate(SMALL_CHANGES):
        argv = DDTS + ["simulate"] + argv + ["--out", "a.csv"]
        # the targets: cold <= 5x, a warm repeat <= 2.5x, a small change <= 3x
        target = 5.0 if k == 0 else 2.5 if "again" in name else SMALL_CHANGE_TARGET
        w, rc, err = wall(argv, work, env)
        if rc != 0:
            raise SystemExit(f"{name}: exit {rc}: {err}")
        rows.append({"name": f"ddts simulate {name}", "argv": argv, "wall_s": w,
                     "x_floor": w / floor, "target_x_floor": target})  # fmt: skip
        print(f"ddts simulate {name:<52} {w:7.2f} s ({w / floor:.2f}x floor)", flush=True)
    shutil.rmtree(cache, ignore_errors=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="warm repeats (median; default 3)")
    ap.add_argument("--readme", action="store_true", help="update README.md's table")
    ap.add_argument("--skip-identify", action="store_true", help="leave the identification out")
    ap.add_argument("--skip-sweep", action="store_true", help="leave section `sweep` out")
    ap.add_argument("--only", choices=["small-changes", "freqresp", "sweep"], default=None,
                    help="measure the floor and this section only; keep the JSON's others")
    ap.add_argument("--before", metavar="REF", default=None,
                    help="with --only freqresp: also measure git commit REF's code")
    args = ap.parse_args()

    work = Path(tempfile.mkdtemp(prefix="ddts_latency_"))
    cache = work / "cache"
    env = {**os.environ, "DDTS_CACHE_DIR": str(cache), "MPLBACKEND": "Agg"}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    load0 = os.getloadavg()[0]
    floors = [wall(FLOOR, work, env)[0] for _ in range(max(3, args.repeats))]
    floor = statistics.median(floors)
    rows = []

    def measure(name, argv, target_warm=None, target_cold=None, cold=True, env=env,
                may_fail=False):  # fmt: skip
        # may_fail: an exit status other than 0 is recorded (`exit_codes`), not fatal
        cache = Path(env["DDTS_CACHE_DIR"])
        shutil.rmtree(cache, ignore_errors=True)
        cold_s, rc, err = wall(argv, work, env) if cold else (float("nan"), 0, "")
        codes = [rc]
        if rc != 0 and not may_fail:
            raise SystemExit(f"{name}: exit {rc}: {err}")
        warm = []
        for _ in range(args.repeats):
            w, rc, err = wall(argv, work, env)
            codes.append(rc)
            if rc != 0 and not may_fail:
                raise SystemExit(f"{name} (warm): exit {rc}: {err}")
            warm.append(w)
        row = {"name": name, "argv": argv, "cold_s": cold_s, "warm_s": statistics.median(warm),
               "warm_all_s": warm, "cold_x_floor": cold_s / floor,
               "warm_x_floor": statistics.median(warm) / floor,
               "target_warm_x_floor": target_warm,
               "target_cold_x_floor": target_cold, "exit_codes": codes}  # fmt: skip
        rows.append(row)
        print(f"{name:<62} cold {cold_s:7.2f} s  warm {row['warm_s']:7.2f} s  "
              f"({row['warm_x_floor']:.2f}x floor)", flush=True)  # fmt: skip
        return row

    print(f"floor (import jax + one op): {floor:.2f} s (load {load0:.2f})", flush=True)
    if args.only == "sweep":
        result = json.loads(OUT.read_text())
        result["sweep"] = section_sweep()
        OUT.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote section sweep of {OUT}")
        if args.readme:
            update_readme(result)
        shutil.rmtree(work, ignore_errors=True)
        return
    if args.only == "small-changes":
        result = json.loads(OUT.read_text())
        result["small_changes"] = section_small_changes(work, env, floor, floors, load0)
        OUT.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote section small_changes of {OUT}")
        if args.readme:
            update_readme(result)
        shutil.rmtree(work, ignore_errors=True)
        return
    if args.only == "freqresp":
        result = json.loads(OUT.read_text())
        before = None
        if args.before:
            src = work / "before"
            src.mkdir()
            sha = subprocess.run(["git", "rev-parse", args.before], cwd=ROOT, check=True,
                                 capture_output=True, text=True).stdout.strip()  # fmt: skip
            archive = subprocess.run(["git", "archive", sha, "ddts_jax"], cwd=ROOT, check=True,
                                     capture_output=True).stdout  # fmt: skip
            subprocess.run(["tar", "-x", "-C", str(src)], input=archive, check=True)
            env_b = {**env, "PYTHONPATH": str(src), "DDTS_CACHE_DIR": str(work / "cache_b")}
            b = measure(FREQRESP_BOTH + f" (before: {sha[:10]})", DDTS + FREQRESP_BOTH_ARGV,
                        8.0, None, env=env_b)  # fmt: skip
            before = {**b, "commit": sha, "floor_s": floor}
        env_a = {**env, "PYTHONPATH": str(ROOT)}
        row = measure(FREQRESP_BOTH, DDTS + FREQRESP_BOTH_ARGV, 8.0, None, env=env_a)
        row["floor_s"], row["floor_all_s"] = floor, floors
        row["date"] = datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
        row["load_average_start"] = load0
        row["commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT,
                                       capture_output=True, text=True).stdout.strip()
        names = [r["name"] for r in result["rows"]]
        if FREQRESP_BOTH in names:
            result["rows"][names.index(FREQRESP_BOTH)] = row
        else:
            i = names.index(VERBS[[v[0] for v in VERBS].index(FREQRESP_BOTH) - 1][0]) + 1
            result["rows"].insert(i, row)
        if before is not None:
            result["freqresp_before"] = before
            print(f"warm, after / before: {row['warm_s'] / before['warm_s']:.3f}; "
                  f"cold: {row['cold_s'] / before['cold_s']:.3f}", flush=True)  # fmt: skip
        OUT.write_text(json.dumps(result, indent=2) + "\n")
        print(f"wrote row {FREQRESP_BOTH!r} of {OUT}")
        if args.readme:
            update_readme(result)
        shutil.rmtree(work, ignore_errors=True)
        return
    for name, argv, target, cold_target in VERBS:
        measure(name, DDTS + argv, target, cold_target, cold=argv != ["--help"])
    (work / "example.py").write_text(readme_example())
    measure("README Python example", [sys.executable, "example.py"])

    one = float(subprocess.run([sys.executable, "-c", _ONE_RUN], cwd=work, env=env, check=True,
                               capture_output=True, text=True).stdout.split()[-1])  # fmt: skip
    identify = None
    if not args.skip_identify:
        argv = make_identify_inputs(work, env)
        identify = measure("ddts identify, six keys, 10 s 1 kHz log", DDTS + argv,
                           may_fail=True)  # (exit 1: not converged; recorded)
        identify["x_one_10s_simulate_warm"] = identify["warm_s"] / one
        identify["x_one_10s_simulate_cold"] = identify["cold_s"] / one
        identify["target_x_one_10s_simulate"] = IDENTIFY_TARGETS

    import jax

    result = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                 text=True).stdout.strip(),  # fmt: skip
        "machine": platform.processor() or platform.machine(),
        "cores": len(os.sched_getaffinity(0)),
        "load_average_start": load0,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "floor_s": floor,
        "floor_all_s": floors,
        "one_10s_simulate_after_compile_s": one,
        "rows": rows,
        "small_changes": section_small_changes(work, env, floor, floors, load0),
    }
    if not args.skip_sweep:
        result["sweep"] = section_sweep()
    OUT.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {OUT}")
    if args.readme:
        update_readme(result)
    shutil.rmtree(work, ignore_errors=True)


def section_small_changes(work, env, floor, floors, load0) -> dict:
    import jax

    return {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True,
                                 text=True).stdout.strip(),  # fmt: skip
        "machine": platform.processor() or platform.machine(),
        "cores": len(os.sched_getaffinity(0)),
        "load_average_start": load0,
        "jax": jax.__version__,
        "floor_s": floor,
        "floor_all_s": floors,
        "rows": small_changes(work, env, floor),
    }


def section_sweep() -> dict:
    """Section `sweep` (module docs): `sweep_bench.sweep_vs_engine` for the `--accuracy`
    sweep (its default chunk) and the adaptive default (its default chunk), warm and cold."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    import sweep_bench

    from ddts_jax.sweep._spec import DEFAULT_ACCURACY_CHUNK, DEFAULT_CHUNK

    r = sweep_bench.sweep_vs_engine(n=SWEEP_N, t1=SWEEP_T1, workers=2,
                                    chunk=DEFAULT_ACCURACY_CHUNK, accuracy=SWEEP_ACCURACY,
                                    cold=True, adaptive=True, adaptive_n=SWEEP_N,
                                    adaptive_chunk=DEFAULT_CHUNK, adaptive_cold=True,
                                    rounds=2)  # fmt: skip
    a = r["adaptive"]
    rows = [
        {"name": f"ddts sweep --workers 2 --accuracy {SWEEP_ACCURACY:g}", "chunk": r["chunk"],
         "engine_sim_s_per_s": r["engine"]["sim_s_per_s"],
         "warm_sim_s_per_s": r["sweep_warm"]["sim_s_per_s"],
         "cold_sim_s_per_s": r["sweep_cold"]["sim_s_per_s"],
         "warm_x_engine": r["sweep_warm"]["x_engine"],
         "cold_x_engine": r["sweep_cold"]["x_engine"]},
        {"name": "ddts sweep --workers 2 (adaptive default)", "chunk": a["chunk"],
         "engine_sim_s_per_s": a["engine"]["sim_s_per_s"],
         "warm_sim_s_per_s": a["sweep_warm"]["sim_s_per_s"],
         "cold_sim_s_per_s": a["sweep_cold"]["sim_s_per_s"],
         "warm_x_engine": a["sweep_warm"]["x_engine"],
         "cold_x_engine": a["sweep_cold"]["x_engine"]},
    ]  # fmt: skip
    for row in rows:
        row["target_warm_x_engine"], row["target_cold_x_engine"] = SWEEP_TARGETS
    print("\n".join(f"{x['name']:<52} warm {x['warm_x_engine']:.2f}x, cold "
                    f"{x['cold_x_engine']:.2f}x the engine" for x in rows), flush=True)
    return {"date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "n": SWEEP_N, "t1": SWEEP_T1, "workers": 2, "rows": rows, "detail": r}


def sweep_table(section) -> str:
    lines = [
        f"Sweeps, measured {section['date']} (load {section['detail']['loadavg_before'][0]:.2f} "
        f"at start; section `sweep`): n = {section['n']} samples of {section['t1']:g} s, "
        "two workers, start-up and compile included (`run_sweep` in a fresh process set up "
        "as `ddts sweep` is, `benchmarks/sweep_bench.py`), against the engine: the same "
        "chunks in two pinned processes, timed after compile.",
        "",
        "| sweep | chunk | engine sim-s/s | warm sim-s/s | cold sim-s/s | warm / engine | "
        "cold / engine | target |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for r in section["rows"]:
        lines.append(f"| `{r['name']}` | {r['chunk']} | {r['engine_sim_s_per_s']:.0f} | "
                     f"{r['warm_sim_s_per_s']:.0f} | {r['cold_sim_s_per_s']:.0f} | "
                     f"{r['warm_x_engine']:.2f} | {r['cold_x_engine']:.2f} | warm >= "
                     f"{r['target_warm_x_engine']:g}, cold >= {r['target_cold_x_engine']:g} |")
    return "\n".join(lines)


def small_changes_table(section, before=None) -> str:
    """The table of section `small_changes`, with the same section measured on older code
    (`small_changes_before`: wall / floor of its own run) as a column when given."""
    lines = [
        f"Small changes, measured {section['date']} (load {section['load_average_start']:.2f} "
        f"at start; commit {section['commit'][:10]}; floor {section['floor_s']:.2f} s): "
        "one command after the other, each in a fresh process, on one cache folder that "
        "starts empty (section `small_changes` of `benchmarks/latency.json`).",
        "",
    ]
    if before is not None:
        lines[0] += (f"  Before: the same sequence with commit {before['commit'][:10]}, "
                     f"measured {before['date']} (floor {before['floor_s']:.2f} s).")
        lines += ["| command | wall s | wall / floor | before: wall / floor | target |",
                  "|---|---:|---:|---:|---|"]  # fmt: skip
    else:
        lines += ["| command | wall s | wall / floor | target |", "|---|---:|---:|---|"]
    for k, r in enumerate(section["rows"]):
        was = ""
        if before is not None:
            b = before["rows"][k] if k < len(before["rows"]) else None
            was = f" {b['x_floor']:.2f} |" if b and b["name"] == r["name"] else " - |"
        lines.append(f"| `{r['name']}` | {r['wall_s']:.2f} | {r['x_floor']:.2f} |{was} "
                     f"<= {r['target_x_floor']:g}x floor |")  # fmt: skip
    return "\n".join(lines)


def table(result) -> str:
    floor = result["floor_s"]
    lines = [
        f"Measured {result['date']} on {result['machine']}, {result['cores']} cores, load "
        f"{result['load_average_start']:.2f} at start; jax {result['jax']}; commit "
        f"{result['commit'][:10]} (`python benchmarks/latency.py`, `benchmarks/latency.json`). "
        f"Floor = `python -c \"import jax; jax.numpy.zeros(1).block_until_ready()\"`: "
        f"{floor:.2f} s.  Each command in a fresh process; cold = empty compilation cache, "
        f"warm = median of the runs after it.",
        "",
        "| command | cold s | warm s | warm / floor | target |",
        "|---|---:|---:|---:|---|",
    ]
    for r in result["rows"]:
        target = []
        if r["target_warm_x_floor"] is not None:
            target.append(f"warm <= {r['target_warm_x_floor']:g}x floor")
        if r.get("target_cold_x_floor") is not None:
            target.append(f"cold <= {r['target_cold_x_floor']:g}x floor "
                          f"({r['cold_x_floor']:.2f}x)")  # fmt: skip
        if "x_one_10s_simulate_warm" in r:
            tw, tc = r.get("target_x_one_10s_simulate", (100, 200))
            if any(r.get("exit_codes", [0])):
                target.append(f"exit status {r['exit_codes']}")
            target.append(f"warm {r['x_one_10s_simulate_warm']:.0f}x, cold "
                          f"{r['x_one_10s_simulate_cold']:.0f}x one 10 s simulate "
                          f"({result['one_10s_simulate_after_compile_s'] * 1e3:.0f} ms); "
                          f"targets {tw:g}x / {tc:g}x")  # fmt: skip
        cold = "-" if r["cold_s"] != r["cold_s"] else f"{r['cold_s']:.2f}"
        lines.append(f"| `{r['name']}` | {cold} | {r['warm_s']:.2f} | "
                     f"{r['warm_x_floor']:.2f} | {'; '.join(target)} |")  # fmt: skip
    if "small_changes" in result:
        lines += ["", small_changes_table(result["small_changes"],
                                          result.get("small_changes_before"))]
    if "sweep" in result:
        lines += ["", sweep_table(result["sweep"])]
    return "\n".join(lines)


def update_readme(result) -> None:
    path = ROOT / "README.md"
    text = path.read_text()
    start, end = "<!-- latency:start -->", "<!-- latency:end -->"
    if start not in text:
        raise SystemExit("README.md has no latency markers")
    a, b = text.index(start) + len(start), text.index(end)
    path.write_text(text[:a] + "\n" + table(result) + "\n" + text[b:])
    print("updated README.md")


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--table":  # print the table of the JSON
        print(table(json.loads(OUT.read_text())))
    else:
        main()

"""Single-kernel loops on the verbs that take no reverse-mode derivative (issue 21): the same
`ddts` command, warm (its compilation cache filled by a first run of the same variant), in
fresh processes, with the CLI's own settings (`own_process_settings`) and single-kernel
loops on (as `ddts` runs it now) or off (as before), the variants interleaved.

    python benchmarks/verb_loops_ab.py [--rounds 2] [--only identify,sweep]

Writes `benchmarks/verb_loops_ab.json` (wall seconds per run, medians, ratio off / on, the
load average before and after).  The identification is latency.py's (six keys, 10 s, 1 kHz
log, 10 % off); the sweep is 256 samples x 2 s of `servo.K_g`, two workers.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from latency import make_identify_inputs  # noqa: E402

RUN = ("import sys; from ddts_jax.cli import main, own_process_settings; "
       "own_process_settings({loops}); sys.exit(main(sys.argv[1:]))")  # fmt: skip


def commands(work: Path, env) -> dict[str, list[str]]:
    return {
        "identify": make_identify_inputs(work, env),
        "sweep": ["sweep", "--t1", "2", "--n", "256", "--vary", "servo.K_g=uniform:1.8:2.2",
                  "--workers", "2", "--out", "sweep_{tag}.parquet"],
    }  # fmt: skip


_RUNS = [0]


def run(argv, loops: bool, work: Path, env) -> float:
    _RUNS[0] += 1  # a new output file each run (a sweep on an existing file resumes it)
    argv = [a.format(tag=_RUNS[0]) for a in argv]
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-c", RUN.format(loops=loops), *argv], cwd=work,
                       env=env, capture_output=True, text=True)  # fmt: skip
    wall = time.perf_counter() - t0
    if r.returncode != 0 and not (r.returncode == 1 and "no usable fit" in r.stderr):
        raise SystemExit(f"{argv[0]} (loops={loops}) exited {r.returncode}: {r.stderr[-800:]}")
    return wall if r.returncode == 0 else -wall  # negative: the fit stopped unconverged


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--only", default="identify,sweep")
    ap.add_argument("--out", type=Path, default=HERE / "verb_loops_ab.json")
    a = ap.parse_args()
    out = {"started": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
           "loadavg_before": os.getloadavg(), "rounds": a.rounds, "verbs": {}}  # fmt: skip
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "DDTS_CACHE_DIR")}
        env["DDTS_CACHE_DIR"] = str(work / "cache")
        cmds = commands(work, env)
        for verb in a.only.split(","):
            argv = cmds[verb]
            for loops in (True, False):  # fill the cache of each variant
                run(argv, loops, work, env)
            walls: dict[str, list[float]] = {"on": [], "off": []}
            for _ in range(a.rounds):
                for loops in (True, False):
                    key = "on" if loops else "off"
                    walls[key].append(run(argv, loops, work, env))
                    print(verb, key, f"{walls[key][-1]:.2f} s", flush=True)
            med = {k: statistics.median(v) for k, v in walls.items()}
            out["verbs"][verb] = {"argv": argv, "wall_s": walls, "median_s": med,
                                  "off_over_on": med["off"] / med["on"]}  # fmt: skip
    out["loadavg_after"] = os.getloadavg()
    a.out.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps({v: d["median_s"] | {"off_over_on": d["off_over_on"]}
                      for v, d in out["verbs"].items()}, indent=2))  # fmt: skip


if __name__ == "__main__":
    main()

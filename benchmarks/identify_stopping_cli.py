"""Wall time and iterations of `ddts identify --fit hydraulics.beta_e` on the small case of
identify_stopping.py (3 s, 500 Hz, noisy log; start 1.2 x beta_e) for two source trees, e.g.
the commit before the Gauss-Newton stopping test (`git archive ff68235 ddts_jax | tar -x -C
/tmp/oldpkg`) and after, run alternately (each once cold
for the compilation cache, then `--repeat` warm runs each).

    python benchmarks/identify_stopping.py ...   # (writes nothing needed here)
    python benchmarks/identify_stopping_cli.py --log small.csv --params start.toml \
        --tree before=/tmp/oldpkg --tree after=. --out benchmarks/identify_stopping_cli.json

`--fit KEYS --extra '...'` runs another case, e.g. latency.py's six keys from a 10 s, 1 kHz
log (`latency.make_identify_inputs`) with `--extra '--channels l_p,dp --max-iter 30'`.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path


def run(tree: str, log: str, params: str, fit: str = "hydraulics.beta_e",
        extra: tuple[str, ...] = ()) -> dict:
    env = dict(os.environ, PYTHONPATH=str(Path(tree).resolve()))
    log, params = str(Path(log).resolve()), str(Path(params).resolve())
    cmd = [sys.executable, "-m", "ddts_jax", "identify", "--log", log, "--params", params,
           "--fit", fit, *extra]  # fmt: skip
    t0 = time.perf_counter()
    # cwd: a folder without a ddts_jax package (`python -m` puts the cwd first on sys.path)
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=Path(log).parent)
    wall = time.perf_counter() - t0
    iters = sum(1 for line in p.stderr.splitlines() if ": iteration " in line)
    return {"rc": p.returncode, "wall_s": wall, "iterations": iters,
            "summary": p.stdout.splitlines()[:1], "stderr_tail": p.stderr[-600:]}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--log", required=True)
    ap.add_argument("--params", required=True)
    ap.add_argument("--tree", action="append", required=True, help="NAME=PATH")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--fit", default="hydraulics.beta_e", help="the keys (default beta_e)")
    ap.add_argument("--extra", default="", help="further `ddts identify` arguments, one "
                    "string (e.g. '--channels l_p,dp --max-iter 30')")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    trees = dict(t.split("=", 1) for t in args.tree)
    out = {name: {"cold": None, "warm": []} for name in trees}
    for name, tree in trees.items():
        out[name]["cold"] = run(tree, args.log, args.params, args.fit, tuple(args.extra.split()))
        print(name, "cold", out[name]["cold"], flush=True)
    for _ in range(args.repeat):
        for name, tree in trees.items():
            out[name]["warm"].append(run(tree, args.log, args.params, args.fit,
                                         tuple(args.extra.split())))
            print(name, "warm", out[name]["warm"][-1], flush=True)
    out["command"] = " ".join(sys.argv)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

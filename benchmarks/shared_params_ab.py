"""A/B of `fixed_step_batch(param_axes=...)` (issue 21: parameters that do not vary across
a batch kept unbatched): the batch with every `Params` leaf copied B times (``batched``,
the code before) against the same batch with only the varied keys' leaves batched
(``shared``, `_param_axes.varied_axes`).

The problem: the benchmarks' perturbed members (`_problem.PERTURB_KEYS`, +-5 %), B = 128,
the reference facility under the default sine command, 2 s at dt = 5.5 ms (Tsit5,
`step_for_accuracy(1e-6)`), two programs per process:

- ``plain``: `fixed_step_batch(..., save_every=None)` (final state only);
- ``sweep``: the sweep's `--accuracy` chunk form: `metrics=True` at the 100 Hz sample times
  (`metric_times`, dense output), the error estimate of every step.

Each variant runs in a fresh process pinned to one core (`os.sched_setaffinity`, default
core 1), with the sweep workers' environment (`own_process_environment(WORKER_XLA_FLAGS)`);
variants interleaved over `--rounds` rounds (order flipped every round).  Per program: the
compile time, and `--repeats` calls after one warm-up: wall and CPU time (the process's,
`time.process_time`) per member-step, medians; the load average before and after each
process; the final states' largest deviation between the variants (scaled units).

    python benchmarks/shared_params_ab.py [--rounds 2] [--B 128] [--core 1]

Writes benchmarks/shared_params_ab.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
VARIANTS = ("batched", "shared")
T1 = 2.0


def child(variant: str, B: int, repeats: int, core: int) -> dict:
    os.sched_setaffinity(0, {core})
    import jax
    import numpy as np
    from _problem import PERTURB_KEYS, RATE_BATCH, perturbation_factors

    import ddts_jax as d
    from ddts_jax.solving._fixed_batch import fixed_step_batch
    from ddts_jax.solving._param_axes import varied_axes
    from ddts_jax.solving._segments import sample_times

    p, c = d.load_params(), d.load_command()
    dt = d.step_for_accuracy(1e-6)
    f = jax.device_put(perturbation_factors(B))

    def member(fi):
        q = p
        for i, key in enumerate(PERTURB_KEYS):
            q = d.set_value(q, key, d.get_value(p, key) * fi[i])
        return q

    axes = varied_axes(p, PERTURB_KEYS) if variant == "shared" else None
    ts = sample_times(0.0, T1, RATE_BATCH)
    programs = {
        "plain": dict(save_every=None),
        "sweep": dict(save_every=None, metrics=True, metric_times=ts),
    }
    out = {"variant": variant, "B": B, "dt": dt, "t1": T1, "core": core,
           "affinity": sorted(os.sched_getaffinity(0)),
           "xla_flags": os.environ.get("XLA_FLAGS", ""), "programs": {}}  # fmt: skip
    scale = d.State.typical_scale().to_flat()
    for name, kw in programs.items():

        def run(f, kw=kw):
            ps = jax.vmap(member, out_axes=0 if axes is None else axes)(f)
            r = fixed_step_batch(ps, c, T1, dt, param_axes=axes, **kw)
            return r.y_end.to_flat() / scale, r.status, r.metrics

        t = time.perf_counter()
        compiled = jax.jit(run).lower(f).compile()
        t_compile = time.perf_counter() - t
        n = max(1, math.ceil(T1 / dt - 1e-9))  # as fixed_step_batch (save_every=None)
        jax.block_until_ready(compiled(f))  # warm-up
        walls, cpus = [], []
        for _ in range(repeats):
            t, c0 = time.perf_counter(), time.process_time()
            y, status, metrics = jax.block_until_ready(compiled(f))
            walls.append(time.perf_counter() - t)
            cpus.append(time.process_time() - c0)
        out["programs"][name] = {
            "compile_s": t_compile, "n_steps": n, "wall_s": walls, "cpu_s": cpus,
            "us_per_member_step_wall": statistics.median(walls) / (B * n) * 1e6,
            "us_per_member_step_cpu": statistics.median(cpus) / (B * n) * 1e6,
            "status_ok": bool(np.all(np.asarray(status) == 0)),
            "y_end_scaled": np.asarray(y).tolist(),
            "metrics_first_member": {k: float(v[0]) for k, v in metrics.items()},
        }  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--B", type=int, default=128)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--core", type=int, default=1)
    ap.add_argument("--out", type=Path, default=HERE / "shared_params_ab.json")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print("RESULT " + json.dumps(child(a.child, a.B, a.repeats, a.core)), flush=True)
        return
    sys.path.insert(0, str(HERE.parent))
    from ddts_jax.runtime._workers import WORKER_XLA_FLAGS, own_process_environment

    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    runs = []
    for rnd in range(a.rounds):
        for v in (VARIANTS if rnd % 2 == 0 else VARIANTS[::-1]):
            env = {**os.environ, **own_process_environment(WORKER_XLA_FLAGS)}
            env["PYTHONPATH"] = str(HERE.parent) + os.pathsep + env.get("PYTHONPATH", "")
            load0, t = os.getloadavg(), time.perf_counter()
            p = subprocess.run([sys.executable, __file__, "--child", v, "--B", str(a.B),
                                "--repeats", str(a.repeats), "--core", str(a.core)],
                               env=env, capture_output=True, text=True)  # fmt: skip
            line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
            r = json.loads(line[0][7:]) if line else {"variant": v, "error": p.stderr[-2000:]}
            r.update(round=rnd, load_before=load0, load_after=os.getloadavg(),
                     process_wall_s=time.perf_counter() - t)  # fmt: skip
            runs.append(r)
            for name, row in r.get("programs", {}).items():
                print(f"round {rnd} {v:8s} {name:6s} cpu {row['us_per_member_step_cpu']:.3f} "
                      f"wall {row['us_per_member_step_wall']:.3f} us/member-step  compile "
                      f"{row['compile_s']:.1f} s  load {load0[0]:.1f}", flush=True)
            if "error" in r:
                print(f"round {rnd} {v} FAILED\n{r['error']}", flush=True)
            a.out.write_text(json.dumps({"partial": True, "runs": runs}, indent=1))
    res = {"started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "B": a.B, "t1": T1, "rounds": a.rounds, "summary": summarize(runs), "runs": runs}
    a.out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res["summary"], indent=1))
    print(f"wrote {a.out}")


def summarize(runs: list[dict]) -> dict:
    """Medians over rounds per (variant, program), shared/batched ratios, and the largest
    deviation of the final scaled states between the variants."""
    import numpy as np

    s = {}
    ok = [r for r in runs if "programs" in r]
    for prog in ("plain", "sweep"):
        for v in VARIANTS:
            rows = [r["programs"][prog] for r in ok if r["variant"] == v]
            if rows:
                s[f"{v}/{prog}"] = {
                    "us_per_member_step_cpu_median": statistics.median(
                        x["us_per_member_step_cpu"] for x in rows),
                    "us_per_member_step_cpu": [x["us_per_member_step_cpu"] for x in rows],
                    "us_per_member_step_wall": [x["us_per_member_step_wall"] for x in rows],
                    "compile_s": [x["compile_s"] for x in rows],
                }  # fmt: skip
        b, sh = s.get(f"batched/{prog}"), s.get(f"shared/{prog}")
        if b and sh:
            sh["shared_over_batched_cpu"] = (sh["us_per_member_step_cpu_median"]
                                             / b["us_per_member_step_cpu_median"])  # fmt: skip
            yb = [np.asarray(r["programs"][prog]["y_end_scaled"]) for r in ok
                  if r["variant"] == "batched"]  # fmt: skip
            ys = [np.asarray(r["programs"][prog]["y_end_scaled"]) for r in ok
                  if r["variant"] == "shared"]  # fmt: skip
            sh["max_abs_dev_y_end_scaled_vs_batched"] = float(np.max(np.abs(ys[0] - yb[0])))
    return s


if __name__ == "__main__":
    main()

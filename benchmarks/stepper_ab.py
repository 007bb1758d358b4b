"""A/B of how `fixed_step_batch` combines a Runge-Kutta step's stages (issue 21 "an
integrator step with no overhead", issue 22 item 1): five implementations of the same step
(the same diffrax Tsit5 tableau, results equal to rounding):

- ``sums``: running stage sums by fused multiply-adds into a shift register of pending
  stage inputs, no dynamically indexed stage buffer, no tensordot (`sums_step`);
- ``buffer``: the stage derivatives in an (S, B, 90) buffer, each stage input a tensordot of
  a tableau row with it (the library's step until issue 22, `buffer_step`);
- ``diffrax``: diffrax's own `Tsit5().step` in the scan, FSAL state passed in, with its
  default (checkpointed) stage loop (`diffrax_step`):
  what `ddts_jax.solving._rk.rk_step` runs by default since issue 22 (kept apart here so
  that the variants measured stay fixed);
- ``lax``: the same with `scan_kind="lax"` (what `rk_step` runs with
  `adjoint=diffrax.ForwardMode()`, as the sweep's `--accuracy` chunks do);
- ``bounded``: the same with `scan_kind="bounded"` (`diffrax.DirectAdjoint()`: both modes).

Each (variant, XLA flags) pair runs in a fresh process pinned to one core (`claim_core`,
else the core by position; `--parallel` such processes at once, each on a core of its own),
with `own_process_environment(flags)`: flags `base` =
`WORKER_XLA_FLAGS`, `single_kernel` = `WORKER_XLA_FLAGS SINGLE_KERNEL_LOOPS` (the project's
flags first).  Per process and B: the compile time of the program (`lower().compile()`), and
the wall of one compiled call of `fixed_step_batch(..., save_every=None)` over 10 s of the
reference facility under the default sine command (B members, beta_e spread +-5 %) at
dt = step_for_accuracy(1e-6), as microseconds per member-step, by the wall clock and by the
process's CPU time (on a loaded machine the CPU time is what the shared core gave it).
Variants interleaved, `--rounds` rounds, medians; the load average before and after each
process.

    python benchmarks/stepper_ab.py [--rounds 2] [--B 128,512] [--t1 10] [--parallel 2]
        [--variants sums,buffer,diffrax] [--out FILE]

Writes benchmarks/stepper_ab.json.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
VARIANTS = ("sums", "buffer", "diffrax", "lax", "bounded")


# ------------------------------------------------------------------ the alternative steps
def sums_step(solver, f, t, h, y0, f0, theta=None):
    """`rk_step`'s contract by running sums: each stage derivative, once computed, added by a
    fused multiply-add into the pending inputs of the later stages (a shift register: the
    next stage's input always in row 0), the error estimate and the dense-output points."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ddts_jax.solving._rk import Step, dense_weights, stage_table

    tab = stage_table(solver)
    S = tab.S
    # shift[i, r] = h a[i + 1 + r, i]: what stage i adds to the pending input in row r (the
    # input of stage i + 1 + r); rows past the last stage are padding
    shift = np.zeros((S, S - 1))
    for i in range(S):
        for r in range(S - 1):
            if i + 1 + r < S:
                shift[i, r] = h * tab.a[i + 1 + r, i]
    shift_, c_, e_ = jnp.asarray(shift), jnp.asarray(tab.c * h), jnp.asarray(tab.e * h)
    bshape = (S - 1,) + (1,) * y0.ndim
    pending = y0[None] + shift_[0].reshape(bshape) * f0[None]  # (S - 1, ...)
    err = e_[0] * f0
    dense = None
    if theta is not None:
        w_ = h * dense_weights(solver, theta)  # (m, S)
        wshape = (w_.shape[0],) + (1,) * y0.ndim
        dense = (w_, y0[None] + w_[:, 0].reshape(wshape) * f0[None])

    def stage(i, carry):
        pending, _, err, yth = carry
        z = pending[0]
        k = f(t + c_[i], z)
        nxt = jnp.concatenate([pending[1:], y0[None]], axis=0)
        pending = nxt + shift_[i].reshape(bshape) * k[None]
        err = err + e_[i] * k
        if yth is not None:
            yth = yth + dense[0][:, i].reshape(wshape) * k[None]
        return pending, (z, k), err, yth

    carry0 = (pending, (y0, f0), err, None if dense is None else dense[1])
    _, (y1, f1), err, yth = jax.lax.fori_loop(1, S, stage, carry0)
    return Step(y1, err, f1, yth)


def buffer_step(solver, f, t, h, y0, f0, theta=None, stages=False):
    """`rk_step`'s contract with a stage buffer and tensordot (the library's step until issue
    22 made it diffrax's own); `stages`: return (Step, the (S, ...) stage derivatives), for
    experiments/exp7_shared_step_rk.py."""
    import jax
    import jax.numpy as jnp

    from ddts_jax.solving._rk import Step, dense_weights, stage_table

    tab = stage_table(solver)
    A_, c_, e_ = jnp.asarray(tab.a), jnp.asarray(tab.c), jnp.asarray(tab.e)

    def stage(i, carry):
        ks, _ = carry
        z = y0 + h * jnp.tensordot(A_[i], ks, axes=1)
        return ks.at[i].set(f(t + c_[i] * h, z)), z

    ks0 = jnp.zeros((tab.S,) + y0.shape, y0.dtype).at[0].set(f0)
    ks, y1 = jax.lax.fori_loop(1, tab.S, stage, (ks0, y0))  # y1: the last stage's input
    yth = None
    if theta is not None:
        yth = y0[None] + h * jnp.einsum("mi,i...->m...", dense_weights(solver, theta), ks)
    step = Step(y1, h * jnp.tensordot(e_, ks, axes=1), ks[-1], yth)
    return (step, ks) if stages else step


def diffrax_step(solver, f, t, h, y0, f0, theta=None, scan_kind=None):
    """`rk_step`'s contract by diffrax's own `solver.step` (FSAL state (False, f0)), its
    stage loop of `scan_kind` (None: diffrax's default, checkpointed)."""
    import diffrax
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from ddts_jax.solving._rk import Step

    if scan_kind is not None:
        solver = eqx.tree_at(lambda s: s.scan_kind, solver, scan_kind,
                             is_leaf=lambda x: x is None)  # fmt: skip

    term = diffrax.ODETerm(lambda tt, y, args: f(tt, y))
    y1, y_err, dense, (_, f1), _ = solver.step(term, t, t + h, y0, None,
                                               (jnp.asarray(False), f0), made_jump=False)
    yth = None
    if theta is not None:
        interp = solver.interpolation_cls(t0=t, t1=t + h, **dense)
        yth = jax.vmap(interp.evaluate)(t + jnp.asarray(theta) * h)
    return Step(y1, y_err, f1, yth)


def lax_step(solver, f, t, h, y0, f0, theta=None):
    """`diffrax_step` with the lax stage loop."""
    return diffrax_step(solver, f, t, h, y0, f0, theta, scan_kind="lax")


def bounded_step(solver, f, t, h, y0, f0, theta=None):
    """`diffrax_step` with the bounded stage loop."""
    return diffrax_step(solver, f, t, h, y0, f0, theta, scan_kind="bounded")


# ------------------------------------------------------------------ child process
def child(variant: str, Bs: list[int], t1: float, core: int) -> dict:
    from ddts_jax.runtime._workers import available_cores, claim_core, pin_to_core

    claimed = claim_core(available_cores() or [core], core)
    pinned = pin_to_core(claimed if claimed is not None else core)
    import jax
    import jax.numpy as jnp

    import ddts_jax as d
    import ddts_jax.solving._fixed_batch as fb

    # this process only (a benchmark's own process)
    fb.rk_step = {"sums": sums_step, "buffer": buffer_step, "diffrax": diffrax_step,
                  "lax": lax_step, "bounded": bounded_step}[variant]
    p, c = d.load_params(), d.load_command()
    dt = d.step_for_accuracy(1e-6)
    out = {"variant": variant, "core": claimed if claimed is not None else core,
           "claimed": claimed is not None, "pinned": pinned, "dt": dt, "t1": t1,
           "xla_flags": os.environ.get("XLA_FLAGS", ""), "B": {}}  # fmt: skip
    for B in Bs:
        beta = jnp.linspace(0.95, 1.05, B) * float(d.get_value(p, "hydraulics.beta_e"))
        pb = jax.vmap(lambda b: d.set_value(p, "hydraulics.beta_e", b))(beta)

        def run(pb):
            r = fb.fixed_step_batch(pb, c, t1, dt, save_every=None)
            return r.y_end.to_flat(), r.status

        t = time.perf_counter()
        lowered = jax.jit(run).lower(pb)
        t_lower = time.perf_counter() - t
        t, c0 = time.perf_counter(), time.process_time()
        compiled = lowered.compile()
        t_compile, c_compile = time.perf_counter() - t, time.process_time() - c0
        text = compiled.as_text() or ""
        t, c0 = time.perf_counter(), time.process_time()
        y, status = jax.block_until_ready(compiled(pb))
        wall, cpu = time.perf_counter() - t, time.process_time() - c0
        n = max(1, int(math.ceil(t1 / dt - 1e-9)))  # as fixed_step_batch (save_every=None)
        out["B"][str(B)] = {
            "lower_s": t_lower, "compile_s": t_compile, "wall_s": wall, "n_steps": n,
            "us_per_member_step": wall / (B * n) * 1e6,
            # this process's CPU time (all its threads): what the shared core gave it
            "compile_cpu_s": c_compile, "cpu_s": cpu,
            "us_per_member_step_cpu": cpu / (B * n) * 1e6,
            "small_call_in_compiled_text": "small_call" in text,
            "status_ok": bool(jnp.all(status == 0)),
            "y_end_checksum": [float(x) for x in jnp.sum(y, axis=0)[:8]],
            "y_end_first": [float(x) for x in y[0]],
        }  # fmt: skip
    return out


# ------------------------------------------------------------------ parent
def summarize(runs: list[dict], variants, flag_sets) -> dict:
    """Medians over rounds per (variant, flags, B), the ratio to ``sums`` and, where the
    runs carry the final states, their largest relative difference from the first run's."""
    summary = {}
    first = runs[0]["B"] if runs else {}
    for v in variants:
        for fname in flag_sets:
            rows = [r for r in runs if r["variant"] == v and r["flags"] == fname]
            for B in (rows[0]["B"] if rows else ()):
                us = [r["B"][B]["us_per_member_step"] for r in rows]
                comp = [r["B"][B]["compile_s"] for r in rows]
                row = {"us_per_member_step_median": statistics.median(us),
                       "us_per_member_step": us,
                       "compile_s_median": statistics.median(comp), "compile_s": comp,
                       "small_call_in_compiled_text": [r["B"][B]["small_call_in_compiled_text"]
                                                       for r in rows]}  # fmt: skip
                cpu = [r["B"][B]["us_per_member_step_cpu"] for r in rows
                       if "us_per_member_step_cpu" in r["B"][B]]
                if cpu:  # (runs of an older child lack the CPU times)
                    ccpu = [r["B"][B]["compile_cpu_s"] for r in rows
                            if "compile_cpu_s" in r["B"][B]]
                    row.update(us_per_member_step_cpu_median=statistics.median(cpu),
                               us_per_member_step_cpu=cpu,
                               compile_cpu_s_median=statistics.median(ccpu),
                               compile_cpu_s=ccpu)  # fmt: skip
                if all("y_end_first" in r["B"][B] for r in rows) and "y_end_first" in first[B]:
                    ref = first[B]["y_end_first"]
                    row["max_rel_dev_y_end_vs_first_run"] = max(
                        max(abs(x - y) / abs(y) for x, y in
                            zip(r["B"][B]["y_end_first"], ref, strict=True) if abs(y) > 1e-8)
                        for r in rows)  # fmt: skip
                summary[f"{v}/{fname}/B{B}"] = row
    for key, row in summary.items():
        base = summary.get("sums/" + key.split("/", 1)[1])
        if base:
            row["x_sums"] = row["us_per_member_step_median"] / base["us_per_member_step_median"]
            if "us_per_member_step_cpu_median" in row and "us_per_member_step_cpu_median" in base:
                row["x_sums_cpu"] = (row["us_per_member_step_cpu_median"]
                                     / base["us_per_member_step_cpu_median"])  # fmt: skip
    return summary


LINE = re.compile(r"round (\d+) (\w+)\s+(\w+)\s+B=(\d+)\s+([\d.]+) us/member-step\s+compile\s+"
                  r"([\d.]+) s\s+small_call (\w+)\s+load ([\d.]+)")  # fmt: skip


def runs_from_log(text: str) -> list[dict]:
    """The runs of a parent's printed log: its ``CHILD`` lines (the children's full
    results) where present, else its per-run lines (the figures the summary needs)."""
    full = [json.loads(x[6:]) for x in text.splitlines() if x.startswith("CHILD ")]
    if full:
        return full
    runs: dict[tuple, dict] = {}
    for m in LINE.finditer(text):
        rnd, v, fl, B, us, comp, sc, load = m.groups()
        r = runs.setdefault((int(rnd), v, fl), {"round": int(rnd), "variant": v, "flags": fl,
                                                "load_before": [float(load)], "B": {}})
        r["B"][B] = {"us_per_member_step": float(us), "compile_s": float(comp),
                     "small_call_in_compiled_text": sc == "True"}  # fmt: skip
    return list(runs.values())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--B", default="128,512")
    ap.add_argument("--t1", type=float, default=10.0)
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--parallel", type=int, default=2, help="children at once (one per core)")
    ap.add_argument("--out", type=Path, default=HERE / "stepper_ab.json")
    ap.add_argument("--from-log", type=Path, help="rebuild the JSON from a parent's log")
    ap.add_argument("--child", nargs=2, metavar=("VARIANT", "CORE"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    sys.path.insert(0, str(HERE.parent))
    Bs = [int(x) for x in a.B.split(",")]
    if a.child:
        print("RESULT " + json.dumps(child(a.child[0], Bs, a.t1, int(a.child[1]))), flush=True)
        return
    from ddts_jax.runtime._workers import (
        SINGLE_KERNEL_LOOPS,
        WORKER_XLA_FLAGS,
        own_process_environment,
    )

    flag_sets = {"base": WORKER_XLA_FLAGS,
                 "single_kernel": f"{WORKER_XLA_FLAGS} {SINGLE_KERNEL_LOOPS}"}  # fmt: skip
    variants = a.variants.split(",")
    if a.from_log:  # a run whose parent did not get to write its JSON (stopped)
        runs = runs_from_log(a.from_log.read_text())
        res = {"source": f"log {a.from_log.name} (runs completed)", "B": Bs, "t1": a.t1,
               "rounds_completed": sorted({r["round"] for r in runs}), "flag_sets": flag_sets,
               "summary": summarize(runs, variants, flag_sets), "runs": runs}  # fmt: skip
        a.out.write_text(json.dumps(res, indent=1))
        print(json.dumps(res["summary"], indent=1))
        return
    cores = sorted(os.sched_getaffinity(0))
    jobs = []  # interleaved: variants alternate within a round, the order flips each round
    for rnd in range(a.rounds):
        order = [(v, fl) for v in variants for fl in flag_sets]
        jobs += [(rnd, v, fl) for v, fl in (order if rnd % 2 == 0 else order[::-1])]
    runs, failures = [], []
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())

    def launch(job, core):
        rnd, v, fname = job
        env = {**os.environ, **own_process_environment(flag_sets[fname])}
        env["PYTHONPATH"] = str(HERE.parent) + os.pathsep + env.get("PYTHONPATH", "")
        cmd = [sys.executable, __file__, "--B", a.B, "--t1", str(a.t1), "--child", v, str(core)]
        proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)  # fmt: skip
        return proc, job, os.getloadavg(), time.perf_counter()

    def finish(item):
        proc, (rnd, v, fname), load0, t, _ = item
        stdout, stderr = proc.communicate()
        line = [x for x in stdout.splitlines() if x.startswith("RESULT ")]
        if proc.returncode or not line:
            failures.append({"round": rnd, "variant": v, "flags": fname,
                             "rc": proc.returncode, "stderr_tail": stderr[-2000:]})  # fmt: skip
            print(f"round {rnd} {v} {fname} FAILED rc {proc.returncode}\n{stderr[-2000:]}",
                  flush=True)  # fmt: skip
            return
        r = json.loads(line[0][7:])
        r.update(round=rnd, flags=fname, load_before=load0, load_after=os.getloadavg(),
                 process_wall_s=time.perf_counter() - t)  # fmt: skip
        runs.append(r)
        print("CHILD " + json.dumps(r), flush=True)
        for B, row in r["B"].items():
            print(f"round {rnd} {v:8s} {fname:14s} B={B:4s} "
                  f"{row['us_per_member_step']:7.3f} us/member-step  compile "
                  f"{row['compile_s']:6.1f} s  small_call "
                  f"{row['small_call_in_compiled_text']}  load {load0[0]:.1f}", flush=True)

    # `--parallel` children at once, each pinned to a core of its own
    running = []
    for job in jobs:
        while len(running) >= min(a.parallel, len(cores)):
            done = [x for x in running if x[0].poll() is not None]
            if not done:
                time.sleep(0.5)
                continue
            for x in done:
                running.remove(x)
                finish(x)
        busy = {x[4] for x in running}
        core = next(c for c in cores if c not in busy)
        running.append((*launch(job, core), core))
    for x in running:
        finish(x)
    summary = summarize(runs, variants, flag_sets)
    res = {"started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "cores": len(os.sched_getaffinity(0)), "rounds": a.rounds, "B": Bs, "t1": a.t1,
           "parallel": a.parallel, "flag_sets": flag_sets, "summary": summary,
           "failures": failures, "runs": runs}  # fmt: skip
    a.out.write_text(json.dumps(res, indent=1))
    print(json.dumps(summary, indent=1))
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

#!/usr/bin/env python
"""Throughput benchmark of ddts_jax against the NumPy/SciPy and Numba baselines.

    python benchmarks/run.py [--quick] [--out benchmarks/results.json]
                             [--plot benchmarks/throughput.png] [--only SECTION,...]

On the default facility (`ddts_jax.load_params()`) and sine command (`ddts_jax.load_command()`)
it measures, each section in its own module of `benchmarks/sections/` (its function
`section(ctx) -> dict` returns the keys it adds to the results; `SECTION_FUNCS` below is
the registry):

1. `compile`: compile time of `simulate` (first call, t1 = 2 s) and of `jax.grad` of a scalar
   loss through it, each in a fresh process; and (same process as the grad) the cost of
   `jax.grad` and of the forward-mode Jacobian (`jax.jacfwd`, `diffrax.ForwardMode()`)
   with respect to 20 parameters, relative to one forward solve.
2. `trajectory`: one 10 s trajectory after compile (median/min/max of repeats, steps,
   real-time factor): default settings, pinned to one core, with single-kernel loops (the
   CLI's setting), and the lean fixed-step loop on one member; Numba's single trajectories
   are in `baselines`.
3. `batch`: `jax.vmap` throughput for B perturbed facilities of 2 s each, in one process
   and in two processes pinned one per core.
4. `baselines`: SciPy `solve_ivp` (RK45, LSODA) on the NumPy port, and the Numba DP5 / RK4
   batch drivers (`prange` on all cores) at the same B with the same perturbations.
5. `matched`: throughput at matched accuracy (1e-6 m over 10 s): the lean fixed-step loop
   and `simulate_batch` against Numba RK4 / DP5 and SciPy on the same two cores
   (`matched_accuracy.py`'s throughput section, run from here).
6. `sweep`: `ddts sweep --accuracy` with two workers against its engine in the same run,
   compile included (`sweep_bench.py`, `sweep_vs_engine`).
7. `memory`: peak RSS of the largest batch (B = 4096; 256 with --quick), from
   `getrusage(RUSAGE_CHILDREN)` of a wrapper process, and the size of the saved outputs.

Every JAX measurement runs in a fresh worker process (`benchmarks/worker.py`, started by
`_harness.Worker`), so compile times are first calls, one measurement never warms another's
caches, and the parent (which runs SciPy and Numba) never imports JAX.  Results are merged
into one dict and written atomically to `--out` after every section (`"complete": false`
until the end), then the plot and a table (`benchmarks/report.py`) are produced.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
import time
import traceback
from pathlib import Path

import sections.baselines
import sections.batch
import sections.compile
import sections.matched
import sections.memory
import sections.sweep
import sections.trajectory
from _harness import HERE, T0, log, machine_info, write_json
from _plot import plot
from _problem import (
    GRAD_KEYS,
    N_PAIR,
    PAIR_XLA_FLAGS,
    PERTURB_AMPL,
    PERTURB_KEYS,
    RATE_BATCH,
    RK4_DT,
    RTOL,
    SEED,
    T_BATCH,
    T_TRAJ,
    repeats_for,
)

B_FULL = (1, 16, 256, 1024, 4096)
B_QUICK = (1, 16, 256)
NUMBA_B_FULL = (16, 256, 1024, 4096)
SECTIONS = ("compile", "trajectory", "batch", "baselines", "matched", "sweep", "memory")
#: the section registry: name -> function(ctx) -> {results key: value}, run in SECTIONS order
SECTION_FUNCS = {
    "compile": sections.compile.section,
    "trajectory": sections.trajectory.section,
    "batch": sections.batch.section,
    "baselines": sections.baselines.section,
    "matched": sections.matched.section,
    "sweep": sections.sweep.section,
    "memory": sections.memory.section,
}


def _median(d: dict | None) -> float | None:
    return d["wall_s"]["median"] if d and "wall_s" in d else None


def derive_targets(results: dict) -> dict:
    """Issue 11's targets, each a ratio measured in this run, with its target value."""
    out: dict = {}
    rows = results.get("matched", {}).get("rows", {})
    lean = [k for k in rows if k.startswith("lean") and "metrics" not in k]
    if lean:
        best = max(lean, key=lambda k: rows[k]["sim_s_per_s"])
        out["batched_matched_accuracy_vs_numba_rk4"] = {
            "method": best, "ratio": rows[best]["x_numba_rk4"], "target": 1.0, "aim": 2.0,
            "note": "1e-6 m over 10 s; one pinned process per core; Numba prange on both"}
        out["scipy_rk45_same_cores"] = {"method": best, "ratio":
                                        rows[best]["x_scipy_rk45_2proc"], "target": 1000.0}
    d = rows.get("diffrax_batch_I_rtol1e-6")
    if d:
        out["batched_default_tolerance_vs_numba_dp5"] = {
            "method": "simulate_batch rtol 1e-6", "ratio": d["x_numba_dp5"], "target": None}
    traj = results.get("trajectory", {})
    nbt = results.get("baselines", {}).get("numba", {}).get("trajectory", {})
    dp5, rk4 = _median(nbt.get("dp5")), _median(nbt.get("rk4"))
    if dp5:
        for key in ("single_kernel", "pinned"):
            w = _median(traj.get(key))
            if w:
                out[f"trajectory_{key}_vs_numba_dp5"] = {"ratio": w / dp5, "target": 5.0,
                                                         "aim": 2.0, "lower_is_better": True}
        w = _median(traj)
        if w:
            out["trajectory_default_settings_vs_numba_dp5"] = {
                "ratio": w / dp5, "target": 5.0, "aim": 2.0, "lower_is_better": True}
    if rk4:
        for key in ("lean_tsit5_single_kernel", "lean_rk4_single_kernel"):
            w = _median(traj.get(key))
            if w:
                out[f"trajectory_{key}_vs_numba_rk4"] = {"ratio": w / rk4, "target": None,
                                                         "lower_is_better": True}
    g = results.get("gradients")
    if g and "grad_over_forward" in g:
        out["grad_20_parameters_vs_forward"] = {"ratio": g["grad_over_forward"], "target": 4.0,
                                                "lower_is_better": True}
    sw = results.get("sweep", {})
    if "ratio_to_engine" in sw:
        out["sweep_vs_engine"] = {"ratio": sw["ratio_to_engine"], "target": 0.8}
    for row in out.values():
        t = row.get("target")
        if t is not None:
            row["met"] = row["ratio"] <= t if row.get("lower_is_better") else row["ratio"] >= t
    return out


def derive_ratios(results: dict) -> dict:
    """ddts_jax throughput over each baseline's, at each B (ratio > 1: ddts_jax faster)."""
    batch = results.get("batch", {})
    base = results.get("baselines", {})
    out = {}
    for mode in ("single", "multi"):
        for B, r in batch.get(mode, {}).items():
            if "sim_s_per_s" not in r:
                continue
            row = {}
            for m, s in base.get("scipy", {}).items():
                row[f"scipy_{m}"] = r["sim_s_per_s"] / s["sim_s_per_s"]
            for name in ("dp5", "rk4"):
                nbr = base.get("numba", {}).get(name, {}).get(B)
                if nbr:
                    row[f"numba_{name}"] = r["sim_s_per_s"] / nbr["sim_s_per_s"]
            out.setdefault(mode, {})[B] = row
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="only B = 1, 16, 256")
    ap.add_argument(
        "--batch-sizes",
        metavar="B,B,...",
        help="batch sizes instead of the default (or --quick) list",
    )
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    ap.add_argument(
        "--plot",
        type=Path,
        default=None,
        help="throughput plot (default: throughput.png beside --out)",
    )
    ap.add_argument(
        "--only",
        default=",".join(SECTIONS),
        help=f"comma-separated sections to run (default all: {','.join(SECTIONS)})",
    )
    ap.add_argument(
        "--update",
        action="store_true",
        help="rerun only the --only sections into the existing --out file, keeping its other "
        "sections (each section's date and commit are recorded under 'section_runs')",
    )
    args = ap.parse_args(argv)
    sections = [s.strip() for s in args.only.split(",") if s.strip()]
    unknown = [s for s in sections if s not in SECTION_FUNCS]
    if unknown:
        ap.error(f"unknown section(s) {unknown}; choose from {list(SECTIONS)}")
    plot_path = args.plot or args.out.with_name("throughput.png")
    Bs = B_QUICK if args.quick else B_FULL
    if args.batch_sizes:
        try:
            Bs = tuple(sorted({int(x) for x in args.batch_sizes.split(",") if x.strip()}))
        except ValueError:
            ap.error(f"--batch-sizes: expected integers, got {args.batch_sizes!r}")
        if not Bs or min(Bs) < 1:
            ap.error(f"--batch-sizes: expected positive integers, got {args.batch_sizes!r}")
    numba_Bs = tuple(B for B in Bs if B > 1) or (16,)  # Numba: every B but 1
    started = datetime.datetime.now(datetime.UTC)
    results: dict = {
        "complete": False,
        "date": started.isoformat(timespec="seconds"),
        "command": " ".join(
            [Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:])
        ),
        "machine": machine_info(),
        "config": {
            "quick": args.quick,
            "sections": sections,
            "batch_sizes": list(Bs),
            "numba_batch_sizes": list(numba_Bs),
            "t_batch": T_BATCH,
            "t_trajectory": T_TRAJ,
            "rate_batch": RATE_BATCH,
            "rtol": RTOL,
            "atol": "rtol * typical scale (simulate default)",
            "rk4_dt": RK4_DT,
            "perturbed": list(PERTURB_KEYS),
            "amplitude": PERTURB_AMPL,
            "seed": SEED,
            "grad_keys": list(GRAD_KEYS),
            "pair_processes": N_PAIR,
            "pair_xla_flags": PAIR_XLA_FLAGS,
            "repeats": {str(B): repeats_for(B) for B in Bs},
            "facility": "ddts_jax.load_params() (data/ddts_reference.toml)",
            "command": "ddts_jax.load_command() (data/command_sine.toml)",
        },
        "load_average": {"start": list(os.getloadavg())},
        "errors": {},
    }

    if args.update and args.out.exists():
        kept = json.loads(args.out.read_text())
        kept.setdefault("section_runs", {s: {"date": kept.get("date"),
                                             "commit": kept.get("machine", {}).get("git_commit")}
                                         for s in kept.get("config", {}).get("sections", [])})
        for name in sections:  # what this run redoes
            kept.pop(name, None)
            kept.get("errors", {}).pop(name, None)
        kept["load_average"] = {**kept.get("load_average", {}), "update_start":
                                results["load_average"]["start"]}  # fmt: skip
        kept["complete"] = False
        results = kept
    results.setdefault("section_runs", {})

    def partial(update: dict) -> None:
        results.update(update)
        write_json(args.out, results)

    ctx = {"Bs": Bs, "numba_Bs": numba_Bs, "results": results, "partial": partial,
           "quick": args.quick}
    log(
        f"ddts_jax benchmark ({'quick' if args.quick else 'full'}): sections {sections}, "
        f"B = {list(Bs)}; {results['machine']['cpu']}, "
        f"{results['machine']['cores_available']} cores; load {os.getloadavg()[0]:.2f}"
    )
    write_json(args.out, results)
    for name in sections:
        t = time.perf_counter()
        try:
            results.update(SECTION_FUNCS[name](ctx))
        except Exception as exc:  # noqa: BLE001 - record it, go on with the next section
            results["errors"][name] = "".join(traceback.format_exception(exc))
            log(f"{name}: FAILED: {exc!r} (traceback in the JSON 'errors')")
        results.setdefault("section_wall_s", {})[name] = time.perf_counter() - t
        results["section_runs"][name] = {
            "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
            "commit": machine_info().get("git_commit")}  # fmt: skip
        results["load_average"][name] = list(os.getloadavg())
        write_json(args.out, results)
    results["ratios"] = derive_ratios(results)
    results["targets"] = derive_targets(results)
    results["total_wall_s"] = time.perf_counter() - T0
    results["complete"] = not results["errors"]
    write_json(args.out, results)
    try:
        plot(results, plot_path)
        log(f"plot written to {plot_path}")
    except Exception as exc:  # noqa: BLE001
        log(f"plot FAILED: {exc!r}")
    log(f"results written to {args.out} ({results['total_wall_s']:.0f} s in all)")
    sys.path.insert(0, str(HERE))
    import report

    print()
    print(report.markdown(results))
    return 0 if not results["errors"] else 1


if __name__ == "__main__":
    sys.exit(main())

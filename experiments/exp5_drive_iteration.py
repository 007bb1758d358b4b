"""Experiment 5: drive iteration on the default multi-axis sine and a docking-like transient.

Measures the targets of issue 14 on the reference facility and writes them as JSON:

* default sine, 10 s, FRF method, 10 iterations, error counted after `SETTLE` s (the table
  starts at rest while the sine starts moving): peak pose error with the plain command and
  the drive, the error after every iteration, and the drive replayed from its command file
  (`ddts simulate --command drive.toml`) to the same error;
* the same with Gauss-Newton (fewer iterations: each costs a batched forward-mode solve);
* docking-like transient (`ddts_jax.drive.docking_target`: 5 cm/s closing, contact at
  1.2 s, damped 1.5 Hz rebound), 4 s, both methods;
* robustness: the nominal sine drive on the 8 facilities with beta_e, K_c, F_f +-5 %, and
  the `robust=True` drive optimised over them;
* wall time of the default case (FRF, 10 iterations, both the first call with its compiles
  and a second call) against one 10 s `simulate` of the plain command in the same process.

Run: `python experiments/exp5_drive_iteration.py [--json FILE] [--quick]` (about 10-20 min on
2 shared CPU cores; `--quick` runs 2 s horizons for a smoke test).  Writes
experiments/out/exp5_*.png, experiments/out/exp5_summary.json (or --json) and copies the
figures to docs/images/drive_sine.png and docs/images/drive_docking.png.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64
import argparse
import json
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import ddts_jax  # noqa: E402
from ddts_jax import drive  # noqa: E402
from ddts_jax.drive._grid import sample_command  # noqa: E402
from ddts_jax.plots import save_figure  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "out"
SETTLE = 0.5  # s not counted for the sine (it starts at 0.16 m/s with the table at rest)


def _history(res):
    return [{"iteration": h["iteration"], "method": h["method"], "peak_error": h["peak_error"],
             "rms_error": h["rms_error"], "accepted": h["accepted"], "wall_s": h["wall_s"]}
            for h in res.history]  # fmt: skip


def _case(res):
    return {"peak_error_plain": res.peak_before, "peak_error_drive": res.peak_after,
            "improvement": res.improvement, "best_iteration": res.best_iteration,
            "feasible": res.feasible, "wall_s": res.wall_s, "iterations": _history(res),
            "peak_by_axis_drive": res.report()["peak_by_axis_after"]}  # fmt: skip


def _replay(res, target, t1, settle):
    """Write the drive, replay it with `ddts simulate --command drive.toml` in a fresh
    process and measure its peak error against the target."""
    with tempfile.TemporaryDirectory() as tmp:
        res.save(Path(tmp) / "drive.toml")
        out = Path(tmp) / "replay.csv"
        subprocess.run([sys.executable, "-m", "ddts_jax", "simulate", "--command",
                        str(Path(tmp) / "drive.toml"), "--t1", repr(t1), "--out", str(out)],
                       check=True, capture_output=True)  # fmt: skip
        _, data = ddts_jax.io.read_results(out)
    t, pose = data[:, 0], data[:, 1:7]
    err = sample_command(target, t) - pose
    return float(np.max(np.abs(err[t >= settle])))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=OUT / "exp5_summary.json")
    ap.add_argument("--quick", action="store_true", help="2 s horizons (smoke test)")
    args = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    t_sine = 2.0 if args.quick else 10.0
    t_dock = 2.0 if args.quick else 4.0
    params = ddts_jax.load_params()
    sine = ddts_jax.load_command()
    dock = drive.docking_target(t_dock)
    summary: dict = {"machine": {"cpu": platform.processor() or platform.machine(),
                                 "cores": os.cpu_count(), "load_at_start": os.getloadavg()[0],
                                 "jax": jax.__version__},
                     "settle_sine_s": SETTLE, "t1_sine_s": t_sine, "t1_docking_s": t_dock}  # fmt: skip

    def log(msg):
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)

    # one 10 s simulate of the plain command (compiled first), the wall-time reference
    ddts_jax.simulate(params, sine, t_sine, throw=False).pose.block_until_ready()
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        ddts_jax.simulate(params, sine, t_sine, throw=False).pose.block_until_ready()
        times.append(time.perf_counter() - t0)
    t_sim = min(times)
    log(f"one {t_sine:g} s simulate: {t_sim:.3f} s")

    # default sine, FRF (first call: compiles included; second call: warm)
    t0 = time.perf_counter()
    frf = drive.iterate(params, sine, t_sine, settle=SETTLE, iterations=10)
    wall_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    frf = drive.iterate(params, sine, t_sine, settle=SETTLE, iterations=10)
    wall_warm = time.perf_counter() - t0
    log(f"sine frf: {frf.message()}, {wall_first:.1f} s first, {wall_warm:.1f} s warm")
    replay = _replay(frf, sine, t_sine, SETTLE)
    summary["sine_frf"] = _case(frf) | {
        "replay_peak_error": replay,
        "startup_peak_error_plain": float(np.max(np.abs(frf.target - frf.pose_before))),
        "startup_peak_error_drive": float(np.max(np.abs(frf.target - frf.pose_after)))}
    summary["wall_time"] = {"one_simulate_s": t_sim, "drive_first_call_s": wall_first,
                            "drive_warm_s": wall_warm, "ratio_first_call": wall_first / t_sim,
                            "ratio_warm": wall_warm / t_sim}  # fmt: skip
    save_figure(drive.plot_drive(frf, title=f"Drive iteration (FRF), default sine, {t_sine:g} s: "
                                 f"peak error {1e3 * frf.peak_before:.3g} -> "
                                 f"{1e3 * frf.peak_after:.3g} mm/mrad after {SETTLE:g} s"),
                OUT / "exp5_sine_frf.png")  # fmt: skip

    # robustness of the nominal drive, and the robust drive
    rob = drive.robustness(params, sine, frf.drive, t_sine, settle=SETTLE)
    log(f"robustness: min improvement {rob['min_improvement']:.1f}x, kept {rob['min_kept']:.2f}")
    rres = drive.iterate(params, sine, t_sine, settle=SETTLE, iterations=10, robust=True)
    rrob = drive.robustness(params, sine, rres.drive, t_sine, settle=SETTLE)
    summary["robustness"] = {
        "nominal_drive": rob, "robust_drive": rrob,
        "worst_peak_nominal_drive": max(rob["peak_error_drive"]),
        "worst_peak_robust_drive": max(rrob["peak_error_drive"]),
        "mean_peak_nominal_drive": float(np.mean(rob["peak_error_drive"])),
        "mean_peak_robust_drive": float(np.mean(rrob["peak_error_drive"])),
        "robust_iterations": _history(rres)}  # fmt: skip
    log(f"robust: worst {max(rrob['peak_error_drive']):.3e} vs nominal "
        f"{max(rob['peak_error_drive']):.3e}")

    # docking transient, both methods
    dres = drive.iterate(params, dock, iterations=10)
    summary["docking_frf"] = _case(dres) | {"replay_peak_error": _replay(dres, dock, t_dock, 0.0)}
    log(f"docking frf: {dres.message()}")
    save_figure(drive.plot_drive(dres, title=f"Drive iteration (FRF), docking-like transient: "
                                 f"peak error {1e3 * dres.peak_before:.3g} -> "
                                 f"{1e3 * dres.peak_after:.3g} mm/mrad"),
                OUT / "exp5_docking_frf.png")  # fmt: skip
    gres = drive.iterate(params, dock, method="gauss-newton", iterations=4)
    summary["docking_gauss_newton"] = _case(gres)
    log(f"docking gn: {gres.message()}")
    save_figure(drive.plot_drive(gres), OUT / "exp5_docking_gn.png")
    gs = drive.iterate(params, sine, t_sine, settle=SETTLE, method="gauss-newton", iterations=3)
    summary["sine_gauss_newton"] = _case(gs)
    log(f"sine gn: {gs.message()}")

    summary["targets"] = {
        "sine_100x": summary["sine_frf"]["improvement"] >= 100,
        "sine_replay_same_error": abs(replay / frf.peak_after - 1) < 1e-3,
        "docking_30x": summary["docking_frf"]["improvement"] >= 30,
        "perturbed_5x": rob["min_improvement"] >= 5,
        "robust_better": max(rrob["peak_error_drive"]) < max(rob["peak_error_drive"]),
        "wall_60x_warm": summary["wall_time"]["ratio_warm"] <= 60,
        "wall_60x_first_call": summary["wall_time"]["ratio_first_call"] <= 60,
    }  # fmt: skip
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(summary, indent=2) + "\n")
    if not args.quick:
        (ROOT / "docs" / "images").mkdir(parents=True, exist_ok=True)
        shutil.copy(OUT / "exp5_sine_frf.png", ROOT / "docs" / "images" / "drive_sine.png")
        shutil.copy(OUT / "exp5_docking_frf.png", ROOT / "docs" / "images" / "drive_docking.png")
    log(f"wrote {args.json}: {summary['targets']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Experiment 6a: frequency responses estimated from random-excitation logs, and loop margins.

The model stands in for the rig (issue 23 items 1-3):

* a band-limited random log (1-30 Hz, 1 mm / 1 mrad RMS on all six axes, uncorrelated,
  seeded) of the reference facility with F_f = 0, written by `ddts_jax.simulate` as a
  `ddts simulate` CSV; the H1 estimate of the 6 x 6 commanded pose -> pose matrix
  (`analysis.frf_from_logs`, Hann window, Welch) for several segment lengths, each diagonal
  term compared with the linear model's FRF where the multiple coherence exceeds 0.95;
* the same signal on the reference facility with its coulomb band (F_f = 400 N, v_bw
  0.005 m/s), compared with the linear model with the band (viscous F_f / v_bw at rest) and
  without it (F_f = 0);
* the loop margins of the six servo loops broken at the valve command (`analysis.loop_margins`).

Run: `python experiments/exp6_frf_margins.py [--duration S] [--reuse] [--json FILE]` (60 s
logs; about 10 min on 2 shared CPU cores).  Writes experiments/out/exp6_*.csv, .png,
benchmarks/rig_results.json and copies the figures to docs/images/frf_random.png,
docs/images/frf_coulomb.png and docs/images/margins.png.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")
import argparse
import json
import shutil
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import ddts_jax  # noqa: E402
from ddts_jax.analysis import _frf_logs as fl  # noqa: E402
from ddts_jax.analysis._freqresp import dense_grid  # noqa: E402
from ddts_jax.analysis._linearize import without_friction_band  # noqa: E402
from ddts_jax.analysis._margins import loop_margins  # noqa: E402
from ddts_jax.analysis._rig_plots import plot_frf, plot_margins  # noqa: E402
from ddts_jax.io import save_results  # noqa: E402
from ddts_jax.model import _signals  # noqa: E402
from ddts_jax.plots import figure_bytes  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "experiments" / "out"
X0 = np.array([-2.69, 0.0, 0.0, 0.0, 0.0, 0.0])
RMS = np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])  # m and rad


def log_of(params, duration, rate, path, seed=1, reuse=False):
    if reuse and path.exists():
        return None, {}
    cmd = _signals.band_limited_random(X0, RMS, 1.0, 30.0, duration, seed=seed, taper=0.5)
    t = time.perf_counter()
    sol = ddts_jax.simulate(params, cmd, duration, rate=rate, max_steps=1_000_000)
    wall = time.perf_counter() - t
    save_results(sol, path)
    return wall, {k: int(v) for k, v in sol.stats.items()}


def estimate(path, params, model_params, segment, friction_band=True):
    est = fl.frf_from_logs([path], params, segment=segment, skip=1.0)["pose"]
    G = fl.select_excited(fl.model_frf(model_params, X0, est.frequency_hz[1:], "pose",
                               friction_band=friction_band), est)  # fmt: skip
    G = np.concatenate([G[:1] * np.nan, G])
    rows = fl.compare_with_model(est, G, 0.95)
    return est, [dict(output=o, input=i, max_gain_db=g, max_phase_deg=p, n_freq=n)
                 for o, i, g, p, n in rows]  # fmt: skip


def save_fig(fig, name, doc=None):
    path = OUT / name
    path.write_bytes(figure_bytes(fig, ".png", dpi=100))
    if doc:
        shutil.copy(path, ROOT / "docs" / "images" / doc)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=250.0)
    ap.add_argument("--reuse", action="store_true",
                    help="reuse the logs in experiments/out from an earlier run")
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "rig_results.json")
    args = ap.parse_args()
    OUT.mkdir(parents=True, exist_ok=True)
    ref = ddts_jax.load_params()
    nof = without_friction_band(ref)
    summary: dict = {"duration_s": args.duration, "rate_hz": args.rate, "band_hz": [1.0, 30.0],
                     "rms": RMS.tolist(), "seed": 1}  # fmt: skip

    # 1. F_f = 0: H1 against the linear model
    log0 = OUT / "exp6_random_Ff0.csv"
    wall, stats = log_of(nof, args.duration, args.rate, log0, reuse=args.reuse)
    summary["Ff0_simulate"] = {"wall_s": wall, **stats}
    summary["Ff0"] = {}
    for seg in (4.0, 6.0):
        est, rows = estimate(log0, nof, nof, seg)
        summary["Ff0"][f"segment_{seg:g}s"] = {"n_averages": est.n_averages, "terms": rows}
        print(seg, [(r["max_gain_db"], r["max_phase_deg"]) for r in rows], flush=True)
        if seg == 6.0:
            fd = dense_grid(0.3, est.frequency_hz.max())
            Gd = fl.select_excited(fl.model_frf(nof, X0, fd, "pose"), est)
            save_fig(plot_frf(est, [(fd, Gd, "linear model (F_f = 0)")],
                              title=f"{args.duration:g} s random log, F_f = 0: "
                                    "commanded pose -> pose"),
                     "exp6_frf_random.png", "frf_random.png")  # fmt: skip

    # 2. with the coulomb band
    log1 = OUT / "exp6_random_Ff.csv"
    wall, stats = log_of(ref, args.duration, args.rate, log1, reuse=args.reuse)
    summary["Ff_simulate"] = {"wall_s": wall, **stats}
    est, rows_band = estimate(log1, ref, ref, 6.0, friction_band=True)
    _, rows_noband = estimate(log1, ref, ref, 6.0, friction_band=False)
    summary["Ff"] = {"n_averages": est.n_averages, "model_with_band": rows_band,
                     "model_without_band": rows_noband}  # fmt: skip
    fd = dense_grid(0.3, est.frequency_hz.max())
    Gd = fl.select_excited(fl.model_frf(ref, X0, fd, "pose"), est)
    Gn = fl.select_excited(fl.model_frf(ref, X0, fd, "pose", friction_band=False), est)
    models = [(fd, Gd, "linear model, band linearised (viscous F_f/v_bw)"),
              (fd, Gn, "linear model, F_f = 0")]
    save_fig(plot_frf(est, models, title=f"{args.duration:g} s random log with the coulomb "
                                         "band (F_f = 400 N, v_bw = 0.005 m/s)"),
             "exp6_frf_coulomb.png", "frf_coulomb.png")  # fmt: skip

    # 3. loop margins
    rows, loops = loop_margins(ref, ddts_jax.load_command())
    summary["margins"] = [r._asdict() for r in rows]
    save_fig(plot_margins(loops, rows), "exp6_margins.png", "margins.png")
    args.json.write_text(json.dumps(summary, indent=1, default=float) + "\n")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()

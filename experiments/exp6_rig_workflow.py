"""Experiment 6 (rig workflow): drive iteration on a rig, with the simulator as the rig.

The 'rig' is the reference facility with beta_e, K_c and F_f 10 % high; the model is the
reference facility.  The whole loop, through the command line (`ddts_jax.cli.main`, the
same code as `ddts ...`):

1. excite the rig with band-limited random motion (0.5-30 Hz, 1 mm / 1 mrad RMS on all six
   axes, uncorrelated, `LOG_S` seconds) and record it (a `ddts simulate`-format CSV log);
2. `ddts freqresp --from-log random.csv --segment 2 --out frf.csv`: the H1 estimate;
3. the rig loop on the docking-like multi-axis target (`drive.docking_target`, 1.5 s):
   play drive_k on the rig, record rig_k.csv, `ddts drive --step --target target.csv
   --drive drive_k.csv --response rig_k.csv --out drive_k+1.csv [--frf frf.csv]`, repeat
   10 times; once with the model's FRF and once with the measured one.

Writes benchmarks/rig_drive_results.json (or --json; the peak error of every recorded
response, translation mm and rotation mrad apart, per FRF; the reduction factors; the FRF's
coherence over the drive band; wall times) and experiments/out/exp6_rig_workflow.png (copied to
docs/images/drive_rig_loop.png).  Run: `python experiments/exp6_rig_workflow.py` (a few
minutes on 2 shared CPU cores).
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64
import argparse
import contextlib
import io
import json
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

import ddts_jax  # noqa: E402
from ddts_jax import drive  # noqa: E402
from ddts_jax.cli import main as ddts  # noqa: E402
from ddts_jax.drive._grid import knot_grid, sample_command  # noqa: E402
from ddts_jax.io import read_pose_table, save_results, write_table  # noqa: E402
from ddts_jax.model import _signals as sig  # noqa: E402
from ddts_jax.model._commands import POSE_NAMES  # noqa: E402
from ddts_jax.plots import save_figure  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "out"
T1 = 1.5  # s, the target
RATE = 250.0  # Hz, the rig's log rate
LOG_S = 12.0  # s, the random-excitation log
STEPS = 10
OFF = ("hydraulics.beta_e", "hydraulics.K_c", "friction.F_f")
X0 = [-2.69, 0.0, 0.0, 0.0, 0.0, 0.0]


def rig_facility():
    p = ddts_jax.load_params()
    for k in OFF:
        p = ddts_jax.set_value(p, k, 1.1 * float(ddts_jax.get_value(p, k)))
    return p


def play(rig, drive_csv: Path, log: Path) -> None:
    """The rig plays a drive file and records a log."""
    tk, values = read_pose_table(drive_csv)
    cmd = ddts_jax.TableCommand.from_samples(tk, values)
    save_results(ddts_jax.simulate(rig, cmd, T1, rate=RATE), log)


def run_cli(argv) -> str:
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = ddts(argv)
    if rc != 0:
        raise SystemExit(f"ddts {' '.join(argv)}: exit {rc}")
    return buf.getvalue()


def rig_loop(rig, d: Path, frf: Path | None, tag: str) -> list[dict]:
    shutil.copy(d / "drive_0.csv", d / f"{tag}_drive_0.csv")
    steps = []
    for k in range(STEPS + 1):
        log = d / f"{tag}_rig_{k}.csv"
        play(rig, d / f"{tag}_drive_{k}.csv", log)
        argv = ["drive", "--step", "--target", str(d / "target.csv"),
                "--drive", str(d / f"{tag}_drive_{k}.csv"), "--response", str(log),
                "--out", str(d / f"{tag}_drive_{k + 1}.csv"),
                "--report", str(d / f"{tag}_step_{k}.json")]  # fmt: skip
        argv += ["--frf", str(frf)] if frf is not None else []
        argv += ["--no-model-check"] if k < STEPS else []  # the limits checked on the last
        run_cli(argv)
        rep = json.loads((d / f"{tag}_step_{k}.json").read_text())
        e = rep["error_before"]
        steps.append({"step": k, "peak_translation_mm": 1e3 * e["peak_translation_m"],
                      "peak_rotation_mrad": 1e3 * e["peak_rotation_rad"],
                      "rms_translation_mm": 1e3 * e["rms_translation_m"],
                      "rms_rotation_mrad": 1e3 * e["rms_rotation_rad"]})  # fmt: skip
        print(f"{tag} step {k}: {steps[-1]['peak_translation_mm']:.4g} mm, "
              f"{steps[-1]['peak_rotation_mrad']:.4g} mrad", flush=True)
    return steps


def factor(steps, key):
    return steps[0][key] / steps[-1][key]


def figure(results, path: Path) -> None:
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    for tag, label, style in (("model", "model's FRF", "o-"),
                              ("measured", f"FRF from a {LOG_S:g} s random log", "s--")):
        steps = results[tag]
        k = [s["step"] for s in steps]
        axs[0].semilogy(k, [s["peak_translation_mm"] for s in steps], style, label=label)
        axs[1].semilogy(k, [s["peak_rotation_mrad"] for s in steps], style, label=label)
    axs[0].set_ylabel("peak translation error (mm)")
    axs[1].set_ylabel("peak rotation error (mrad)")
    for ax in axs:
        ax.set_xlabel("rig step k (response to drive k)")
        ax.set_xticks(range(STEPS + 1))
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("Drive iteration on a rig (simulator as rig: beta_e, K_c, F_f +10 % off "
                 "the model), docking target, 1.5 s")  # fmt: skip
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, default=ROOT / "benchmarks" / "rig_drive_results.json")
    args = ap.parse_args(argv)
    OUT.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    rig = rig_facility()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        # 1. random excitation of the rig, recorded
        cmd = sig.band_limited_random(X0, [1e-3] * 6, 0.5, 30.0, LOG_S, 1)
        save_results(ddts_jax.simulate(rig, cmd, LOG_S, rate=RATE), d / "random.csv")
        t_log = time.perf_counter() - t_start
        # 2. its FRF
        run_cli(["freqresp", "--from-log", str(d / "random.csv"), "--segment", "2",
                 "--out", str(d / "frf.csv")])  # fmt: skip
        f, H = ddts_jax.analysis.read_frf(d / "frf.csv")
        import csv

        with open(d / "frf.csv", newline="") as fh:
            coh = [float(r["coherence"]) for r in csv.DictReader(fh)
                   if r["output"] == r["input"][4:] and 2.0 <= float(r["frequency_hz"]) <= 25.0]
        # 3. the target and drive 0 (the target on the knot grid), then the loops
        target = drive.docking_target(T1)
        tt = np.arange(0.0, T1 + 1e-9, 0.005)
        write_table(d / "target.csv", ["t", *POSE_NAMES],
                    np.column_stack([tt, sample_command(target, tt)]))  # fmt: skip
        tk = knot_grid(T1, 0.01)
        write_table(d / "drive_0.csv", ["t", *POSE_NAMES],
                    np.column_stack([tk, sample_command(target, tk)]))  # fmt: skip
        results = {"model": rig_loop(rig, d, None, "model"),
                   "measured": rig_loop(rig, d, d / "frf.csv", "measured")}
        last = json.loads((d / f"measured_step_{STEPS}.json").read_text())
    png = OUT / "exp6_rig_workflow.png"
    figure(results, png)
    (ROOT / "docs" / "images").mkdir(exist_ok=True)
    shutil.copy(png, ROOT / "docs" / "images" / "drive_rig_loop.png")
    summary = {
        "rig": {k: "+10 %" for k in OFF}, "target": "drive.docking_target(1.5)",
        "log_rate_hz": RATE, "random_log_s": LOG_S, "random_band_hz": [0.5, 30.0],
        "random_rms": "1 mm / 1 mrad per axis", "frf_segment_s": 2.0,
        "frf_min_diagonal_coherence_2_25_hz": min(coh), "steps": STEPS,
        "model_frf": results["model"], "measured_frf": results["measured"],
        "reduction": {tag: {"translation": factor(results[tag], "peak_translation_mm"),
                            "rotation": factor(results[tag], "peak_rotation_mrad")}
                      for tag in results},  # fmt: skip
        "last_step_model_prediction": last["error_predicted_on_model"],
        "wall_s": time.perf_counter() - t_start, "random_log_wall_s": t_log,
        "python": sys.version.split()[0], "jax": jax.__version__, "machine": platform.machine(),
    }
    args.json.write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary["reduction"], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

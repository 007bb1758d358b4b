"""Experiment 1: modes and Bode plots of the reference facility (linear and dwell overlaid).

Run: `python experiments/exp1_modes_bode.py` (about 8-9 minutes on 2 CPU cores: 6 axes x 24 dwell frequencies).
Writes experiments/out/exp1_*.png, exp1_modes.csv and exp1_summary.md.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import csv
import time
from pathlib import Path

import equinox as eqx
import numpy as np

import ddts_jax
from ddts_jax.analysis import (
    BODE_AXES,
    MODE_COLUMNS,
    bandwidth,
    frequency_response,
    linearize,
    modes,
    oil_column_modes,
    open_loop,
    table_modes,
)
from ddts_jax.analysis._plots import plot_bode, plot_modes
from ddts_jax.model._params import ModelOptions
from ddts_jax.plots import save_figure

OUT = Path(__file__).resolve().parent / "out"
REF_OPEN = [8.00, 8.00, 13.95, 22.14, 23.56, 23.86]
REF_CLOSED = [9.2, 9.2, 14.8, 23.6, 25.0, 25.4]
AMPLITUDE = {"x_I": 1e-3, "y_I": 1e-3, "z_I": 1e-3, "theta": 1e-3, "psi": 1e-3, "phi": 1e-3}


def main() -> None:
    OUT.mkdir(exist_ok=True)
    t_start = time.time()
    params, command = ddts_jax.load_params(), ddts_jax.load_command()
    lin = linearize(params, command)
    rows = modes(lin)
    with open(OUT / "exp1_modes.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(MODE_COLUMNS)
        w.writerows(rows)
    save_figure(plot_modes(rows), OUT / "exp1_modes.png")
    lin_nb = linearize(params, command, friction_band=False)
    f_km, _ = oil_column_modes(params, lin.x_eq[:6])
    tm = table_modes(rows, f_km)
    tm_nb = table_modes(modes(lin_nb), f_km)
    rigid = eqx.tree_at(lambda q: q.model, params, ModelOptions(bending=False))
    ol = linearize(open_loop(rigid), command, friction_band=False,
                   x_eq=linearize(rigid, command).x_eq)  # fmt: skip
    tm_ol = table_modes(modes(ol), f_km)

    lines = ["# Experiment 1: modes and frequency response of the reference facility", "",
             "Operating point: closed-loop equilibrium of the embedded sine command's centre pose "
             "(x_I = -2.69 m, mid-stroke).", "",
             "## Table modes (Hz; damping ratio in brackets)", "",
             "| axis | eig(K_h, M66) | open loop, linear (rigid legs, no band) | reference open "
             "| closed loop | closed loop, no friction band | reference closed |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for i in range(6):
        lines.append(
            f"| {tm[i].axis} | {f_km[i]:.2f} | {tm_ol[i].frequency_hz:.2f} | {REF_OPEN[i]:.2f} | "
            f"{tm[i].frequency_hz:.2f} ({tm[i].damping_ratio:.2f}) | "
            f"{tm_nb[i].frequency_hz:.2f} ({tm_nb[i].damping_ratio:.2f}) | {REF_CLOSED[i]:.1f} |"
        )
    lines += ["", f"All {len(rows)} modes: exp1_modes.csv; map: exp1_modes.png.", "",
              "## Bandwidths (commanded axis, amplitude 1 mm / 1 mrad, friction band included)",
              "", "| axis | -3 dB linear | -3 dB dwell | 90 deg lag linear | 90 deg lag dwell |",
              "|---|---|---|---|---|"]  # fmt: skip
    f_lin = np.geomspace(0.5, 60.0, 300)
    f_dw = np.geomspace(0.5, 60.0, 24)
    for axis in BODE_AXES:
        bl = frequency_response(params, command, axis, AMPLITUDE[axis], f_lin)
        bd = frequency_response(params, command, axis, AMPLITUDE[axis], f_dw, method="dwell")
        save_figure(plot_bode([bl, bd], f"Command {axis} (1 mm or 1 mrad) -> table pose: "
                                        "linear (lines) and sine dwell (dots)"),
                    OUT / f"exp1_bode_{axis}.png")  # fmt: skip
        (l3, l90), (d3, d90) = bandwidth(bl), bandwidth(bd)
        lines.append(f"| {axis} | {l3:.2f} | {d3:.2f} | {l90:.2f} | {d90:.2f} |")
        print(axis, l3, d3, l90, d90, flush=True)
    lines += ["", "The dwell includes the coulomb friction nonlinearity (velocities above the "
              "band v_bw = 5 mm/s at frequencies above ~1 Hz for 1 mm); the linear model sees "
              "the band as a viscous damper F_f/v_bw at rest and so is more damped near the "
              "resonances.", "", f"Run time {time.time() - t_start:.0f} s."]  # fmt: skip
    (OUT / "exp1_summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

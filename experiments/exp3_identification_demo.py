"""Experiment 3: identification demo (`ddts_jax.identify`) on a synthetic rig log.

A 'true' facility (the reference one with beta_e, K_c, F_f and m_T changed by 10-20 %) runs
the embedded sine command for 3 s; the log keeps what a rig records (t, cmd_*, l_p_i, dp_i)
at 500 Hz with white noise (1e-5 m on l_p, 5e3 Pa on dp) and a few NaN dropouts, and is
written as CSV.  Starting from the reference values, `identify` (Levenberg-Marquardt,
forward-mode Jacobians) fits the four keys to the CSV read back by `load_log`, with the
noise levels given; the summary compares the estimates and their 95 % intervals with the
truth.

Run: `python experiments/exp3_identification_demo.py` (about 1-2 minutes on 2 CPU cores).
Writes experiments/out/exp3_rig_log.csv, exp3_identification.png, exp3_plot_fit.png (the
package's own fit plot), exp3_report.json, exp3_fitted.toml, exp3_summary.md, and
docs/images/exp3_identification.png.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import json
import shutil
import time
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from matplotlib.figure import Figure

import ddts_jax
from ddts_jax.identify import identify, load_log
from ddts_jax.identify._loss import build_problem, predict
from ddts_jax.identify._plot import plot_fit
from ddts_jax.io import write_table
from ddts_jax.plots import save_figure

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "out"
T1, RATE, SEED = 3.0, 500.0, 3
KEYS = ("hydraulics.beta_e", "hydraulics.K_c", "friction.F_f", "table.m_T")
TRUTH_FACTORS = (0.85, 1.15, 1.20, 0.90)  # true value / reference value
NOISE = {"l_p": 1e-5, "dp": 5e3}
CHANNELS = ("l_p", "dp")
UNITS = {"hydraulics.beta_e": "Pa", "hydraulics.K_c": "m^3/(s Pa)", "friction.F_f": "N",
         "table.m_T": "kg"}  # fmt: skip


def make_log(path: Path, truth_params, command) -> dict:
    """Simulate the true facility, add noise and dropouts, write the rig channels as CSV."""
    sol = ddts_jax.simulate(truth_params, command, T1, rate=RATE)
    rng = np.random.default_rng(SEED)
    t = np.asarray(sol.t)
    l_p = np.asarray(sol.l_p) + NOISE["l_p"] * rng.standard_normal(sol.l_p.shape)
    dp = np.asarray(sol.dp) + NOISE["dp"] * rng.standard_normal(sol.dp.shape)
    n_single = 12
    for arr in (l_p, dp):  # isolated lost samples
        arr[rng.choice(np.arange(1, t.size - 1), n_single, replace=False),
            rng.integers(0, 6, n_single)] = np.nan  # fmt: skip
    l_p[700:706, 2] = np.nan  # a 12 ms dropout of one transducer
    dp[1100:1104, :] = np.nan  # a 8 ms dropout of all pressure channels
    cols = ("t", *(f"cmd_{n}" for n in ddts_jax.POSE_NAMES),
            *(f"l_p_{i}" for i in range(1, 7)), *(f"dp_{i}" for i in range(1, 7)))  # fmt: skip
    write_table(path, cols, np.column_stack([t, np.asarray(sol.cmd_pose), l_p, dp]))
    return {"samples": int(t.size), "nan_l_p": int(np.isnan(l_p).sum()),
            "nan_dp": int(np.isnan(dp).sum())}  # fmt: skip


def make_figure(problem, result, truth) -> tuple[Figure, float]:
    """Measured against simulated (initial, fitted) for one leg length and one pressure,
    the residuals before and after, the loss history and the estimates against the truth.
    Also returns the loss at the initial parameters (`loss_history` starts after iteration 1)."""
    pred = eqx.filter_jit(predict)
    before = np.asarray(pred(problem, jnp.asarray(result.theta0))[0])
    after = np.asarray(pred(problem, jnp.asarray(result.theta))[0])
    log = problem.logs[0]
    t = log.t0 + np.arange(log.data.shape[0]) / log.rate
    data, w = np.asarray(log.data), np.asarray(log.weight) > 0
    cols = list(log.columns)
    loss0 = 0.5 * float(np.sum((np.asarray(log.weight) * (before - data)) ** 2))
    fig = Figure(figsize=(13, 10), layout="constrained")
    gs = fig.add_gridspec(3, 2)
    for c, (name, scale, unit, rscale, runit) in enumerate((
            ("l_p_1", 1.0, "m", 1e6, "um"), ("dp_1", 1e-6, "MPa", 1e-3, "kPa"))):  # fmt: skip
        j = cols.index(name)
        ok = w[:, j]
        ax = fig.add_subplot(gs[0, c])
        ax.plot(t[ok], data[ok, j] * scale, ".", ms=2, color="0.55", label="measured (noisy log)")
        ax.plot(t, before[:, j] * scale, "--", color="tab:red", lw=1.2, label="initial parameters")
        ax.plot(t, after[:, j] * scale, "-", color="tab:blue", lw=1.0, label="fitted parameters")
        ax.set_ylabel(f"{name} ({unit})")
        ax.set_xlabel("t (s)")
        ax.set_title(f"{name}: measured and simulated", fontsize=10)
        ax.legend(fontsize=8, loc="best")
        ax = fig.add_subplot(gs[1, c])
        ax.plot(t[ok], (data[ok, j] - before[ok, j]) * rscale, "-", color="tab:red", lw=0.8,
                label="measured - initial")  # fmt: skip
        ax.plot(t[ok], (data[ok, j] - after[ok, j]) * rscale, "-", color="tab:blue", lw=0.8,
                label="measured - fitted")  # fmt: skip
        sig = NOISE["l_p" if c == 0 else "dp"] * rscale
        ax.axhspan(-2 * sig, 2 * sig, color="0.85", zorder=0, label="+-2 sigma noise")
        ax.set_ylabel(f"residual {name} ({runit})")
        ax.set_xlabel("t (s)")
        ax.legend(fontsize=8, loc="best")
    ax = fig.add_subplot(gs[2, 0])
    hist = np.maximum(np.asarray(result.loss_history), 1e-300)
    ax.semilogy(np.arange(1, len(hist) + 1), hist, "o-")
    n_res = int(w.sum())
    ax.axhline(0.5 * (n_res - len(KEYS)), color="0.5", ls="--", lw=1,
               label="0.5 (N - p): noise floor")  # fmt: skip
    ax.set_xlabel("iteration (the first evaluates the initial parameters)")
    ax.set_ylabel("loss 0.5 sum r^2")
    ax.set_title("Levenberg-Marquardt loss history", fontsize=10)
    ax.legend(fontsize=8)
    ax = fig.add_subplot(gs[2, 1])
    y = np.arange(len(KEYS))[::-1]
    est = (result.estimate / truth - 1) * 100
    lo, hi = (result.ci95_low / truth - 1) * 100, (result.ci95_high / truth - 1) * 100
    ax.errorbar(est, y, xerr=[est - lo, hi - est], fmt="o", color="tab:blue", capsize=5,
                label="estimate and 95 % interval")  # fmt: skip
    ax.axvline(0.0, color="k", lw=1, label="truth")
    init = (result.initial / truth - 1) * 100
    ax.set_yticks(y, [f"{k.split('.')[1]}\n(initial {v:+.1f} %)" for k, v in zip(KEYS, init)])
    ax.set_ylim(-0.6, len(KEYS) - 0.4)
    ax.set_xlabel("estimate - truth (% of the true value)")
    ax.set_title("Estimates against the truth (initial values 10-20 % off)", fontsize=10)
    ax.legend(fontsize=8, loc="lower left")
    fig.suptitle(f"Identification from a synthetic {T1:g} s, {RATE:g} Hz rig log (noise 10 um, "
                 "5 kPa; NaN dropouts): beta_e, K_c, F_f, m_T from the reference values",
                 fontsize=11)  # fmt: skip
    return fig, loss0


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    params, command = ddts_jax.load_params(), ddts_jax.load_command()
    initial = np.array([float(ddts_jax.get_value(params, k)) for k in KEYS])
    truth = initial * np.asarray(TRUTH_FACTORS)
    truth_params = params
    for k, v in zip(KEYS, truth):
        truth_params = ddts_jax.set_value(truth_params, k, float(v))
    path = OUT / "exp3_rig_log.csv"
    log_info = make_log(path, truth_params, command)
    log = load_log(path, channels=CHANNELS)
    t_log = time.time() - t_start

    def progress(it, loss, text):
        print(f"iteration {it}: loss {loss:.6e}, {text}", flush=True)

    result = identify([log], params, KEYS, channels=CHANNELS, sigma=NOISE, max_iter=40,
                      progress=progress)  # fmt: skip
    report = result.report()
    (OUT / "exp3_report.json").write_text(json.dumps(report, indent=2, allow_nan=True) + "\n")
    ddts_jax.save_params(result.params, OUT / "exp3_fitted.toml")

    problem, _ = build_problem([log], params, KEYS, channels=CHANNELS, sigma=NOISE)
    save_figure(plot_fit(problem, result, title="ddts_jax.identify plot_fit: exp3_rig_log.csv"),
                OUT / "exp3_plot_fit.png")  # fmt: skip
    fig, loss0 = make_figure(problem, result, truth)
    save_figure(fig, OUT / "exp3_identification.png")
    (ROOT / "docs" / "images").mkdir(exist_ok=True)
    shutil.copyfile(OUT / "exp3_identification.png",
                    ROOT / "docs" / "images" / "exp3_identification.png")  # fmt: skip
    t_all = time.time() - t_start

    inside = (result.ci95_low <= truth) & (truth <= result.ci95_high)
    z = (result.estimate - truth) / result.std_error  # error in standard errors
    n_res = int(np.asarray(problem.logs[0].weight).astype(bool).sum())
    lines = ["# Experiment 3: identification demo", "",
             "Synthetic rig log: the reference facility with "
             f"{', '.join(f'`{k}` x {f:g}' for k, f in zip(KEYS, TRUTH_FACTORS))} "
             f"(the truth) under the embedded sine command, {T1:g} s at {RATE:g} Hz "
             f"({log_info['samples']} samples), white noise {NOISE['l_p']:g} m on l_p and "
             f"{NOISE['dp']:g} Pa on dp, {log_info['nan_l_p']} NaN l_p and {log_info['nan_dp']} "
             "NaN dp values (isolated lost samples, a 12 ms dropout of l_p_3, an 8 ms dropout of "
             "all dp); columns t, cmd_*, l_p_1..6, dp_1..6 only, written to exp3_rig_log.csv and "
             f"read back with `load_log` (rate {log.rate:g} Hz, masked samples: "
             f"{int((~np.asarray(np.stack([log.masks[c] for c in log.masks]))).sum())}).  "
             "Fit: `identify` from the reference values, channels l_p and dp, the noise "
             "levels given as sigma, Levenberg-Marquardt.", "",
             "| key | unit | truth | initial | estimate | std error | 95 % interval | error | "
             "error / std error | truth in 95 % |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for i, k in enumerate(KEYS):
        err = result.estimate[i] / truth[i] - 1
        lines.append(f"| `{k}` | {UNITS[k]} | {truth[i]:.5g} | {result.initial[i]:.5g} | "
                     f"{result.estimate[i]:.5g} | {result.std_error[i]:.3g} | "
                     f"{result.ci95_low[i]:.5g} .. {result.ci95_high[i]:.5g} | "
                     f"{100 * err:+.3f} % | {z[i]:+.2f} | "
                     f"{'yes' if inside[i] else 'NO'} |")  # fmt: skip
    lines += ["", f"{'Converged' if result.converged else 'NOT converged'} after "
              f"{result.iterations} iterations; loss {loss0:.4g} -> "
              f"{result.loss_history[-1]:.4g} (0.5 (N - p) = "
              f"{0.5 * (n_res - len(KEYS)):.4g}); "
              f"residual variance factor s^2 = {result.s2:.3f} (1 when the model and the noise "
              f"levels are right); condition number {result.condition_number:.3g}.", "",
              "RMS residual (physical units): " + "; ".join(
                  f"{g}: {result.rms_before[g]:.4g} -> {result.rms_after[g]:.4g}"
                  for g in result.rms_after) + ".", "",
              "Correlation of the estimates:", "",
              "| | " + " | ".join(k.split(".")[1] for k in KEYS) + " |",
              "|---|" + "---|" * len(KEYS)]  # fmt: skip
    for i, k in enumerate(KEYS):
        lines.append(f"| {k.split('.')[1]} | "
                     + " | ".join(f"{result.correlation[i, j]:+.3f}" for j in range(len(KEYS)))
                     + " |")  # fmt: skip
    n_out = int((~inside).sum())
    rel = np.abs(result.estimate / truth - 1) * 100
    z_out = ", ".join(f"{KEYS[i].split('.')[1]} at {z[i]:+.2f}"
                      for i in np.flatnonzero(~inside))  # fmt: skip
    lines += ["", f"{len(KEYS) - n_out} of {len(KEYS)} true values lie inside their 95 % "
              f"intervals.  With {len(KEYS)} keys, P(at least one interval misses) = "
              f"1 - 0.95^{len(KEYS)} = {100 * (1 - 0.95 ** len(KEYS)):.0f} % for one noise "
              "realisation; the solver adds no visible bias (noise-free logs are recovered to "
              "1e-6 relative, `tests/test_identify_fit.py`), so the miss "
              f"({z_out} standard errors) is consistent with the noise draw (seed {SEED}).  "
              f"The estimate errors are {rel.min():.3f} .. {rel.max():.3f} % after starting "
              "10-20 % off." if n_out else f"All {len(KEYS)} true values lie inside their "
              "95 % intervals."]  # fmt: skip
    lines += ["", "Warnings: " + ("; ".join(result.warnings) if result.warnings else "none") + ".",
              "", f"Run time: log synthesis {t_log:.0f} s, fit {result.wall_s:.0f} s (compile "
              f"included), total {t_all:.0f} s.", "",
              "Figures: exp3_identification.png (docs/images/exp3_identification.png), "
              "exp3_plot_fit.png (`ddts_jax.identify._plot.plot_fit`, as `ddts identify "
              "--plot`).  Report: exp3_report.json; fitted parameter file: "
              "exp3_fitted.toml."]  # fmt: skip
    (OUT / "exp3_summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

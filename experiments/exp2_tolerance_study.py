"""Experiment 2: tolerance study with the sweep tool (bulk modulus and friction spread).

The reference facility under the embedded sine command for 3 s, with the effective bulk
modulus drawn log-normally around its design value (entrained air: median 7e8 Pa, sigma 0.3
of the natural log) and the actuator coulomb friction uniform on 200 .. 800 N; n = 128 Latin
hypercube samples in `vmap`ped chunks (`ddts_jax.run_sweep`), with forward-mode gradients of
the RMS leg error w.r.t. both keys.  Tracking error counted for t >= 1 s.

Run: `python experiments/exp2_tolerance_study.py` (about 1-2 minutes on 2 CPU cores,
compile included).  Writes experiments/out/exp2_sweep.parquet (resumable), exp2_tolerance.png,
exp2_summary.md, and docs/images/exp2_tolerance.png.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import shutil
import time
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from scipy.stats import norm

import ddts_jax
from ddts_jax.plots import save_figure
from ddts_jax.sweep import summary

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "out"
T1, SETTLE, N, SEED = 3.0, 1.0, 128, 5
BETA, FRIC = "hydraulics.beta_e", "friction.F_f"
VARY = {BETA: "lognormal:7e8:0.3", FRIC: "uniform:200:800"}
METRICS = ("max_leg_error", "rms_leg_error")
GRAD = {k: f"d_rms_leg_error/d_{k}" for k in VARY}


def col(table, name) -> np.ndarray:
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False), dtype=np.float64)


def nominal_errors(params, command) -> tuple[float, float]:
    """max and RMS leg error of the nominal facility (same definition as the sweep metrics)."""
    sol = ddts_jax.simulate(params, command, T1, rate=1000.0)
    after = np.asarray(sol.t) >= SETTLE - 1e-12
    err = np.abs(np.asarray(sol.l_p) - np.asarray(sol.l_c))[after]
    return float(err.max()), float(np.sqrt(np.mean(err**2)))


def critical_beta(params, command) -> dict[bool, float]:
    """The bulk modulus below which the linearised closed loop (at the command's centre pose)
    has an unstable mode, by bisection on the smallest damping ratio; with and without the
    coulomb velocity band (at rest it acts as a viscous damper; in motion it does not)."""
    from ddts_jax.analysis import linearize, modes

    out = {}
    for band in (False, True):
        def zeta(b, band=band):
            p = ddts_jax.set_value(params, BETA, float(b))
            return min(r[1] for r in modes(linearize(p, command, friction_band=band)))

        lo, hi = 5e7, 7e8
        if zeta(lo) > 0:
            out[band] = float("nan")
            continue
        for _ in range(30):
            mid = np.sqrt(lo * hi)
            lo, hi = (mid, hi) if zeta(mid) < 0 else (lo, mid)
        unstable = min(modes(linearize(ddts_jax.set_value(params, BETA, float(lo)), command,
                                       friction_band=band)), key=lambda r: r[1])  # fmt: skip
        out[band] = (float(hi), float(unstable[0]), str(unstable[7]))
    return out


def variance_shares(x: dict[str, np.ndarray], y: np.ndarray, g: dict[str, np.ndarray]):
    """First-order shares of Var(y) per key, two ways.

    regression: y ~ a + sum b_k u_k (u = ln beta_e, F_f: the scales of the two
    distributions), share_k = b_k^2 Var(u_k) / Var(y), plus the R^2 of the fit;
    gradients: the sweep's d y/d u_k per sample (chain rule: beta dy/dbeta for ln beta),
    share_k = E[dy/du_k]^2 Var(u_k) / Var(y) (linear propagation of the input spread).
    """
    u = {BETA: np.log(x[BETA]), FRIC: x[FRIC]}
    dydu = {BETA: x[BETA] * g[BETA], FRIC: g[FRIC]}
    A = np.column_stack([np.ones_like(y)] + [u[k] for k in VARY])
    coef, *_ = np.linalg.lstsq(A, y, rcond=None)
    resid = y - A @ coef
    r2 = 1.0 - resid.var() / y.var()
    reg = {k: coef[i + 1] ** 2 * u[k].var() / y.var() for i, k in enumerate(VARY)}
    grad = {k: np.mean(dydu[k]) ** 2 * u[k].var() / y.var() for k in VARY}
    slopes = {k: (coef[i + 1], np.mean(dydu[k])) for i, k in enumerate(VARY)}
    return reg, grad, r2, slopes


BETA_TICKS = (3, 4, 5, 7, 10, 15)  # 1e8 Pa


def _beta_axis(axis) -> None:
    """Log-scaled beta_e axis (units of 1e8 Pa) with plain tick labels."""
    from matplotlib.ticker import FixedLocator, NullFormatter, ScalarFormatter

    axis.set_major_locator(FixedLocator(BETA_TICKS))
    axis.set_major_formatter(ScalarFormatter())
    axis.set_minor_formatter(NullFormatter())


def _annotate_outliers(ax, xv, yv, lo, hi, fmt):
    """Samples outside the bulk (unstable ones): a triangle at the edge and their value."""
    for xi, yi in zip(xv, yv):
        edge, marker, dy = (hi, "^", -12) if yi > hi else (lo, "v", 5)
        ax.plot(xi, edge, marker, color="C3", ms=8, clip_on=False)
        ax.annotate("unstable: " + fmt(yi), (xi, edge), xytext=(5, dy),
                    textcoords="offset points", fontsize=8, color="C3")  # fmt: skip


def make_figure(table, nominal, stable, crit) -> Figure:
    ok = np.asarray(table.column("status").to_pylist(), dtype=object) == "ok"
    beta, fric = col(table, BETA)[ok], col(table, FRIC)[ok]
    st = stable[ok]
    fig = Figure(figsize=(13.5, 11), layout="constrained")
    axes = fig.subplots(3, 3)
    b_crit = crit[False][0]
    for r, (name, nom) in enumerate(zip(METRICS, nominal)):
        y = col(table, name)[ok] * 1e3
        ys = y[st]
        pad = 0.08 * (ys.max() - ys.min())
        top = ys.max() + pad
        ax = axes[r, 0]
        ax.hist(ys, bins=20, color="C0", alpha=0.85)
        for q, ls in zip(np.quantile(y, [0.05, 0.5, 0.95]), (":", "-", ":")):
            ax.axvline(q, color="k", ls=ls, lw=1)
        ax.axvline(nom * 1e3, color="C3", lw=1.5, label="nominal facility")
        ax.set_xlabel(f"{name} (mm)")
        ax.set_ylabel("samples")
        n_out = int((~st).sum())
        ax.set_title(f"{name}: median and 5 / 95 % of all samples (black)"
                     + (f"\n{n_out} unstable sample(s) off scale: "
                        + ", ".join(f"{v:.1f}" for v in y[~st]) + " mm" if n_out else ""),
                     fontsize=9)  # fmt: skip
        ax.legend(fontsize=8)
        for c, (xv, cv, cmap, clab) in enumerate(((beta / 1e8, fric, "viridis", "F_f (N)"),
                                                  (fric, beta / 1e8, "plasma", "beta_e (1e8 Pa)")),
                                                 start=1):  # fmt: skip
            ax = axes[r, c]
            sc = ax.scatter(xv[st], ys, c=cv[st], s=12, cmap=cmap,
                            norm="log" if c == 2 else None)  # fmt: skip
            cb = fig.colorbar(sc, ax=ax, label=clab)
            if c == 2:
                _beta_axis(cb.ax.yaxis)
            ax.set_ylim(ys.min() - pad, top)
            _annotate_outliers(ax, xv[~st], y[~st], ys.min() - pad, top, lambda v: f"{v:.1f} mm")
            ax.plot(7.0 if c == 1 else 400.0, nom * 1e3, "x", color="C3", ms=10, mew=2,
                    label="nominal")  # fmt: skip
            ax.set_ylabel(f"{name} (mm)")
        axes[r, 1].set_xscale("log")
        _beta_axis(axes[r, 1].xaxis)
        axes[r, 1].set_xlabel("beta_e (1e8 Pa, log scale)")
        axes[r, 1].axvline(b_crit / 1e8, color="C3", ls="--", lw=1,
                           label="linear stability limit")  # fmt: skip
        axes[r, 2].set_xlabel("F_f (N)")
        for ax in axes[r, 1:]:
            ax.legend(fontsize=8, loc="lower right")
    # gradients: d rms / d ln(beta_e) and d rms / d F_f (per 100 N), both in mm
    g_b = col(table, GRAD[BETA])[ok] * beta * 1e6
    g_f = col(table, GRAD[FRIC])[ok] * 100.0 * 1e6
    ax = axes[2, 0]
    ax.axis("off")
    ax.text(0.0, 0.95, "Sensitivities of rms_leg_error by forward-mode\nautodiff through the "
            "solve (one per sample):\n\n  beta_e * d rms / d beta_e\n    (um per unit ln beta_e)\n"
            "  100 N * d rms / d F_f\n    (um per 100 N)\n\nMarkers coloured by the other key;\n"
            "red triangles: unstable samples\n(off scale, value printed).\n\n"
            f"Linearised closed loop unstable for\nbeta_e < {b_crit:.3g} Pa "
            f"({crit[False][1]:.1f} Hz {crit[False][2]} mode;\nno friction band).\n"
            f"{int(ok.sum())} of {table.num_rows} samples ok.",
            va="top", fontsize=10, family="monospace", transform=ax.transAxes)  # fmt: skip
    for c, (xv, gv, cv, cmap, clab, ylab) in enumerate((
            (beta / 1e8, g_b, fric, "viridis", "F_f (N)", "d rms / d ln beta_e (um)"),
            (fric, g_f, beta / 1e8, "plasma", "beta_e (1e8 Pa)", "d rms / d F_f (um per 100 N)")),
            start=1):  # fmt: skip
        ax = axes[2, c]
        gs = gv[st]
        pad = 0.08 * (gs.max() - gs.min())
        top = gs.max() + pad
        sc = ax.scatter(xv[st], gs, c=cv[st], s=12, cmap=cmap, norm="log" if c == 2 else None)
        cb = fig.colorbar(sc, ax=ax, label=clab)
        if c == 2:
            _beta_axis(cb.ax.yaxis)
        ax.set_ylim(gs.min() - pad, top)
        _annotate_outliers(ax, xv[~st], gv[~st], gs.min() - pad, top, lambda v: f"{v:.3g} um")
        ax.set_ylabel(ylab)
    axes[2, 1].set_xscale("log")
    _beta_axis(axes[2, 1].xaxis)
    axes[2, 1].set_xlabel("beta_e (1e8 Pa, log scale)")
    axes[2, 1].axvline(b_crit / 1e8, color="C3", ls="--", lw=1)
    axes[2, 2].set_xlabel("F_f (N)")
    fig.suptitle(f"Tolerance study: {table.num_rows} LHS samples, beta_e ~ lognormal(7e8 Pa, "
                 f"0.3), F_f ~ U(200, 800) N; sine command, t1 = {T1:g} s, errors for "
                 f"t >= {SETTLE:g} s", fontsize=11)  # fmt: skip
    return fig


def main() -> None:
    OUT.mkdir(parents=True, exist_ok=True)
    t_start = time.time()
    params, command = ddts_jax.load_params(), ddts_jax.load_command()
    spec = ddts_jax.SweepSpec(params, command, T1, VARY, n=N, sampler="lhs", seed=SEED,
                              settle=SETTLE, gradients=True)  # fmt: skip
    table = ddts_jax.run_sweep(spec, OUT / "exp2_sweep.parquet")
    t_sweep = time.time() - t_start
    text = summary(table, spec)
    print(text, flush=True)
    nominal = nominal_errors(params, command)
    t1 = time.time()
    crit = critical_beta(params, command)
    t_crit = time.time() - t1

    ok = np.asarray(table.column("status").to_pylist(), dtype=object) == "ok"
    rms_all = col(table, "rms_leg_error")
    # unstable samples: a growing oscillation multiplies the error (the bulk spans +-10 %)
    stable = ok & (rms_all < 2.0 * np.median(rms_all[ok]))
    fig = make_figure(table, nominal, stable, crit)
    save_figure(fig, OUT / "exp2_tolerance.png")
    (ROOT / "docs" / "images").mkdir(exist_ok=True)
    shutil.copyfile(OUT / "exp2_tolerance.png", ROOT / "docs" / "images" / "exp2_tolerance.png")
    t_all = time.time() - t_start

    x_all = {k: col(table, k) for k in VARY}
    qs = (0.0, 0.05, 0.5, 0.95, 1.0)
    lines = ["# Experiment 2: tolerance study (bulk modulus and friction spread)", "",
             f"Reference facility, embedded sine command, t1 = {T1:g} s, tracking errors "
             f"|l_p - l_c| over the six legs for t >= {SETTLE:g} s (sampled at 1 kHz).  "
             f"Varied: `{BETA}` = `{VARY[BETA]}` (entrained air), `{FRIC}` = `{VARY[FRIC]}`; "
             f"n = {N}, sampler lhs, seed {SEED}, `gradients=True`.  {int(ok.sum())} of "
             f"{table.num_rows} samples ran to the end (status ok).", "",
             f"Sampled inputs: beta_e {x_all[BETA][ok].min():.3g} .. "
             f"{x_all[BETA][ok].max():.3g} Pa "
             f"(5-95 %: {np.quantile(x_all[BETA], 0.05):.3g} .. "
             f"{np.quantile(x_all[BETA], 0.95):.3g}), F_f {x_all[FRIC].min():.0f} .. "
             f"{x_all[FRIC].max():.0f} N.", "",
             "## Tracking-error distribution (mm)", "",
             "| metric | samples | nominal | min | 5 % | median | 95 % | max |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, nom in zip(METRICS, nominal):
        for label, sel in (("all", ok), ("stable", stable)):
            q = np.quantile(col(table, name)[sel], qs) * 1e3
            lines.append(f"| {name} | {label} ({int(sel.sum())}) | {nom * 1e3:.3f} | "
                         + " | ".join(f"{v:.3f}" for v in q) + " |")  # fmt: skip
    b_crit, f_crit, ax_crit = crit[False]
    p_below = float(norm.cdf(np.log(b_crit / 7e8) / 0.3))
    lines += ["", "## Unstable samples", "",
              f"The linearised closed loop at the command's centre pose (`ddts_jax.analysis`, "
              f"bisection on the smallest damping ratio) loses stability at beta_e = "
              f"{b_crit:.3g} Pa: a {f_crit:.1f} Hz mode (dominant axis {ax_crit}) goes unstable "
              f"without the friction band (the moving legs' friction is coulomb, not viscous)"
              + (f"; with the band (the viscous F_f / v_bw at rest) at {crit[True][0]:.3g} Pa"
                 if isinstance(crit[True], tuple) else "") + ".  "
              f"P(beta_e < {b_crit:.3g} Pa) = {100 * p_below:.2f} % under the lognormal.",
              ""]  # fmt: skip
    for i in np.flatnonzero(ok & ~stable):
        lines.append(f"- sample {i}: beta_e = {x_all[BETA][i]:.3g} Pa, F_f = "
                     f"{x_all[FRIC][i]:.0f} N: max_leg_error "
                     f"{col(table, 'max_leg_error')[i] * 1e3:.2f} "
                     f"mm, rms {rms_all[i] * 1e3:.2f} mm, {int(col(table, 'n_steps')[i])} solver "
                     f"steps ({'below' if x_all[BETA][i] < b_crit else 'ABOVE'} the linear "
                     "limit)")  # fmt: skip
    if not (ok & ~stable).any():
        lines.append("- none (no sample above 2x the median RMS error)")

    x = {k: x_all[k][stable] for k in VARY}
    g = {k: col(table, GRAD[k])[stable] for k in VARY}
    y = rms_all[stable]
    reg, grd, r2, slopes = variance_shares(x, y, g)
    rank = lambda v: np.argsort(np.argsort(v))  # noqa: E731
    rho = {k: np.corrcoef(rank(x[k]), rank(y))[0, 1] for k in VARY}
    elast = {k: np.median(x[k] * g[k] / y) for k in VARY}
    lines += ["", "## What drives the error (rms_leg_error, stable samples)", "",
              "Two independent estimates of each key's first-order share of the variance: a "
              "linear regression of the sampled errors on (ln beta_e, F_f), and the mean "
              "autodiff gradient from the sweep times the input spread (linear propagation).  "
              "Slopes in mm per unit ln beta_e and mm per 100 N.", "",
              "| key | Spearman rho | slope, regression | slope, mean gradient | share, regression "
              "| share, gradients | median elasticity (x/y) dy/dx |",
              "|---|---|---|---|---|---|---|"]  # fmt: skip
    for k in VARY:
        scale = 1e3 if k == BETA else 1e5
        lines.append(f"| `{k}` | {rho[k]:+.2f} | {slopes[k][0] * scale:+.4f} | "
                     f"{slopes[k][1] * scale:+.4f} | {reg[k]:.2f} | {grd[k]:.2f} | "
                     f"{elast[k]:+.3f} |")  # fmt: skip
    top_k = max(VARY, key=lambda k: grd[k])
    lines += ["", f"R^2 of the linear fit: {r2:.3f}.  Dominant driver: `{top_k}` "
              f"({100 * grd[top_k]:.0f} % of the variance by the gradients, "
              f"{100 * reg[top_k]:.0f} % by regression).  In the stable range the error "
              f"{'falls' if slopes[BETA][1] < 0 else 'rises'} with stiffer oil (higher beta_e) "
              f"and {'rises' if slopes[FRIC][1] > 0 else 'falls'} with friction, but the whole "
              f"stable spread is only {1e3 * (y.max() - y.min()):.3f} mm RMS "
              f"({100 * (y.max() - y.min()) / np.median(y):.0f} % of the median): the tolerance "
              "that matters is the low-beta_e tail, where the loop goes unstable.", ""]  # fmt: skip
    lines += ["## Sweep summary (`ddts_jax.sweep.summary`, SI units, all samples)", "", "```",
              text, "```", "",
              f"Run time: sweep {t_sweep:.0f} s (compile included; a rerun reads the stored "
              f"Parquet file), stability bisection {t_crit:.0f} s, total {t_all:.0f} s.", "",
              "Figure: exp2_tolerance.png (docs/images/exp2_tolerance.png)."]  # fmt: skip
    (OUT / "exp2_summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

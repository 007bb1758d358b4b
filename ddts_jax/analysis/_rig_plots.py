"""Figures of the rig workflow: measured FRFs beside the model, loop margins (Agg canvas)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from ._plots import _fig


def _runs(mask: np.ndarray):
    """(start, stop) index pairs of the runs of True in `mask`."""
    m = np.concatenate([[False], mask, [False]]).astype(int)
    d = np.diff(m)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def _unit(name: str) -> str:
    base = name.split("_", 1)[1] if name.startswith("cmd_") else name
    return "rad" if base in ("theta", "psi", "phi") else "m"


def plot_frf(est, models=(), *, threshold: float = 0.95, title: str = "") -> Figure:
    """Gain, phase and coherence of each excited input's own output (the diagonal terms):
    the H1 estimate (dots) beside linear models (lines; `models`: (frequencies, H of shape
    (nf, ny, nu) for the estimate's inputs, label) each); frequencies where the coherence
    is below `threshold` (or not excited) shaded grey in every panel."""
    diag = est.diagonal()
    n = len(diag)
    fig = _fig(max(4.0, 3.1 * n), 7.6)
    axs = np.asarray(fig.subplots(3, n, sharex=True, squeeze=False,
                                  height_ratios=(1.2, 1.0, 0.7)))  # fmt: skip
    f = est.frequency_hz
    keep = f > 0
    excited = est.coherence[:, 0] > 0
    fmin = f[keep & excited].min() / 1.5 if np.any(keep & excited) else f[keep].min()
    fmax = f[keep & excited].max() * 1.5 if np.any(keep & excited) else f.max()
    for col, (i, j) in enumerate(diag):
        ag, ap, ac = axs[:, col]
        h = est.H[keep, i, j]
        coh = est.coherence[keep, i]
        fk = f[keep]
        with np.errstate(divide="ignore", invalid="ignore"):
            ag.semilogx(fk, 20 * np.log10(np.abs(h)), ".", ms=4, color="C0", label="H1 (log)")
            ap.semilogx(fk, np.degrees(np.angle(h)), ".", ms=4, color="C0")
        for (mf, mH, label), color in zip(models, ("C3", "C1", "C4")):
            vis = (mf >= fmin) & (mf <= fmax)
            g = mH[vis, i, j]
            ag.semilogx(mf[vis], 20 * np.log10(np.abs(g)), "-", color=color, lw=1.2,
                        label=label)  # fmt: skip
            ap.semilogx(mf[vis], np.degrees(np.angle(g)), "-", color=color, lw=1.2)
        ac.semilogx(fk, coh, "-", color="C2", lw=1.2)
        ac.axhline(threshold, color="k", ls=":", lw=0.8)
        low = coh < threshold
        for a in (ag, ap, ac):
            for s0, s1 in _runs(low):
                lo = fk[max(s0 - 1, 0)] if s0 > 0 else fk[0] / 2
                hi = fk[min(s1, fk.size - 1)]
                a.axvspan(max(lo, fmin), min(hi, fmax), color="0.85", lw=0, zorder=0)
            a.grid(True, which="both", alpha=0.3)
            a.set_xlim(fmin, fmax)
        out, inp = est.outputs[i], est.inputs[j]
        ag.set_title(f"{out} / {inp}", fontsize=10)
        ag.set_ylabel(f"gain [dB re 1 {_unit(out)}/{_unit(inp)}]")
        ap.set_ylabel("phase [deg]")
        ap.set_ylim(-200, 200)
        ap.set_yticks([-180, -90, 0, 90, 180])
        ac.set_ylabel("coherence [-]")
        ac.set_ylim(0, 1.05)
        ac.set_xlabel("frequency [Hz]")
    fig.legend(*axs[0, 0].get_legend_handles_labels(), loc="outside lower center",
               ncols=3, fontsize=8)  # fmt: skip
    what = "multiple coherence" if len(est.inputs) > 1 else "coherence"
    fig.suptitle((title or "Frequency response from logs") +
                 f"\nH1, {est.window} window, {est.segment_s:.3g} s segments, "
                 f"{est.n_averages} segments averaged; grey: {what} below {threshold:g} "
                 "or not excited", fontsize=10)  # fmt: skip
    return fig


def plot_margins(loops, rows, *, fmin: float = 0.1, fmax: float = 300.0) -> Figure:
    """Bode plot of each actuator's loop transfer L (broken at the valve command), one
    column per loop kind, with the gain and phase margins marked."""
    from ._freqresp import dense_grid

    kinds = list(dict.fromkeys(r.loop for r in rows))
    fig = _fig(6.0 * len(kinds), 7.0)
    axs = np.asarray(fig.subplots(2, len(kinds), sharex=True, squeeze=False))
    f = dense_grid(fmin, fmax, 200)
    titles = {"alone": "loop alone (the other five loops broken too)",
              "others_closed": "one loop broken, the other five closed"}  # fmt: skip
    for col, kind in enumerate(kinds):
        ag, ap = axs[:, col]
        for r in (r for r in rows if r.loop == kind):
            L = loops.modal_transfer(r.actuator - 1, kind)(f)
            ag.semilogx(f, 20 * np.log10(np.abs(L)), lw=1.0, label=f"actuator {r.actuator}")
            ap.semilogx(f, np.degrees(np.unwrap(np.angle(L))), lw=1.0)
        first = next(r for r in rows if r.loop == kind)
        if np.isfinite(first.gain_crossover_hz):
            fc = first.gain_crossover_hz
            ag.plot(fc, 0.0, "o", color="k", ms=6, zorder=5)
            ap.plot([fc, fc], [-180.0, first.phase_margin_deg - 180.0], "-", color="k", lw=2.5)
            ap.annotate(f"PM {first.phase_margin_deg:.1f} deg at {fc:.3g} Hz\n"
                        f"delay margin {1e3 * first.delay_margin_s:.3g} ms",
                        (fc, first.phase_margin_deg - 180.0), xytext=(8, 8),
                        textcoords="offset points", fontsize=8)  # fmt: skip
        if np.isfinite(first.phase_crossover_hz):
            fp = first.phase_crossover_hz
            ag.plot([fp, fp], [-first.gain_margin_db, 0.0], "-", color="k", lw=2.5)
            ap.plot(fp, -180.0, "o", color="k", ms=6, zorder=5)
            ag.annotate(f"GM {first.gain_margin_db:.1f} dB ({first.gain_margin:.3g}x)\n"
                        f"at {fp:.3g} Hz", (fp, -first.gain_margin_db / 2), xytext=(8, 0),
                        textcoords="offset points", fontsize=8)  # fmt: skip
        ag.axhline(0.0, color="k", ls=":", lw=0.8)
        ap.axhline(-180.0, color="k", ls=":", lw=0.8)
        ag.set_title(titles.get(kind, kind), fontsize=10)
        ag.set_ylabel("|L| [dB]")
        ap.set_ylabel("phase of L [deg]")
        ap.set_xlabel("frequency [Hz]")
        for a in (ag, ap):
            a.grid(True, which="both", alpha=0.3)
        ag.legend(fontsize=7, ncols=2, loc="lower left")
    fig.suptitle("Servo loops broken at the valve command (margins of actuator 1 marked; "
                 "the six nearly coincide)", fontsize=10)  # fmt: skip
    return fig

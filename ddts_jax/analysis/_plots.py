"""Figures of the analyses (matplotlib Agg canvas, no pyplot; at the edge)."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .._commands import POSE_NAMES


def _fig(w, h):
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot_modes(rows, title: str = "Modes of the linearised closed loop") -> Figure:
    """Eigenvalues in the s-plane (Hz), coloured by the table share of kinetic energy."""
    fig = _fig(9, 4.5)
    ax, ax2 = fig.subplots(1, 2)
    re = np.array([m.real for m in rows]) / (2 * np.pi)
    im = np.array([m.imag for m in rows]) / (2 * np.pi)
    tab = np.array([m.ke_translation + m.ke_rotation for m in rows])
    sc = ax.scatter(re, im, c=tab, cmap="viridis", vmin=0, vmax=1, s=18)
    ax.scatter(re, -im, c=tab, cmap="viridis", vmin=0, vmax=1, s=18, alpha=0.3)
    fig.colorbar(sc, ax=ax, label="table share of kinetic energy")
    ax.set_xlabel("Re lambda / 2 pi (Hz)")
    ax.set_ylabel("Im lambda / 2 pi (Hz)")
    ax.grid(True, alpha=0.3)
    osc = [m for m in rows if m.imag > 0]
    f = np.array([m.frequency_hz for m in osc])
    z = np.array([m.damping_ratio for m in osc])
    c = np.array([m.ke_translation + m.ke_rotation for m in osc])
    ax2.scatter(f, z, c=c, cmap="viridis", vmin=0, vmax=1, s=18)
    for m in osc:
        if m.ke_translation + m.ke_rotation > 0.5:
            ax2.annotate(m.axis, (m.frequency_hz, m.damping_ratio), fontsize=7,
                         xytext=(3, 3), textcoords="offset points")  # fmt: skip
    ax2.set_xscale("log")
    ax2.set_xlabel("natural frequency (Hz)")
    ax2.set_ylabel("damping ratio")
    ax2.grid(True, which="both", alpha=0.3)
    fig.suptitle(title)
    return fig


def plot_bode(bodes, title: str = "") -> Figure:
    """Gain and phase of the commanded axis (thick) and the cross-axes (thin); one line
    style per method (linear solid, dwell markers)."""
    fig = _fig(9, 6.5)
    axg, axp = fig.subplots(2, 1, sharex=True)
    colors = dict(zip(POSE_NAMES, ["C0", "C1", "C2", "C3", "C4", "C5"]))
    for b in bodes:
        k = POSE_NAMES.index(b.axis)
        g, p = b.gain_db, b.phase_deg
        for j, name in enumerate(POSE_NAMES):
            main = j == k
            if b.method == "linear":
                kw = dict(ls="-", lw=2.0 if main else 0.8)
            else:
                kw = dict(ls="none", marker="o" if main else ".", ms=5 if main else 3)
            lab = f"{name} ({b.method})" if (main or b.method == "linear") else None
            axg.semilogx(b.frequency_hz, g[:, j], color=colors[name], label=lab, **kw)
            if main:
                axp.semilogx(b.frequency_hz, p[:, j], color=colors[name], label=lab, **kw)
    axg.axhline(-3, color="k", lw=0.6, ls=":")
    axp.axhline(-90, color="k", lw=0.6, ls=":")
    axg.set_ylabel("gain (dB)")
    lo = max(-80.0, min(np.nanmin(np.where(np.isfinite(b.gain_db), b.gain_db, np.nan))
                        for b in bodes))  # fmt: skip
    axg.set_ylim(lo - 5, None)
    axp.set_ylabel("phase of commanded axis (deg)")
    axp.set_xlabel("frequency (Hz)")
    axg.legend(fontsize=7, ncol=3)
    for a in (axg, axp):
        a.grid(True, which="both", alpha=0.3)
    fig.suptitle(title or f"Command {bodes[0].axis} -> table pose")
    return fig


def plot_workspace(slices, params) -> Figure:
    """One panel per 2-D slice: the largest static |p1| (MPa) where reachable, the stroke
    boundary as a contour."""
    n = len(slices)
    fig = _fig(4.2 * n, 4)
    axs = np.atleast_1d(fig.subplots(1, n))
    for ax, (axes, g1, g2, ws) in zip(axs, slices):
        shape = g1.shape
        pmax = np.abs(ws.p1).max(axis=1).reshape(shape) / 1e6
        pm = np.where(ws.reachable.reshape(shape), pmax, np.nan)
        im = ax.pcolormesh(g2, g1, pm, shading="auto", cmap="magma_r")
        ax.contour(g2, g1, ws.margin.reshape(shape), levels=[0.0], colors="k", linewidths=1)
        fig.colorbar(im, ax=ax, label="max static |p1| (MPa)")
        ax.set_xlabel(axes[1])
        ax.set_ylabel(axes[0])
        ax.set_title(f"{axes[0]} vs {axes[1]}: reachable {ws.reachable.mean():.0%}")
    fig.suptitle("Reachable poses within [l_0, l_0 + l_pm] (others at the centre pose)")
    return fig

"""Figures of the analyses (matplotlib Agg canvas, no pyplot; at the edge)."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..model._commands import POSE_NAMES


def _fig(w, h):
    fig = Figure(figsize=(w, h), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


_AXIS_COLORS = dict(zip(POSE_NAMES, ["C0", "C1", "C2", "C3", "C4", "C5"]))


def _spread(y: np.ndarray, gap: float) -> np.ndarray:
    """Label positions near `y` (sorted as `y`), at least `gap` apart (one pass up, then the
    block re-centred on the targets)."""
    order = np.argsort(y)
    out = np.asarray(y, dtype=float)[order].copy()
    for i in range(1, out.size):
        out[i] = max(out[i], out[i - 1] + gap)
    out -= max(0.0, (out - np.asarray(y, dtype=float)[order]).mean())
    for i in range(1, out.size):
        out[i] = max(out[i], out[i - 1] + gap)
    res = np.empty_like(out)
    res[order] = out
    return res


def _clusters(modes, rel: float = 0.03):
    """Modes grouped by nearly equal frequency and damping (e.g. the y_I / z_I pair)."""
    groups: list[list] = []
    for m in sorted(modes, key=lambda m: m.frequency_hz):
        g = groups[-1] if groups else None
        if g and abs(np.log(m.frequency_hz / g[0].frequency_hz)) < rel and \
                abs(m.damping_ratio - g[0].damping_ratio) < 0.03:
            g.append(m)
        else:
            groups.append([m])
    return groups


def _category(m) -> str:
    from ._modes import GROUP_DESCRIPTIONS

    if m.ke_bending >= 0.5:
        return "actuator bending (q_e)"
    return f"{m.group}: {GROUP_DESCRIPTIONS.get(m.group, m.group)}"


def plot_modes(rows, title: str = "Modes of the linearised closed loop", *, table=None,
               fmax: float | None = None) -> Figure:
    """The modes in two panels with the table resonances forward.

    Left: damping ratio against natural frequency (log; real modes at zeta = 1); the table
    resonances (`table`, a list of `Mode`s, default those for which `is_table_resonance`
    holds) as large markers coloured by their dominant axis and labelled with axis and
    frequency (labels of nearly
    equal modes merged, label positions spread so that they do not overlap); the other
    modes small and grey, one marker per state-group category (legend below: what each
    group is).  Right: the eigenvalues in the s-plane, Re and Im of lambda / 2 pi in Hz,
    the same markers, zoomed on the table resonances.  `fmax`: leave out modes above it.
    """
    from ._modes import is_table_resonance

    rows = [m for m in rows if fmax is None or m.frequency_hz <= fmax]
    osc = [m for m in rows if m.imag > 0]
    table = [m for m in osc if is_table_resonance(m)] if table is None else list(table)
    tid = {id(m) for m in table}
    others = [m for m in rows if id(m) not in tid]
    fig = _fig(12, 5.6)
    ax, ax2 = fig.subplots(1, 2, width_ratios=(1.5, 1.0))
    markers = ["s", "^", "v", "D", "x", "+", "<", ">", "p", "h", "*", "1"]
    cats = list(dict.fromkeys(_category(m) for m in others))
    for i, cat in enumerate(cats):
        ms = [m for m in others if _category(m) == cat]
        f = np.array([m.frequency_hz for m in ms])
        z = np.array([m.damping_ratio for m in ms])
        kw = dict(marker=markers[i % len(markers)], ls="none", ms=5, color="0.55", alpha=0.8)
        ax.plot(f, z, label=cat, **kw)  # real modes at zeta = 1
        ax2.plot(np.array([m.real for m in ms]) / (2 * np.pi),
                 np.array([m.imag for m in ms]) / (2 * np.pi), **kw)  # fmt: skip
    for m in table:
        c = _AXIS_COLORS.get(m.axis, "k")
        ax.plot(m.frequency_hz, m.damping_ratio, "o", ms=10, color=c, mec="k", zorder=5)
        ax2.plot(m.real / (2 * np.pi), m.imag / (2 * np.pi), "o", ms=10, color=c, mec="k",
                 zorder=5)  # fmt: skip
    # labels: one per cluster of nearly equal table modes, spread vertically (in axes units)
    groups = _clusters(table)
    if groups:
        zs = np.array([np.mean([m.damping_ratio for m in g]) for g in groups])
        ax.set_ylim(-0.05, 1.1)
        ypos = _spread(zs, 0.065)
        for g, z0, y in zip(groups, zs, ypos):
            f0 = float(np.mean([m.frequency_hz for m in g]))
            axes = " / ".join(dict.fromkeys(m.axis for m in g))
            freqs = " / ".join(dict.fromkeys(f"{m.frequency_hz:.2f}" for m in g))
            ax.annotate(f"{axes}  {freqs} Hz", (f0, z0), xytext=(f0 * 1.12, y),
                        textcoords="data", fontsize=9, va="center",
                        arrowprops=dict(arrowstyle="-", color="0.4", lw=0.6))  # fmt: skip
        fr = np.array([m.frequency_hz for m in table])
        ax2.set_ylim(0, 1.25 * fr.max())
        re = np.array([m.real for m in table]) / (2 * np.pi)
        ax2.set_xlim(1.4 * re.min(), 0.5)
    ax.set_xscale("log")
    ax.set_xlabel("natural frequency |lambda| / 2 pi [Hz]")
    ax.set_ylabel("damping ratio zeta [-]")
    ax.grid(True, which="both", alpha=0.3)
    ax.set_title("large: table resonances (colour = dominant axis); grey: other modes",
                 fontsize=9)  # fmt: skip
    ax2.set_xlabel("Re lambda / 2 pi [Hz]")
    ax2.set_ylabel("Im lambda / 2 pi [Hz]")
    ax2.grid(True, alpha=0.3)
    ax2.set_title("s-plane (upper half), zoomed on the table resonances", fontsize=9)
    if cats:
        fig.legend(*ax.get_legend_handles_labels(), loc="outside lower center",
                   ncols=min(3, len(cats)), fontsize=8,
                   title="other modes, by the state group that participates most")  # fmt: skip
    fig.suptitle(title)
    return fig


def _visible(y: np.ndarray, lo: float) -> bool:
    return bool(np.any(np.isfinite(y) & (y >= lo)))


def plot_bode(bodes, title: str = "") -> Figure:
    """Gain and phase of the commanded axis (thick) and the cross-axes (thin, gain only).

    A linear response (a `Bode` with its `model`) is drawn on a dense grid (`dense`), so the
    curve does not depend on the number of frequencies asked for; a sine dwell is drawn as
    markers at its frequencies.  The -3 dB and 90-degree points of each method are marked
    and listed under the plot (linear: roots of the transfer function; dwell: interpolated
    between dwell frequencies).  The legend, outside the axes, lists only the curves that
    are visible within the gain range shown (cross-couplings far below it are left out).
    """
    from ._freqresp import bandwidth, bandwidth_text, dense

    n_notes = len(bodes) + 2
    fig = _fig(10, 6.8 + 0.17 * n_notes)
    axg, axp, axt = fig.subplots(3, 1, height_ratios=(1.0, 1.0, 0.04 * n_notes + 0.02))
    axp.sharex(axg)
    drawn = [dense(b) for b in bodes]

    def main_gain(b):
        g = b.gain_db[:, POSE_NAMES.index(b.axis)]
        return g[np.isfinite(g)]

    # the gain range: the commanded axis down to 30 dB below its smallest gain (at most
    # -80 dB); cross-couplings entirely below it are not drawn (and not in the legend)
    lo = max(-80.0, min(float(main_gain(b).min()) for b in drawn) - 30.0) - 5.0
    hi = max(float(main_gain(b).max()) for b in drawn)
    hidden, cross_drawn = [], False
    for b in drawn:
        k = POSE_NAMES.index(b.axis)
        g, p = b.gain_db, b.phase_deg
        for j, name in enumerate(POSE_NAMES):
            main = j == k
            if b.method == "linear":
                kw = dict(ls="-", lw=2.0 if main else 0.8)
            else:
                kw = dict(ls="none", marker="o" if main else ".", ms=5 if main else 3)
            if not _visible(g[:, j], lo):
                if not main:
                    hidden.append(f"{name} ({b.method})")
                continue
            lab = f"{name} ({b.method})" + ("" if main else ", cross-coupling")
            cross_drawn |= not main
            axg.semilogx(b.frequency_hz, g[:, j], color=_AXIS_COLORS[name], label=lab, **kw)
            if main:
                axp.semilogx(b.frequency_hz, p[:, j], color=_AXIS_COLORS[name], **kw)
    notes = []
    for b, mk in zip(bodes, ("X", "P", "*")):
        f3, f90 = bandwidth(b)
        if np.isfinite(f3):
            axg.plot(f3, -3.0, mk, color="k", ms=8, zorder=6,
                     label=f"-3 dB / -90 deg point ({b.method})")  # fmt: skip
        if np.isfinite(f90):
            axp.plot(f90, -90.0, mk, color="k", ms=8, zorder=6)
        notes.append(bandwidth_text(b))
    if cross_drawn:
        notes.append("cross-coupling gains: that pose component per commanded amplitude, dB "
                     "re 1 m/m, 1 rad/rad, 1 rad/m (rotation per translation) or 1 m/rad")
    if hidden:
        notes.append(f"cross-couplings not shown (gain below {lo:.0f} dB everywhere): "
                     f"{', '.join(hidden)}")
    axg.axhline(-3, color="k", lw=0.6, ls=":")
    axp.axhline(-90, color="k", lw=0.6, ls=":")
    axg.set_ylim(lo, max(hi, 0.0) + 5.0)
    axg.set_ylabel("gain [dB]\n(pose / commanded amplitude)")
    axp.set_ylabel(f"phase of {bodes[0].axis} [deg]")
    axp.set_xlabel("frequency [Hz]")
    axg.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
    for a in (axg, axp):
        a.grid(True, which="both", alpha=0.3)
    axt.axis("off")
    axt.text(0.0, 1.0, "\n".join(notes), fontsize=8, va="top", ha="left",
             transform=axt.transAxes, wrap=True)  # fmt: skip
    fig.suptitle(title or f"Command {bodes[0].axis} -> table pose")
    return fig


def _pose_unit(name: str) -> str:
    return "m" if name in ("x_I", "y_I", "z_I") else "rad"


def plot_workspace(slices, params) -> Figure:
    """One panel per 2-D slice: the largest static |p1| (MPa; p1 is the deviation from the
    valve null pressure) where reachable, the stroke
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
        fig.colorbar(im, ax=ax, label="max static |p1| [MPa] (deviation from valve null)")
        ax.set_xlabel(f"{axes[1]} [{_pose_unit(axes[1])}]")
        ax.set_ylabel(f"{axes[0]} [{_pose_unit(axes[0])}]")
        ax.set_title(f"{axes[0]} vs {axes[1]}: reachable {ws.reachable.mean():.0%}")
    fig.suptitle("Reachable poses within [l_0, l_0 + l_pm] (others at the centre pose)")
    return fig

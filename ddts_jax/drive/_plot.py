"""The drive-iteration figure (matplotlib, Agg canvas; never imported by the iteration)."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..model._commands import POSE_NAMES
from ._result import format_errors

_UNIT = {n: ("mm" if i < 3 else "mrad") for i, n in enumerate(POSE_NAMES)}
_FLOOR = 1e-9


def _shade_limited(ax, result, label=True):
    for i, w in enumerate(result.limited):
        ax.axvspan(w["t_start"], w["t_stop"], color="C1", alpha=0.15, zorder=0,
                   label=("target limited" if label and i == 0 else None))  # fmt: skip


def plot_drive(result, *, title: str | None = None) -> Figure:
    """Four panels of a `DriveResult`: the target (and, where it was limited, the limited
    target the iteration aimed at) and the table pose (plain command and drive) on the axis
    that moves most; the largest pose error against the original target over time, before
    and after, translations (mm) and rotations (mrad) apart (log scale); the peak error per
    iteration (failed trials marked); the drive's correction (drive minus target) per axis.
    The windows where the target was limited are shaded; a failed plain command is said in
    the title."""
    t = result.t
    target = result.target
    main = int(np.argmax(np.ptp(target, axis=0)))
    name = POSE_NAMES[main]
    idx = [POSE_NAMES.index(a) for a in result.axes]
    kinds = [(k, [j for j in idx if (j < 3) == (k == "translation")])
             for k in ("translation", "rotation")]  # fmt: skip
    kinds = [(k, sel) for k, sel in kinds if sel]
    fig = Figure(figsize=(12.0, 8.5), layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(2, 2)

    ax = axs[0, 0]
    ax.plot(t, 1e3 * target[:, main], color="k", lw=2.2, label="target")
    if result.limited or result.scale < 1:
        ax.plot(t, 1e3 * result.reference[:, main], color="C1", lw=1.8, ls=(0, (2, 1)),
                zorder=5, label="target as limited (aimed at)")  # fmt: skip
    ax.plot(t, 1e3 * result.pose_before[:, main], color="C3", lw=1.0, ls="--",
            label="table, plain command")  # fmt: skip
    if result.failure is None:
        ax.plot(t, 1e3 * result.pose_after[:, main], color="C0", lw=1.0, label="table, drive")
    _shade_limited(ax, result)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"{name} [{_UNIT[name]}]")
    ax.set_title(f"target and table pose, {name}")
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=2, frameon=False,
              fontsize="small")

    ax = axs[0, 1]
    runs = [(result.pose_before, "C3", "plain command")]
    if result.failure is None:
        runs.append((result.pose_after, "C0", f"drive (iteration {result.best_iteration})"))
    for pose, color, label in runs:
        for (kind, sel), ls in zip(kinds, ("-", "--"), strict=False):
            e = np.max(np.abs(target - pose)[:, sel], axis=1)
            unit = "mm" if kind == "translation" else "mrad"
            ax.semilogy(t, 1e3 * np.maximum(e, _FLOOR), color=color, lw=1.0, ls=ls,
                        label=f"{label}, {kind} [{unit}]")  # fmt: skip
    head = "pose error against the target"
    if result.settle > 0:
        ax.axvspan(0, result.settle, color="0.9", zorder=0)
        head += f" (grey: t < {result.settle:g} s, not counted)"
    _shade_limited(ax, result, label=False)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("largest |target - table| [mm] / [mrad]")
    ax.set_title(head)
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=2, frameon=False,
              fontsize="small")

    ax = axs[1, 0]
    k = [h["iteration"] for h in result.history]
    for (kind, _), marker in zip(kinds, ("o-", "s--"), strict=False):
        key = "peak_translation_m" if kind == "translation" else "peak_rotation_rad"
        unit = "mm" if kind == "translation" else "mrad"
        y = [1e3 * h[key] if h[key] is not None else np.nan for h in result.history]
        ax.semilogy(k, y, marker, color="C0" if kind == "translation" else "C2",
                    label=f"peak {kind} [{unit}]")  # fmt: skip
        bad = [i for i, h in enumerate(result.history) if not h["accepted"] and h[key]]
        if bad:
            ax.semilogy([k[i] for i in bad], [y[i] for i in bad], "x", color="C3", ms=10,
                        label=(f"rejected (limit or no decrease), {kind}"))  # fmt: skip
    failed = [h["iteration"] for h in result.history if h["failures"]]
    for i in failed:
        ax.axvline(i, color="C3", lw=1.0, ls=":")
    if failed:
        ax.plot([], [], color="C3", ls=":", label="trial failed (no error)")
    ax.set_xlabel("iteration (0 = plain command)")
    ax.set_ylabel("peak error against the target [mm] / [mrad]")
    ax.set_title(f"error per iteration ({result.method})")
    ax.set_xticks(k)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=2, frameon=False,
              fontsize="small")

    ax = axs[1, 1]
    from ._grid import sample_command

    drive = sample_command(result.drive, t)
    for j in idx:
        ax.plot(t, 1e3 * (drive[:, j] - target[:, j]), lw=1.0, color=f"C{j}",
                label=f"{POSE_NAMES[j]} [{_UNIT[POSE_NAMES[j]]}]")  # fmt: skip
    _shade_limited(ax, result, label=False)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("drive - target [mm] / [mrad]")
    ax.set_title("correction of the command")
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=2, frameon=False,
              fontsize="small")
    if title is None:
        if result.failure is not None:
            title = f"Drive iteration FAILED: plain command: {result.failure.message()}"
        else:
            b = format_errors(result.errors_before).removeprefix("peak ")
            a = format_errors(result.errors_after).removeprefix("peak ")
            title = f"Drive iteration: peak error against the target {b} -> {a}"
            if result.limited or result.scale < 1:
                title += " (target limited: shaded)"
    fig.suptitle(title)
    return fig

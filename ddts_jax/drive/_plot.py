"""The drive-iteration figure (matplotlib, Agg canvas; never imported by the iteration)."""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .._commands import POSE_NAMES

_UNIT = {n: ("mm" if i < 3 else "mrad") for i, n in enumerate(POSE_NAMES)}


def plot_drive(result, *, title: str | None = None) -> Figure:
    """Four panels of a `DriveResult`: the target and the table pose (plain command and
    drive) on the axis that moves most; the largest pose error over the axes against time,
    before and after (log scale); the peak error per iteration; the drive's correction
    (drive minus target) per axis.  Translations in mm, rotations in mrad."""
    t = result.t
    target = result.target
    span = np.ptp(target, axis=0)
    main = int(np.argmax(span))
    name = POSE_NAMES[main]
    fig = Figure(figsize=(12.0, 8.5), layout="constrained")
    FigureCanvasAgg(fig)
    axs = fig.subplots(2, 2)

    ax = axs[0, 0]
    ax.plot(t, 1e3 * target[:, main], color="k", lw=2.2, label="target")
    ax.plot(t, 1e3 * result.pose_before[:, main], color="C3", lw=1.0, ls="--",
            label="table, plain command")  # fmt: skip
    ax.plot(t, 1e3 * result.pose_after[:, main], color="C0", lw=1.0, label="table, drive")
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"{name} [{_UNIT[name]}]")
    ax.set_title(f"target and table pose, {name}")
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=3, frameon=False)

    ax = axs[0, 1]
    idx = [POSE_NAMES.index(a) for a in result.axes]
    floor = 1e-9
    for pose, color, label in ((result.pose_before, "C3", "plain command"),
                               (result.pose_after, "C0", f"drive (iteration "
                                                          f"{result.best_iteration})")):  # fmt: skip
        e = np.max(np.abs(target - pose)[:, idx], axis=1)
        ax.semilogy(t, 1e3 * np.maximum(e, floor), color=color, lw=1.0, label=label)
    title = "pose error before and after"
    if result.settle > 0:
        ax.axvspan(0, result.settle, color="0.9", zorder=0)
        title += f" (grey: t < {result.settle:g} s, not counted)"
    ax.set_xlabel("time [s]")
    ax.set_ylabel("largest |target - table| over the axes [mm, mrad]")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=2, frameon=False)

    ax = axs[1, 0]
    k = [h["iteration"] for h in result.history]
    pk = [h["peak_error"] for h in result.history]
    rms = [h["rms_error"] for h in result.history]
    ok = [h["accepted"] for h in result.history]
    ax.semilogy(k, 1e3 * np.asarray(pk), "o-", color="C0", label="peak")
    ax.semilogy(k, 1e3 * np.asarray(rms), "s--", color="C2", ms=4, label="rms")
    bad = [i for i, a in enumerate(ok) if not a]
    if bad:
        ax.semilogy([k[i] for i in bad], [1e3 * pk[i] for i in bad], "x", color="C3", ms=10,
                    label="rejected (limit or no decrease)")  # fmt: skip
    if "peak_error_batch" in result.history[0]:
        ax.semilogy(k, 1e3 * np.asarray([h["peak_error_batch"] for h in result.history]),
                    "^:", color="C1", label="worst perturbed facility")  # fmt: skip
    ax.set_xlabel("iteration (0 = plain command)")
    ax.set_ylabel("pose error [mm, mrad]")
    ax.set_title(f"error per iteration ({result.method})")
    ax.set_xticks(k)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=3, frameon=False)

    ax = axs[1, 1]
    from ._grid import sample_command

    drive = sample_command(result.drive, t)
    for j in idx:
        ax.plot(t, 1e3 * (drive[:, j] - target[:, j]), lw=1.0, color=f"C{j}",
                label=f"{POSE_NAMES[j]} [{_UNIT[POSE_NAMES[j]]}]")  # fmt: skip
    ax.set_xlabel("time [s]")
    ax.set_ylabel("drive - target [mm, mrad]")
    ax.set_title("correction of the command")
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.14), ncol=3, frameon=False)
    fig.suptitle(title or f"Drive iteration: peak error {1e3 * result.peak_before:.3g} -> "
                          f"{1e3 * result.peak_after:.3g} mm/mrad ({result.improvement:.0f}x)")
    return fig

"""Figures of a simulation (matplotlib; at the edge: the physics never imports this module).

Figures are built on `matplotlib.figure.Figure` with the Agg canvas directly, not through
`pyplot`, so this module never selects a global backend or keeps figures alive in pyplot's
registry: it works headless and has no side effect at import.
"""

from __future__ import annotations

import io
import os

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .io._results import atomic_write_bytes

_POSE_LABELS = (
    ("x_I", "mm", 1e3),
    ("y_I", "mm", 1e3),
    ("z_I", "mm", 1e3),
    ("theta", "mrad", 1e3),
    ("psi", "mrad", 1e3),
    ("phi", "mrad", 1e3),
)


def plot_solution(solution, *, title: str | None = None) -> Figure:
    """A summary figure of an unbatched `Solution`.

    Panels: the six pose components against the command (translations in mm, rotations in
    mrad; solid = table, dashed = command), the six actuator lengths `l_p` (m, solid) with
    their commands `l_c` (dashed), and the six differential pressures `dp = p1 - p2` (MPa).

    **Arguments:**
    - `solution`: a `Solution` from `simulate` (one run, not a batch).
    - `title`: figure title (e.g. the facility and command names).

    **Returns:** a `matplotlib.figure.Figure` with an Agg canvas (save it with
    `save_figure`, or `fig.savefig`).
    """
    t = np.asarray(solution.t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"plot_solution needs an unbatched Solution, got t of shape {t.shape}")
    pose = np.asarray(solution.pose, dtype=np.float64)
    cmd = np.asarray(solution.cmd_pose, dtype=np.float64)
    l_p = np.asarray(solution.l_p, dtype=np.float64)
    l_c = np.asarray(solution.l_c, dtype=np.float64)
    dp = np.asarray(solution.dp, dtype=np.float64)

    fig = Figure(figsize=(12.0, 11.0), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(4, 3, height_ratios=(1.0, 1.0, 1.4, 1.4))

    for i, (name, unit, scale) in enumerate(_POSE_LABELS):
        ax = fig.add_subplot(grid[i // 3, i % 3])
        ax.plot(t, pose[:, i] * scale, color="C0", lw=1.2, label="table")
        ax.plot(t, cmd[:, i] * scale, color="C1", lw=1.0, ls="--", label="command")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(True, alpha=0.3)
        if i >= 3:
            ax.set_xlabel("t [s]")
        if i == 0:
            ax.legend(loc="best", fontsize="small")

    ax = fig.add_subplot(grid[2, :])
    for leg in range(6):
        ax.plot(t, l_p[:, leg], color=f"C{leg}", lw=1.2, label=f"leg {leg + 1}")
        ax.plot(t, l_c[:, leg], color=f"C{leg}", lw=0.9, ls="--")
    ax.set_ylabel("leg length l_p [m]\n(dashed: command l_c)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", ncols=3, fontsize="small")

    ax = fig.add_subplot(grid[3, :])
    for leg in range(6):
        ax.plot(t, dp[:, leg] * 1e-6, color=f"C{leg}", lw=1.2, label=f"leg {leg + 1}")
    ax.set_ylabel("dp = p1 - p2 [MPa]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", ncols=3, fontsize="small")

    if title:
        fig.suptitle(title)
    return fig


#: figure file formats, by suffix
FIGURE_FORMATS = {".png": "png", ".pdf": "pdf", ".svg": "svg"}


def figure_bytes(fig: Figure, suffix: str = ".png", *, dpi: float = 100.0) -> bytes:
    """Render a figure to the bytes of a `.png`, `.pdf` or `.svg` file."""
    fmt = FIGURE_FORMATS.get(suffix.lower())
    if fmt is None:
        raise ValueError(f"figure format {suffix!r}: use one of {', '.join(FIGURE_FORMATS)}")
    if fig.canvas is None or not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format=fmt, dpi=dpi)
    return buf.getvalue()


def figure_png_bytes(fig: Figure, *, dpi: float = 100.0) -> bytes:
    """Render a figure to PNG bytes (Agg)."""
    return figure_bytes(fig, ".png", dpi=dpi)


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: float = 100.0) -> None:
    """Save a figure as PNG, atomically (temporary file in the same folder, then rename)."""
    atomic_write_bytes(path, figure_png_bytes(fig, dpi=dpi))

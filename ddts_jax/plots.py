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
    their commands `l_c` (dashed), the tracking error `l_p - l_c` of each leg (mm), and the
    six differential pressures `dp = p1 - p2` (MPa).  One legend for the whole figure, below
    the panels (line styles and leg colours), so that no legend covers a curve.

    **Arguments:**
    - `solution`: a `Solution` from `simulate` (one run, not a batch).
    - `title`: figure title (e.g. the facility and command names).

    **Returns:** a `matplotlib.figure.Figure` with an Agg canvas (save it with
    `save_figure`, or render it with `figure_bytes`).
    """
    from matplotlib.lines import Line2D

    t = np.asarray(solution.t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"plot_solution needs an unbatched Solution, got t of shape {t.shape}")
    pose = np.asarray(solution.pose, dtype=np.float64)
    cmd = np.asarray(solution.cmd_pose, dtype=np.float64)
    l_p = np.asarray(solution.l_p, dtype=np.float64)
    l_c = np.asarray(solution.l_c, dtype=np.float64)
    dp = np.asarray(solution.dp, dtype=np.float64)

    fig = Figure(figsize=(12.0, 13.0), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(5, 3, height_ratios=(1.0, 1.0, 1.3, 1.1, 1.3))

    for i, (name, unit, scale) in enumerate(_POSE_LABELS):
        ax = fig.add_subplot(grid[i // 3, i % 3])
        ax.plot(t, pose[:, i] * scale, color="C0", lw=1.2)
        ax.plot(t, cmd[:, i] * scale, color="C1", lw=1.0, ls="--")
        ax.set_ylabel(f"{name} [{unit}]")
        ax.grid(True, alpha=0.3)
        if i >= 3:
            ax.set_xlabel("t [s]")

    ax = fig.add_subplot(grid[2, :])
    for leg in range(6):
        ax.plot(t, l_p[:, leg], color=f"C{leg}", lw=1.2)
        ax.plot(t, l_c[:, leg], color=f"C{leg}", lw=0.9, ls="--")
    ax.set_ylabel("leg length l_p [m]\n(dashed: command l_c)")
    ax.grid(True, alpha=0.3)

    ax = fig.add_subplot(grid[3, :], sharex=ax)
    for leg in range(6):
        ax.plot(t, (l_p[:, leg] - l_c[:, leg]) * 1e3, color=f"C{leg}", lw=1.0)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_ylabel("tracking error\nl_p - l_c [mm]")
    ax.grid(True, alpha=0.3)

    ax = fig.add_subplot(grid[4, :], sharex=ax)
    for leg in range(6):
        ax.plot(t, dp[:, leg] * 1e-6, color=f"C{leg}", lw=1.2)
    ax.set_ylabel("differential pressure\ndp = p1 - p2 [MPa]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)

    handles = [Line2D([], [], color="C0", lw=1.2, label="table pose"),
               Line2D([], [], color="C1", lw=1.0, ls="--", label="commanded pose"),
               Line2D([], [], color="0.3", lw=1.2, label="leg: l_p"),
               Line2D([], [], color="0.3", lw=0.9, ls="--", label="leg: command l_c")]
    handles += [Line2D([], [], color=f"C{leg}", lw=2.0, label=f"leg {leg + 1}")
                for leg in range(6)]  # fmt: skip
    fig.legend(handles=handles, loc="outside lower center", ncols=10, fontsize="small")
    if title:
        fig.suptitle(title)
    return fig


#: figure formats `figure_bytes` and `save_figure` write, by file suffix.
FIGURE_SUFFIXES: tuple[str, ...] = (".png", ".pdf", ".svg")
#: the same, suffix -> matplotlib format name
FIGURE_FORMATS: dict[str, str] = {s: s[1:] for s in FIGURE_SUFFIXES}

# no creation dates in the files, so that the same figure gives the same bytes
_METADATA = {".png": None, ".pdf": {"CreationDate": None}, ".svg": {"Date": None}}


def figure_bytes(fig: Figure, suffix: str = ".png", *, dpi: float = 100.0) -> bytes:
    """Render a figure to the bytes of a PNG, PDF or SVG file.

    **Arguments:**
    - `suffix`: the output file's suffix (`".png"`, `".pdf"`, `".svg"`; case and the
      leading dot do not matter; a path's suffix is taken: `figure_bytes(fig, path.suffix)`).
    - `dpi`: resolution of PNG output (and of raster parts of PDF/SVG).

    Raises `ValueError` naming the known suffixes for any other.
    """
    suf = str(suffix).lower()
    suf = suf if suf.startswith(".") else f".{suf}"
    if suf not in FIGURE_SUFFIXES:
        raise ValueError(f"unknown figure format {suffix!r}; use one of "
                         f"{', '.join(FIGURE_SUFFIXES)}")  # fmt: skip
    if fig.canvas is None or not isinstance(fig.canvas, FigureCanvasAgg):
        FigureCanvasAgg(fig)
    import matplotlib

    buf = io.BytesIO()
    meta = _METADATA[suf]
    with matplotlib.rc_context({"svg.hashsalt": "ddts_jax"}):  # stable SVG element ids
        fig.savefig(buf, format=suf[1:], dpi=dpi, **({"metadata": meta} if meta else {}))
    return buf.getvalue()


def save_figure(fig: Figure, path: str | os.PathLike, *, dpi: float = 100.0) -> None:
    """Save a figure as PNG, PDF or SVG (by the suffix of `path`), atomically (temporary
    file in the same folder, then rename)."""
    from pathlib import Path

    atomic_write_bytes(path, figure_bytes(fig, Path(path).suffix, dpi=dpi))

"""Figure of a fit: every measured channel against the simulation before and after, the
residuals, and the loss history
(matplotlib Agg canvas, no pyplot; at the edge, like `ddts_jax.plots`)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ._logs import column_group
from ._loss import predict

#: per channel group: (signal unit, scale), (residual unit, scale), for plotting
_UNITS = {"l_p": (("m", 1.0), ("mm", 1e3)), "ldot_p": (("m/s", 1.0), ("mm/s", 1e3)),
          "p1": (("MPa", 1e-6), ("kPa", 1e-3)), "p2": (("MPa", 1e-6), ("kPa", 1e-3)),
          "dp": (("MPa", 1e-6), ("kPa", 1e-3))}  # fmt: skip
#: the pose is drawn as two groups: positions (m, residual mm) and angles (mrad, residual
#: mrad; table angles are milliradians)
_POSE_GROUPS = {"x_I": "pose position", "y_I": "pose position", "z_I": "pose position",
                "theta": "pose angle", "psi": "pose angle", "phi": "pose angle"}  # fmt: skip
_UNITS["pose position"] = (("m", 1.0), ("mm", 1e3))
_UNITS["pose angle"] = (("mrad", 1e3), ("mrad", 1e3))

_predict = eqx.filter_jit(predict)


def plot_group(column: str) -> str:
    """The panel row of a column: its channel group, the pose split into positions and
    angles (so that no row mixes m and rad)."""
    return _POSE_GROUPS.get(column) or column_group(column)


def _units_of(column: str):
    return _UNITS[plot_group(column)]


def plot_fit(problem, result, *, log_index: int = 0, title: str | None = None) -> Figure:
    """Every fitted channel of log `log_index`, with its residual.

    One column per leg (pose: per component), two rows per channel group (the pose as two
    groups: positions in m, angles in mrad): the measured
    samples (grey dots), the simulation with the initial (red, dashed) and the fitted (blue)
    parameters; below, the residual measured - simulated (initial: red, fitted: blue) in a
    finer unit (mm, kPa, mrad).  Masked samples are left out.  Last row: the loss
    0.5 sum r^2 per iteration (log scale).  One legend for the figure, below the panels.
    """
    from matplotlib.lines import Line2D

    log = problem.logs[log_index]
    before = np.asarray(_predict(problem, jnp.asarray(result.theta0))[log_index])
    after = np.asarray(_predict(problem, jnp.asarray(result.theta))[log_index])
    t = log.t0 + np.arange(log.data.shape[0]) / log.rate
    data = np.asarray(log.data)
    w = np.asarray(log.weight)
    groups: dict[str, list[int]] = {}
    for j, c in enumerate(log.columns):
        groups.setdefault(plot_group(c), []).append(j)
    ncol = max(len(js) for js in groups.values())
    nrow = 2 * len(groups) + 1
    fig = Figure(figsize=(2.7 * ncol + 0.6, 2.0 * nrow + 0.6), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(nrow, ncol, height_ratios=[1.3, 0.8] * len(groups) + [0.9])
    for g_i, (group, js) in enumerate(groups.items()):
        for c_i, j in enumerate(js):
            (unit, f), (runit, rf) = _units_of(log.columns[j])
            ok = w[:, j] > 0
            ax = fig.add_subplot(grid[2 * g_i, c_i])
            ax.plot(t[ok], data[ok, j] * f, ".", ms=2, color="0.55")
            ax.plot(t, before[:, j] * f, "--", color="tab:red", lw=0.9)
            ax.plot(t, after[:, j] * f, "-", color="tab:blue", lw=1.0)
            ax.set_title(log.columns[j], fontsize=9)
            ax.tick_params(labelsize=7)
            if c_i == 0:  # (a row shares its unit: the pose is split into two rows)
                ax.set_ylabel(f"{group} [{unit}]", fontsize=8)
            ax.grid(True, alpha=0.3)
            rx = fig.add_subplot(grid[2 * g_i + 1, c_i], sharex=ax)
            rx.plot(t[ok], (data[ok, j] - before[ok, j]) * rf, "-", color="tab:red", lw=0.6,
                    alpha=0.6)  # fmt: skip
            rx.plot(t[ok], (data[ok, j] - after[ok, j]) * rf, "-", color="tab:blue", lw=0.8)
            rx.axhline(0.0, color="k", lw=0.5)
            rx.tick_params(labelsize=7)
            rx.grid(True, alpha=0.3)
            if c_i == 0:
                rx.set_ylabel(f"residual [{runit}]", fontsize=8)
            if g_i == len(groups) - 1:
                rx.set_xlabel("t [s]", fontsize=8)
    ax = fig.add_subplot(grid[-1, :])
    ax.semilogy(np.arange(1, len(result.loss_history) + 1),
                np.maximum(result.loss_history, 1e-300), "o-")  # fmt: skip
    ax.set_xlabel("iteration [-]")
    ax.set_ylabel("loss 0.5 sum r^2 [-]\n(r = residual / sigma)", fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    handles = [Line2D([], [], ls="none", marker=".", color="0.55", label="measured"),
               Line2D([], [], ls="--", color="tab:red", label="initial parameters"),
               Line2D([], [], color="tab:blue", label="fitted parameters"),
               Line2D([], [], color="k", lw=0.5,
                      label="residual = measured - simulated")]  # fmt: skip
    fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize="small")
    if title:
        fig.suptitle(title)
    return fig

"""Figure of a fit: measured against simulated channels before and after, and the loss history
(matplotlib Agg canvas, no pyplot; at the edge, like `ddts_jax.plots`)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ._logs import column_group
from ._loss import predict

_UNITS = {"l_p": ("m", 1.0), "ldot_p": ("m/s", 1.0), "p1": ("MPa", 1e-6), "p2": ("MPa", 1e-6),
          "dp": ("MPa", 1e-6), "pose": ("m or rad", 1.0)}  # fmt: skip

_predict = eqx.filter_jit(predict)


def plot_fit(problem, result, *, log_index: int = 0, title: str | None = None) -> Figure:
    """Per channel group of log `log_index`: the measured first column of the group (dots),
    the simulation with the initial (dashed) and fitted (solid) parameters; last panel the
    loss 0.5 sum r^2 per iteration (log scale)."""
    log = problem.logs[log_index]
    before = np.asarray(_predict(problem, jnp.asarray(result.theta0))[log_index])
    after = np.asarray(_predict(problem, jnp.asarray(result.theta))[log_index])
    t = log.t0 + np.arange(log.data.shape[0]) / log.rate
    data = np.asarray(log.data)
    w = np.asarray(log.weight)
    firsts: dict[str, int] = {}
    for j, c in enumerate(log.columns):
        firsts.setdefault(column_group(c), j)
    n = len(firsts) + 1
    fig = Figure(figsize=(9, 2.4 * n), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n, 1)
    for ax, (group, j) in zip(axes, firsts.items()):
        unit, f = _UNITS[group]
        ok = w[:, j] > 0
        ax.plot(t[ok], data[ok, j] * f, ".", ms=2, color="0.5", label="measured")
        ax.plot(t, before[:, j] * f, "--", color="tab:red", lw=1, label="initial parameters")
        ax.plot(t, after[:, j] * f, "-", color="tab:blue", lw=1, label="fitted parameters")
        ax.set_ylabel(f"{log.columns[j]} ({unit})")
        ax.legend(loc="upper right", fontsize="small")
    axes[-2].set_xlabel("t (s)")
    ax = axes[-1]
    ax.semilogy(np.arange(1, len(result.loss_history) + 1),
                np.maximum(result.loss_history, 1e-300), "o-")  # fmt: skip
    ax.set_xlabel("iteration")
    ax.set_ylabel("loss 0.5 sum r^2")
    if title:
        fig.suptitle(title)
    return fig

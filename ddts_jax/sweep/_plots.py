"""Sweep figure: the chosen metrics' histograms and their scatter against each varied key."""

from __future__ import annotations

import numpy as np


def plot_sweep(table, keys, *, metrics=None, title: str | None = None):
    """A grid readable at a glance: one row per metric, a histogram, then the metric against
    each varied key (successful samples only), in display units (mm, MPa, ...), axis labels
    only on the outer panels, shared y per row.

    **Arguments:**
    - `table`: the sweep's rows (`run_sweep`); `keys`: the varied keys.
    - `metrics`: the metric columns to show; default `_format.PLOT_METRICS` (max and RMS leg
      error, max |dp|, min stroke margin) plus the user metrics present in the table and,
      with margins, `min_gain_margin` and `min_phase_margin` (not the per-loop columns).
    """
    from matplotlib.figure import Figure  # no pyplot: rendered by ddts_jax.plots (Agg)
    from matplotlib.ticker import MaxNLocator

    from .._units import param_unit
    from ._format import PLOT_METRICS, metric_display

    if metrics is None:
        from ._margin_metrics import MARGIN_METRICS
        from ._spec import BUILTIN_METRICS

        skip = {"sample", "status", "t_end", "n_steps", *keys, *BUILTIN_METRICS,
                *MARGIN_METRICS[2:]}  # fmt: skip
        user = [c for c in table.column_names if c not in skip and not c.startswith("d_")]
        metrics = [m for m in PLOT_METRICS if m in table.column_names] + user
    metrics = list(metrics)
    ok = np.asarray(table.column("status").to_pylist(), dtype=object) == "ok"
    ncol = 1 + len(keys)
    fig = Figure(figsize=(3.3 * ncol + 0.8, 2.5 * len(metrics) + 0.8), layout="constrained")
    axes = fig.subplots(len(metrics), ncol, squeeze=False, sharey="row")
    cols = {k: np.asarray(table.column(k).to_numpy(zero_copy_only=False), float)[ok] for k in keys}
    for r, name in enumerate(metrics):
        unit, f = metric_display(name)
        y = np.asarray(table.column(name).to_numpy(zero_copy_only=False), float)[ok] * f
        finite = np.isfinite(y)
        ax = axes[r, 0]
        if finite.any():
            ax.hist(y[finite], bins=min(30, max(5, int(np.sqrt(finite.sum())))), color="C0",
                    orientation="horizontal")  # fmt: skip
        ax.set_ylabel(f"{name}\n[{unit}]" if unit else name, fontsize=9)
        ax.xaxis.set_major_locator(MaxNLocator(nbins=5, integer=True))  # sample counts
        ax.grid(True, alpha=0.3)
        if r == len(metrics) - 1:
            ax.set_xlabel("samples [-]", fontsize=9)
        for c, key in enumerate(keys, start=1):
            ax = axes[r, c]
            ax.plot(cols[key][finite], y[finite], ".", ms=3, color="C1")
            ax.xaxis.set_major_locator(MaxNLocator(nbins=4))  # readable, not crowded
            ax.grid(True, alpha=0.3)
            if r == len(metrics) - 1:
                ku = param_unit(key)
                ax.set_xlabel(f"{key} [{ku}]" if ku else key, fontsize=9)
            else:
                ax.tick_params(labelbottom=False)
        for c in range(ncol):
            axes[r, c].tick_params(labelsize=8)
    for c in range(1, ncol):
        for r in range(len(metrics) - 1):
            axes[r, c].sharex(axes[-1, c])
    n_fail = int((~ok).sum())
    fig.suptitle((title or "ddts sweep") + f": {ok.sum()} ok, {n_fail} failed (not shown); "
                 "left: distribution, right: against each varied key", fontsize=10)  # fmt: skip
    return fig

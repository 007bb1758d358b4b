"""Sweep figure: a histogram of each metric and its scatter against each varied key."""

from __future__ import annotations

import numpy as np


def plot_sweep(table, keys, *, title: str | None = None):
    """One row per metric (successful samples only): histogram, then metric vs each key."""
    from matplotlib.figure import Figure  # no pyplot: rendered by ddts_jax.plots (Agg)

    skip = {"sample", "status", "t_end", *keys}
    metrics = [c for c in table.column_names if c not in skip and not c.startswith("d_")]
    ok = np.asarray(table.column("status").to_pylist(), dtype=object) == "ok"
    ncol = 1 + len(keys)
    fig = Figure(figsize=(3.0 * ncol, 1.9 * len(metrics)), layout="constrained")
    axes = fig.subplots(len(metrics), ncol, squeeze=False)
    cols = {k: np.asarray(table.column(k).to_numpy(zero_copy_only=False), float)[ok] for k in keys}
    for r, name in enumerate(metrics):
        y = np.asarray(table.column(name).to_numpy(zero_copy_only=False), float)[ok]
        finite = np.isfinite(y)
        ax = axes[r, 0]
        if finite.any():
            ax.hist(y[finite], bins=min(30, max(5, int(np.sqrt(finite.sum())))), color="C0")
        ax.set_ylabel(name, fontsize=7)
        ax.tick_params(labelsize=6)
        for c, key in enumerate(keys, start=1):
            ax = axes[r, c]
            ax.plot(cols[key][finite], y[finite], ".", ms=2, color="C1")
            ax.tick_params(labelsize=6)
            if r == len(metrics) - 1:
                ax.set_xlabel(key, fontsize=7)
    axes[-1, 0].set_xlabel("metric value", fontsize=7)
    n_fail = int((~ok).sum())
    fig.suptitle((title or "ddts sweep") + f": {ok.sum()} ok, {n_fail} failed (not shown)",
                 fontsize=9)  # fmt: skip
    return fig

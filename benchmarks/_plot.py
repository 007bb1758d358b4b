"""The throughput plot of `run.py`'s results (matplotlib, Agg backend), written atomically."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from _problem import N_PAIR


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 5.0))
    batch = results.get("batch", {})
    base = results.get("baselines", {})

    def series(d):
        pts = sorted((int(B), r["sim_s_per_s"]) for B, r in d.items() if "sim_s_per_s" in r)
        return [p[0] for p in pts], [p[1] for p in pts]

    for key, label, style, color in (
        ("single", "ddts_jax vmap(simulate), 1 process", "o-", "C0"),
        ("multi", f"ddts_jax vmap(simulate), {N_PAIR} pinned processes", "s-", "C1"),
        ("shared_single", "ddts_jax simulate_batch, 1 process", "o-", "C6"),
        ("shared_multi", f"ddts_jax simulate_batch, {N_PAIR} pinned processes", "s-", "C9"),
    ):
        x, y = series(batch.get(key, {}))
        if x:
            ax.plot(x, y, style, color=color, label=label)
    for key, label, color in (
        ("dp5", "Numba DP5 (prange)", "C2"),
        ("rk4", "Numba RK4 dt 3.6 ms", "C3"),
    ):
        x, y = series(base.get("numba", {}).get(key, {}))
        if x:
            ax.plot(x, y, "^--", color=color, label=label)
    for (m, s), color, ls in zip(
        base.get("scipy", {}).items(), ("C4", "C5"), (":", "-."), strict=False
    ):
        ax.axhline(s["sim_s_per_s"], ls=ls, color=color, label=f"SciPy {m} (NumPy port, 1 run)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("batch size B (trajectories of 2 s)")
    ax.set_ylabel("throughput, simulated s per wall s")
    machine = results.get("machine", {})
    quick = " (quick run)" if results.get("config", {}).get("quick") else ""
    ax.set_title(
        f"DDTS throughput, {machine.get('cores_available')} cores, {machine.get('cpu', '')}, "
        f"{results.get('date', '')[:10]}{quick}",
        fontsize=9,
    )
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    fig.tight_layout()
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    finally:
        plt.close(fig)

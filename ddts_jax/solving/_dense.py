"""Output times laid out per fixed step, for the dense output of `fixed_step_batch`
(`metric_times`, `save_times`): each time in [t0, t0 + n h] is given its step k (the step
(t_k, t_k+1] that holds it) and its fraction theta of that step, in (n, m) tables that a
`lax.scan` over the steps reads row by row.  Plain NumPy (host numbers, built before any
trace)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

__all__ = ["Points", "points"]


class Points(NamedTuple):
    """Output times laid out per step: `start` (times[0] is t0: taken from the initial
    state), and (n, m) tables of theta in (0, 1], the time, a mask; `slots`: where each
    later time sits in the flattened (n * m) table, in time order."""

    start: bool
    theta: np.ndarray
    tau: np.ndarray
    mask: np.ndarray
    slots: np.ndarray

    @property
    def m(self) -> int:
        return self.theta.shape[1]


def points(times, t0: float, h: float, n: int) -> Points:
    """`times` (increasing, in [t0, t0 + n h]) laid out over the n steps of length h from
    t0; `ValueError` naming the problem where they are not."""
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    t1 = t0 + n * h
    tol = 1e-9 * h
    if len(times) == 0 or np.any(np.diff(times) <= 0) or not np.all(np.isfinite(times)):
        raise ValueError("output times must be finite, strictly increasing and not empty")
    if times[0] < t0 - tol or times[-1] > t1 + tol:
        raise ValueError(f"output times must lie in [t0, t1] = [{t0:g}, {t1:g}] s")
    start = bool(abs(times[0] - t0) <= tol)
    rest = times[1:] if start else times
    rel = (rest - t0) / h
    k = np.clip(np.ceil(rel - 1e-9).astype(np.int64) - 1, 0, n - 1)  # step (t_k, t_k+1]
    theta = np.clip(rel - k, 0.0, 1.0)
    m = int(np.bincount(k, minlength=n).max()) if len(rest) else 0
    pos = np.arange(len(rest)) - np.searchsorted(k, k)  # place within its step
    th = np.zeros((n, max(m, 1)))
    tau = t0 + h * np.arange(n, dtype=np.float64)[:, None] + th  # masked slots: t_k
    mask = np.zeros((n, max(m, 1)), bool)
    th[k, pos], tau[k, pos], mask[k, pos] = theta, rest, True
    return Points(start, th[:, :m], tau[:, :m], mask[:, :m], k * m + pos)



def padded_points(times, t0: float, h: float, n: int, rows: int, size: int,
                  m: int | None = None) -> Points:  # fmt: skip
    """`points(times, t0, h, n)` padded to a fixed structure: `rows` >= n steps (the steps
    from n on hold no point: mask False, theta 0, tau their start), at least `m` points per
    step (default: as laid out), and `size` >= len(times) output times in all (`slots`
    repeats the last time's slot; the padded outputs are dropped on the host).  What a
    compiled program keyed by these shapes takes as a traced argument, whatever the times
    and the step (`analysis/_dwell.py`)."""
    p = points(times, t0, h, n)
    n_out = len(np.asarray(times).reshape(-1))
    m = max(p.m, 1 if m is None else int(m))
    if rows < n or size < n_out:
        raise ValueError(f"cannot pad {n} steps and {n_out} times to {rows} and {size}")
    th = np.zeros((rows, m))
    tau = t0 + h * np.arange(rows, dtype=np.float64)[:, None] + th
    mask = np.zeros((rows, m), bool)
    th[:n, : p.m], tau[:n, : p.m], mask[:n, : p.m] = p.theta, p.tau, p.mask
    k, pos = np.divmod(p.slots, max(p.m, 1))  # the slots again, in the wider table
    slots = k * m + pos
    n_slots = size - int(p.start)
    last = slots[-1] if slots.size else 0
    slots = np.concatenate([slots, np.full(n_slots - slots.size, last, slots.dtype)])
    return Points(p.start, th, tau, mask, slots)

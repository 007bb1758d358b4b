"""Output grids, and solves cut into segments so that Python can draw a progress bar.

A compiled solve must not call back into Python (a host callback keeps it out of the
persistent compilation cache, `_cache.py`), so a progress bar cannot be drawn from inside
it.  With `progress=True` the solve runs instead as a few successive solves over segments
of the output grid, each ending on an output sample time; after each one Python updates the
bar (and can be interrupted with Ctrl-C).  Every segment has the same *relative* grid
(sample times minus the segment's start, a compile-time constant; the start itself is an
argument), so one compiled function serves them all (a second one for a shorter last
segment, when the grid does not divide evenly).  Each segment restarts the step-size
controller from its end state, so the results agree with one solve to the solver's
tolerance, not bitwise.  Without progress the whole grid is one segment: one compiled
computation and nothing else.
"""

from __future__ import annotations

import math

import numpy as np

#: simulated seconds per segment of a solve with a progress bar (at most MAX_SEGMENTS)
SEGMENT_S = 0.5
MAX_SEGMENTS = 100


def sample_times(t0: float, t1: float, rate: float) -> np.ndarray:
    """Output times t0, t0 + 1/rate, ... <= t1, plus t1 itself when it is not on the grid."""
    n = int(np.floor((t1 - t0) * rate * (1 + 1e-12))) + 1
    ts = t0 + np.arange(n) / rate
    if t1 - ts[-1] > 1e-9 / rate:
        ts = np.append(ts, t1)
    return ts


def relative_grid(ts: np.ndarray, a: int, b: int, rate: float) -> tuple[float, ...]:
    """The sample times ts[a..b] relative to ts[a], as a hashable compile-time constant:
    k / rate on the uniform grid (so that equal segments give equal constants), the exact
    difference for an appended end time."""
    rel = np.arange(b - a + 1) / rate
    rel[-1] = rel[-1] if abs((ts[b] - ts[a]) - rel[-1]) < 1e-9 / rate else ts[b] - ts[a]
    return tuple(float(x) for x in rel)


def plan(ts: np.ndarray, segments: int) -> list[tuple[int, int]]:
    """Sample-index ranges [(a, b), ...] (inclusive, b of one = a of the next) that cut the
    grid into about `segments` pieces of equal length (the count chosen so that the pieces
    divide the grid evenly where possible: one compiled segment)."""
    n = len(ts) - 1
    if segments <= 1 or n < 2:
        return [(0, n)]
    target = min(segments, n)
    best = None
    for k in range(max(1, target // 2), min(n, 2 * target) + 1):  # a divisor near target
        if n % k == 0 and (best is None or abs(k - target) < abs(best - target)):
            best = k
    count = best if best is not None else target
    size = math.ceil(n / count)
    bounds = list(range(0, n, size)) + [n]
    return list(zip(bounds[:-1], bounds[1:]))


def n_segments(t0: float, t1: float) -> int:
    return int(min(MAX_SEGMENTS, max(2, math.ceil((t1 - t0) / SEGMENT_S))))


class Bar:
    """A tqdm bar over simulated time that never claims more than was simulated."""

    def __init__(self, t0: float, t1: float, desc: str):
        from tqdm import tqdm

        self.t0 = t0
        fmt = "{l_bar}{bar}| {n:.3g}/{total:.3g} s [{elapsed}<{remaining}{postfix}]"
        self.bar = tqdm(total=round(t1 - t0, 9), unit="sim-s", desc=desc, leave=True,
                        bar_format=fmt)  # fmt: skip

    def reached(self, t: float) -> None:
        self.bar.update(round(t - self.t0, 9) - self.bar.n)

    def close(self, failed: bool = False) -> None:
        if failed:
            self.bar.set_postfix_str("failed")
        self.bar.close()

"""Output grids in a few padded sizes, and solves cut into segments for a progress bar.

One compiled program per kind of question: the end time, the start time and the output rate
are numbers, not structure, so the output grid is a traced *argument* of the compiled solve,
never a constant baked into its trace.  Its length is structure (an array shape), so a grid
of n samples is padded to one of a few sizes (`bucket`: powers of two, at least
`MIN_BUCKET`) by repeating its last time; the padded samples are computed and dropped on the
host (`_simulate.trim`).  Every grid of up to `MIN_BUCKET` samples (4.095 s at 1 kHz) therefore
uses one compiled solve, and each doubling of the run one more.

A compiled solve must not call back into Python (a host callback keeps it out of the
persistent compilation cache, `_cache.py`), so a progress bar cannot be drawn from inside
it.  With `progress=True` the solve runs instead as a few successive solves over segments
of the output grid, each ending on an output sample time; after each one Python updates the
bar (and can be interrupted with Ctrl-C).  Every segment has the same padded size (its
sample times minus its start are a traced argument, and so is the start), so one compiled
function serves every segment of every run whose segments have that size.  Each segment
restarts the step-size controller from its end state, so the results agree with one solve
to the solver's tolerance, not bitwise.  Without progress the whole grid is one segment:
one compiled computation and nothing else.
"""

from __future__ import annotations

import math

import numpy as np

#: simulated seconds per segment of a solve with a progress bar (at most MAX_SEGMENTS)
SEGMENT_S = 0.5
MAX_SEGMENTS = 100
#: the smallest padded grid of a whole solve (`bucket`); segments use `MIN_SEGMENT_BUCKET`
MIN_BUCKET = 4096
MIN_SEGMENT_BUCKET = 16


def sample_times(t0: float, t1: float, rate: float) -> np.ndarray:
    """Output times t0, t0 + 1/rate, ... <= t1, plus t1 itself when it is not on the grid."""
    n = int(np.floor((t1 - t0) * rate * (1 + 1e-12))) + 1
    ts = t0 + np.arange(n) / rate
    if t1 - ts[-1] > 1e-9 / rate:
        ts = np.append(ts, t1)
    return ts


def bucket(n: int, minimum: int | None = None) -> int:
    """The padded length of a grid of `n` samples: the next power of two, at least
    `minimum` (default `MIN_BUCKET`; each size is one compiled program)."""
    minimum = MIN_BUCKET if minimum is None else minimum
    return max(int(minimum), 1 << max(int(n) - 1, 0).bit_length())


def relative_grid(ts: np.ndarray, a: int, b: int, rate: float, size: int | None = None) -> np.ndarray:
    """The sample times ts[a..b] relative to ts[a] (a traced argument of the solve): k / rate
    on the uniform grid, the exact difference for an appended end time; padded to `size`
    samples (default b - a + 1: none) by repeating the last time."""
    rel = np.arange(b - a + 1) / rate
    rel[-1] = rel[-1] if abs((ts[b] - ts[a]) - rel[-1]) < 1e-9 / rate else ts[b] - ts[a]
    if size is not None and size > rel.size:
        rel = np.concatenate([rel, np.full(size - rel.size, rel[-1])])
    return rel


def plan(ts: np.ndarray, segments: int) -> list[tuple[int, int]]:
    """Sample-index ranges [(a, b), ...] (inclusive, b of one = a of the next) that cut the
    grid into about `segments` pieces of one padded size (`segment_size`): all but the last
    have exactly `segment_size(ts, segments) - 1` intervals, so every piece is served by
    one compiled segment."""
    n = len(ts) - 1
    if segments <= 1 or n < 2:
        return [(0, n)]
    size = segment_size(ts, segments) - 1
    bounds = list(range(0, n, size)) + [n]
    return list(zip(bounds[:-1], bounds[1:]))


def segment_size(ts: np.ndarray, segments: int) -> int:
    """Samples (including both ends) of every padded segment of `plan(ts, segments)`: the
    `bucket` of about len(ts) / segments samples."""
    n = len(ts) - 1
    if segments <= 1 or n < 2:
        return bucket(n + 1)
    return bucket(math.ceil(n / min(segments, n)) + 1, MIN_SEGMENT_BUCKET)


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

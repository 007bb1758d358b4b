"""Local enforcement of the facility limits: time windows around where a limit is exceeded.

Two uses, both local in time (the motion outside a window is not changed):

* **The target.**  Where the target itself exceeds a limit (followed exactly: stroke, leg
  velocity, commanded acceleration; or, simulated as the plain command, the response's
  stroke, leg velocity and pressure deviation), the motion inside a window around those
  times is scaled about the window's chord: r_lim = r - w(t) (1 - keep) (r - b(t)), with
  b the straight line between the target's poses at the window's ends (the constant pose
  at its start for a window that reaches t1) and w a flat-top profile, 1 on the times
  that exceed and a cos^2 taper to 0 over `pad` on either side (w, w' and so the pose,
  rate and acceleration stay continuous).  `keep` is lowered (x `factor` per round) until
  nothing is exceeded (`iterate` then refines it by bisection for the kinematic limits); a
  window that still exceeds with keep < 0.1 is widened (its pad doubled) and searched
  again.  Runs of exceeding times less than 4 pads apart share a window; a window's taper
  is at least half its exceeding span.
* **The update.**  A candidate drive d + s that exceeds a limit is retried with the step
  reduced in such windows only: s (1 - share w(t)), share 1/2 then 1.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass
class Window:
    """A time window where the target is limited: the exceeding times `a` .. `b` (s), the
    taper `pad` (s), `keep` (the share of the motion about the chord kept, 0..1) and the
    `violation` (a `LimitViolation`) that opened it."""

    a: float
    b: float
    pad: float
    keep: float = 1.0
    violation: object = None

    def extent(self, t_end: float) -> tuple[float, float]:
        return max(0.0, self.a - self.pad), min(t_end, self.b + self.pad)

    def to_dict(self, t_end: float) -> dict:
        lo, hi = self.extent(t_end)
        v = self.violation
        return {"t_start": lo, "t_stop": hi, "exceeded_from": self.a, "exceeded_to": self.b,
                "keep": self.keep, "limit": getattr(v, "limit", None),
                "leg": getattr(v, "leg", None), "t": getattr(v, "t", None),
                "message": v.message() if v is not None else None}  # fmt: skip


def profile(t: np.ndarray, a: float, b: float, pad: float) -> np.ndarray:
    """1 on [a, b], a cos^2 taper to 0 over `pad` either side, 0 beyond."""
    t = np.asarray(t, dtype=np.float64)
    left = np.clip((a - t) / pad, 0.0, 1.0)
    right = np.clip((t - b) / pad, 0.0, 1.0)
    return np.cos(0.5 * np.pi * np.maximum(left, right)) ** 2


def groups(times: np.ndarray, gap: float) -> list[tuple[float, float]]:
    """The runs of `times` (sorted) with no gap wider than `gap`, as (first, last)."""
    times = np.sort(np.asarray(times, dtype=np.float64))
    if not times.size:
        return []
    cut = np.nonzero(np.diff(times) > gap)[0]
    starts = np.concatenate([[0], cut + 1])
    stops = np.concatenate([cut, [times.size - 1]])
    return [(float(times[i]), float(times[j])) for i, j in zip(starts, stops, strict=True)]


def mask(t: np.ndarray, times: np.ndarray, pad: float) -> np.ndarray:
    """The union (max) of the profiles of the runs of `times`."""
    w = np.zeros(np.shape(t))
    for a, b in groups(times, pad):
        w = np.maximum(w, profile(t, a, b, pad))
    return w


def limit_motion(values: np.ndarray, tk: np.ndarray, axes: np.ndarray,
                 windows: list[Window]) -> np.ndarray:
    """The knot values (n, 6) with the motion in each window scaled about its chord by the
    window's `keep` (on the columns where `axes` (6,) is True)."""
    out = np.array(values, dtype=np.float64)
    t_end = float(tk[-1])
    for w in windows:
        lo, hi = w.extent(t_end)
        ia = int(np.clip(np.searchsorted(tk, lo, side="right") - 1, 0, tk.size - 1))
        ib = int(np.clip(np.searchsorted(tk, hi, side="left"), 0, tk.size - 1))
        if ib == tk.size - 1 or ib <= ia:  # reaches t1: about the pose at its start
            base = np.broadcast_to(out[ia], out.shape)
        else:
            x = np.clip((tk - tk[ia]) / (tk[ib] - tk[ia]), 0.0, 1.0)[:, None]
            base = out[ia][None] + x * (out[ib] - out[ia])[None]
        prof = profile(tk, w.a, w.b, w.pad) if ib < tk.size - 1 else \
            np.where(tk >= w.a, 1.0, profile(tk, w.a, w.b, w.pad))
        out = out - ((1.0 - w.keep) * prof)[:, None] * (out - base) * axes[None, :]
    return out


def deepen(windows: list[Window], times: np.ndarray, violations: list, pad: float,
           factor: float, t_end: float) -> None:
    """Lower `keep` of the windows that hold any of `times` (widening one whose keep is
    already near 0), and open a window for runs of `times` outside every window."""
    hit, opened = set(), set()
    for a, b in groups(times, 4.0 * pad):
        owners = [i for i, w in enumerate(windows)
                  if w.extent(t_end)[0] <= b and a <= w.extent(t_end)[1]]  # fmt: skip
        if not owners:
            v = next((v for v in violations if a - pad <= v.t <= b + pad),
                     violations[0] if violations else None)  # fmt: skip
            # the taper at least half the exceeding span: its slope adds little rate
            windows.append(Window(a, b, max(pad, 0.5 * (b - a)), factor, v))
            opened.add(len(windows) - 1)
            continue
        for i in owners:
            w = windows[i]
            w.a, w.b = min(w.a, a), max(w.b, b)
            hit.add(i)
    for i in hit - opened:
        w = windows[i]
        if w.keep < 0.1:  # even the chord nearly exceeds: a wider window, searched again
            w.pad *= 2.0
            w.keep = factor
        else:
            w.keep *= factor

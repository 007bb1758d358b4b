"""What a `Solution` means for the facility: absolute chamber pressures, pressure-range and
stroke-failure diagnostics (host side, NumPy; for messages and warnings).

**Pressures.**  The model's `p1`, `p2` are not absolute chamber pressures.  The seed's
linearised valve law (eq 38) is Q1 = Q0 - 2 K_c p1 (flow into the cap side) and
Q2 = Q0 + 2 K_c p2 (flow out of the rod side): at null (Q0 = 0) no flow passes when
p1 = p2 = 0, so p1 and p2 are deviations from the valve's null pressure, and eq 40 gives
p2 = -p1 at rest (model-notes section 2).  For a symmetric (matched, critically lapped or
slightly underlapped) four-way valve with supply pressure p_s and zero return pressure, each
control port at null sits between two equal orifices, one to supply and one to return, so
its pressure is the one at which both pass the same flow: p_s - P = P - 0, P = p_s / 2
(Merritt, Hydraulic Control Systems, section 5.2; `tests/test_outputs.py` solves the orifice
equations numerically and also recovers the form of eq 38, with 2 K_c the per-port
flow-pressure coefficient and K_c that of the load pressure P1 - P2).  Hence

    P1 = p_s / 2 + p1,    P2 = p_s / 2 + p2    (absolute, Pa),

and a physical chamber pressure stays within [0, p_s].  The seed's force law (eq 41,
F_p = A1 p1 - A2 p2) is used as printed: it omits the constant (A1 - A2) p_s / 2 of the
absolute pressures (model-notes section 2), so the absolute values here are a reading of the
deviations, not an input of the dynamics.  `p_s` comes from the optional parameter
`hydraulics.p_s` (Pa) or is passed explicitly.

**Stroke failures.**  `stroke_failure` names the leg(s) and the end of the stroke
[l_0, l_0 + l_pm] at which a run with status 3 stopped.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np


def null_pressure(p_s: float) -> float:
    """Null pressure of a symmetric four-way valve with zero return pressure: p_s / 2 (Pa)."""
    return 0.5 * float(p_s)


def supply_pressure(params=None, p_s: float | None = None) -> float:
    """The supply pressure p_s (Pa): `p_s` if given, else the parameter `hydraulics.p_s`.

    Raises `ValueError` when neither is there (the key is optional in parameter files).
    """
    if p_s is None and params is not None:
        p_s = getattr(params.hydraulics, "p_s", None)
    if p_s is None:
        raise ValueError("the supply pressure is not known: set hydraulics.p_s (Pa) in the "
                         "parameter file or pass p_s")  # fmt: skip
    value = float(np.asarray(p_s))
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"supply pressure p_s = {value!r} Pa: must be a positive number")
    return value


def absolute_pressures(solution, p_s: float | None = None, *, params=None):
    """Absolute chamber pressures (P1, P2) = (p_s/2 + p1, p_s/2 + p2), Pa, arrays shaped
    like `solution.p1` (time x 6 legs).  `p_s` (Pa) or `params.hydraulics.p_s`."""
    p0 = null_pressure(supply_pressure(params, p_s))
    return p0 + np.asarray(solution.p1, dtype=float), p0 + np.asarray(solution.p2, dtype=float)


class PressureExcursion(NamedTuple):
    """One chamber of one leg outside [0, p_s] for part of the run."""

    leg: int  # 1..6
    chamber: str  # "p1" (cap side) or "p2" (rod side)
    bound: str  # "below 0" (cavitation) or "above p_s"
    t_first: float  # first sample outside, s
    t_last: float  # last sample outside, s
    n_samples: int  # samples outside
    extreme: float  # most negative (below 0) or largest (above p_s) absolute pressure, Pa


def pressure_excursions(
    solution, p_s: float | None = None, *, params=None
) -> list[PressureExcursion]:
    """Which legs' chambers leave the physical range [0, p_s] of absolute pressure, when,
    and how far (valid samples only).  Empty when the run stays inside.

    **Arguments:** an unbatched `Solution` (or anything with `t`, `p1`, `p2` and optionally
    `valid`); `p_s` in Pa, or taken from `params.hydraulics.p_s`.
    **Returns:** `PressureExcursion`s ordered by leg, chamber, bound.
    """
    ps = supply_pressure(params, p_s)
    P1, P2 = absolute_pressures(solution, ps)
    t = np.asarray(solution.t, dtype=float)
    if t.ndim != 1:
        raise ValueError(f"needs an unbatched Solution, got t of shape {t.shape}")
    valid = np.asarray(getattr(solution, "valid", np.ones(t.shape, bool)), dtype=bool)
    out = []
    for leg in range(P1.shape[1]):
        for name, P in (("p1", P1[:, leg]), ("p2", P2[:, leg])):
            for bound, bad, pick in (("below 0", P < 0.0, np.min), ("above p_s", P > ps, np.max)):
                bad = bad & valid
                if bad.any():
                    idx = np.flatnonzero(bad)
                    out.append(PressureExcursion(leg + 1, name, bound, float(t[idx[0]]),
                                                 float(t[idx[-1]]), int(idx.size),
                                                 float(pick(P[idx]))))  # fmt: skip
    return out


def format_pressure_excursions(excursions: list[PressureExcursion], p_s: float) -> list[str]:
    """One warning line per excursion, e.g. `leg 3 cap-side pressure p1 below 0 (down to
    -1.2 MPa absolute) at t = 0.105 .. 0.31 s (42 samples): p1, p2 are deviations from the
    valve null p_s/2 = 10.3 MPa`."""
    side = {"p1": "cap-side pressure p1", "p2": "rod-side pressure p2"}
    lines = []
    for e in excursions:
        how = "down to" if e.bound == "below 0" else "up to"
        lines.append(f"leg {e.leg} {side[e.chamber]} {e.bound} ({how} {e.extreme / 1e6:.3g} MPa "
                     f"absolute, supply p_s = {p_s / 1e6:.4g} MPa) at t = {e.t_first:.4g} .. "
                     f"{e.t_last:.4g} s ({e.n_samples} samples)")  # fmt: skip
    if lines:
        lines.append(f"(absolute pressure = p_s/2 + p: p1, p2 are deviations from the valve "
                     f"null pressure p_s/2 = {p_s / 2e6:.4g} MPa; the linearised valve law "
                     "does not stop them at 0 or p_s)")  # fmt: skip
    return lines


class StrokeHit(NamedTuple):
    """A leg at (or past) an end of its stroke when a run stopped."""

    leg: int  # 1..6
    end: str  # "lower" (l_0, fully retracted) or "upper" (l_0 + l_pm, fully extended)
    limit: float  # that end's length, m
    l_p: float  # the leg's length there (estimated at the failure time), m
    t: float  # the failure time, s


def stroke_failure(solution, params, *, tol: float = 2e-5) -> list[StrokeHit]:
    """The leg(s) that stopped a run at the stroke limit, and which end.

    The solve stops where the smallest stroke margin crosses zero (`Solution.t_end`); the
    samples end at the last output time before it, so each leg's length at `t_end` is
    extrapolated from the last valid sample with its rate `ldot_p` (error ~ lddot dt^2 / 2,
    micrometres at 1 kHz).  Returned: every leg whose margin there is within `tol` (m) of the
    smallest (legs that reach the end together in a symmetric motion), plus any leg already
    outside; a run that starts outside the stroke reports its legs at t0.

    **Arguments:** an unbatched `Solution` with `status == 3` (others: empty list) and the
    facility `params` (for l_0, l_pm).
    """
    from ._channels import nearer_end_is_lower, stroke_bounds, stroke_margins
    from ._status import Status

    if int(np.asarray(solution.status)) != Status.STROKE:
        return []
    t = np.asarray(solution.t, dtype=float)
    valid = np.asarray(solution.valid, dtype=bool)
    l_p = np.asarray(solution.l_p, dtype=float)
    ldot = np.asarray(solution.ldot_p, dtype=float)
    t_end = float(np.asarray(solution.t_end))
    lo, hi = stroke_bounds(float(np.asarray(params.actuator.l_0)),
                           float(np.asarray(params.actuator.l_pm)))
    idx = np.flatnonzero(valid & np.all(np.isfinite(l_p), axis=1))
    if idx.size == 0:
        return []
    k = int(idx[-1])
    length = l_p[k] + ldot[k] * max(t_end - t[k], 0.0)
    margin = stroke_margins(length, lo, hi)
    lower = nearer_end_is_lower(length, lo, hi)
    worst = float(margin.min())
    hit = (margin <= max(worst, 0.0) + tol) | (margin < 0.0)
    return [StrokeHit(int(leg) + 1, "lower" if lower[leg] else "upper",
                      lo if lower[leg] else hi, float(length[leg]), t_end)
            for leg in np.flatnonzero(hit)]  # fmt: skip


def format_stroke_failure(hits: list[StrokeHit], at: float | None = None) -> str:
    """E.g. `leg 3 reached the upper end of its stroke (l_0 + l_pm = 3.4 m) at
    t = 0.512 s; leg 5 ...`; empty string for no hits.  A hit at time `at` (the failure
    time the caller prints already) is given without its time."""
    parts = []
    for h in hits:
        what = "l_0" if h.end == "lower" else "l_0 + l_pm"
        state = "retracted" if h.end == "lower" else "extended"
        when = "" if at is not None and f"{h.t:.6g}" == f"{at:.6g}" else f" at t = {h.t:.6g} s"
        parts.append(f"leg {h.leg} reached the {h.end} end of its stroke (fully {state}, "
                     f"{what} = {h.limit:.4g} m){when}")  # fmt: skip
    return "; ".join(parts)

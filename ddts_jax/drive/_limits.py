"""Facility limits a drive must respect, and the checks (host side, NumPy).

Four limits, each per leg: the stroke [l_0, l_0 + l_pm] (less a margin), the leg velocity
|ldot_p|, the deviation of the differential pressure dp = p1 - p2 from its value at t = 0
(the load the table sits on), and the commanded leg acceleration |lddot_c| (eqs 17-21 of the
drive's pose, rate and acceleration: what the servo is asked to do).  The seed gives none of
these numbers; the defaults are engineering assumptions stated in `DriveLimits`.

`kinematic_limits` / `response_limits` give the worst excess of each limit and every time at
which one is exceeded (for the local enforcement, `_enforce.py`); `solution_failure` reads a
run's `Status` (any failure, with its time, and the leg of a stroke failure) as a `Failure`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from ..model._commands import AbstractCommand
from ..model._kinematics import leg_commands
from ..model._params import Params
from ..solving._channels import nearer_end_is_lower, stroke_bounds, stroke_margins
from ..solving._status import Status

#: limit names, in the order they are checked.
LIMIT_NAMES = ("stroke", "leg velocity", "pressure deviation", "command acceleration")


@dataclasses.dataclass(frozen=True)
class DriveLimits:
    """What the facility can do (defaults are assumptions: the seed gives no numbers).

    - `stroke_margin`: m kept clear of both stroke ends (default 0).
    - `leg_velocity`: largest |ldot_p|, m/s (default 0.5).
    - `pressure_deviation`: largest |dp(t) - dp(0)| per leg, Pa (default 10 MPa, half of
      a 21 MPa supply).
    - `command_acceleration`: largest commanded leg acceleration |lddot_c|, m/s^2
      (default 10, about 1 g).
    """

    stroke_margin: float = 0.0
    leg_velocity: float = 0.5
    pressure_deviation: float = 10e6
    command_acceleration: float = 10.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (np.isfinite(v) and (v >= 0 if f.name == "stroke_margin" else v > 0)):
                raise InputError(argument=f"limits.{f.name}", value=v,
                                 what="must be a positive number")


@dataclasses.dataclass(frozen=True)
class LimitViolation:
    """The worst excess of one limit: `limit` (one of `LIMIT_NAMES`), `leg` (1-6), `t` (s),
    `value` and `bound` (SI units), `where` ("target", "drive" or "response"), `facility`
    (the perturbed facility's index under `robust`, else None)."""

    limit: str
    leg: int
    t: float
    value: float
    bound: float
    where: str = "response"
    facility: int | None = None

    def message(self) -> str:
        unit = {"stroke": "m", "leg velocity": "m/s", "pressure deviation": "MPa",
                "command acceleration": "m/s^2"}[self.limit]  # fmt: skip
        scale = 1e-6 if self.limit == "pressure deviation" else 1.0
        what = {"stroke": "leg length", "leg velocity": "|ldot_p|",
                "pressure deviation": "|dp - dp(0)|",
                "command acceleration": "commanded |lddot_c|"}[self.limit]  # fmt: skip
        if self.limit == "stroke":
            bound = f"stroke {self.bound:.4g} m"
        else:
            bound = f"limit {self.bound * scale:.4g} {unit}"
        where = self.where if self.facility is None else \
            f"{self.where} on perturbed facility {self.facility}"
        return (f"{self.limit} limit exceeded by the {where}: leg {self.leg} {what} "
                f"{self.value * scale:.4g} {unit} at t = {self.t:.4g} s ({bound})")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self) | {"message": self.message()}


def _worst(excess: np.ndarray, t: np.ndarray):
    """(time index, leg index) of the largest positive excess (time, 6), or None."""
    if excess.size == 0 or not np.any(excess > 0):
        return None
    i, j = np.unravel_index(int(np.argmax(excess)), excess.shape)
    return int(i), int(j)


@jax.jit
def _leg_kinematics(params, pose, rate, acc):
    return jax.vmap(lambda p, r, a: leg_commands(params, p, r, a))(pose, rate, acc)


def command_legs(params: Params, command: AbstractCommand, t: np.ndarray):
    """Commanded leg lengths, velocities and accelerations (each (n, 6)) at times `t`."""
    pose, rate, acc = jax.vmap(command.trajectory)(jnp.asarray(t, dtype=jnp.float64))
    return tuple(np.asarray(a) for a in _leg_kinematics(params, pose, rate, acc))


def _excess_arrays(l, ldot, lddot, dp, lo, hi, limits):
    """name -> (excess (n, 6), value (n, 6), bound (n, 6)) of each limit given (None skips);
    the stroke's excess is minus the stroke margin inside [lo, hi]."""
    out = {}
    if l is not None:
        bound = np.where(nearer_end_is_lower(l, lo, hi), lo, hi)
        excess = -stroke_margins(l, lo, hi)
        out["stroke"] = (np.where(np.isfinite(excess), excess, -np.inf), l, bound)
    if ldot is not None:
        v = np.abs(ldot)
        out["leg velocity"] = (v - limits.leg_velocity, v, np.full_like(v, limits.leg_velocity))
    if dp is not None:
        dev = np.abs(dp - dp[:1]) if dp.size else dp
        out["pressure deviation"] = (dev - limits.pressure_deviation, dev,
                                     np.full_like(dev, limits.pressure_deviation))
    if lddot is not None:
        a = np.abs(lddot)
        out["command acceleration"] = (a - limits.command_acceleration, a,
                                       np.full_like(a, limits.command_acceleration))
    return out


def _violations(arrays: dict, t: np.ndarray, where: str, facility=None) -> list[LimitViolation]:
    out = []
    for name in LIMIT_NAMES:
        if name not in arrays:
            continue
        excess, value, bound = arrays[name]
        hit = _worst(np.where(np.isfinite(excess), excess, -np.inf), t)
        if hit:
            i, j = hit
            out.append(LimitViolation(name, j + 1, float(t[i]), float(value[i, j]),
                                      float(bound[i, j]), where, facility))  # fmt: skip
    return out


def _exceeded(arrays: dict) -> np.ndarray:
    """(n,) True where any limit of `arrays` is exceeded on any leg."""
    masks = [np.any(e > 0, axis=1) for e, _, _ in arrays.values()]
    return np.any(masks, axis=0) if masks else np.zeros(0, dtype=bool)


def _bounds(params: Params, limits: DriveLimits) -> tuple[float, float]:
    return stroke_bounds(float(params.actuator.l_0), float(params.actuator.l_pm),
                         limits.stroke_margin)


def kinematic_limits(params: Params, command: AbstractCommand, t: np.ndarray,
                     limits: DriveLimits, where: str) -> tuple[list[LimitViolation], np.ndarray]:
    """(the worst excess of each limit, the times (of `t`) at which any is exceeded) of the
    stroke, leg velocity and commanded acceleration of a pose history followed exactly."""
    l_c, ldot_c, lddot_c = command_legs(params, command, t)
    arrays = _excess_arrays(l_c, ldot_c, lddot_c, None, *_bounds(params, limits), limits)
    return _violations(arrays, t, where), np.asarray(t)[_exceeded(arrays)]


def check_kinematics(params: Params, command: AbstractCommand, t: np.ndarray,
                     limits: DriveLimits, where: str) -> list[LimitViolation]:
    """Stroke, leg velocity and commanded acceleration of a pose history followed exactly
    (the target, or a drive as a command)."""
    return kinematic_limits(params, command, t, limits, where)[0]


def response_limits(params: Params, solution, limits: DriveLimits,
                    facility: int | None = None) -> tuple[list[LimitViolation], np.ndarray]:
    """(the worst excess of each limit, the times at which any is exceeded) of the stroke,
    leg velocity and pressure deviation of a simulated response, over its valid samples.
    A run that a leg left its stroke (`Status.STROKE`) adds that leg at its failure time.
    The other failures are not limits: `solution_failure` reports them."""
    t = np.asarray(solution.t)
    ok = np.asarray(solution.valid)
    lo, hi = _bounds(params, limits)
    arrays = _excess_arrays(np.asarray(solution.l_p)[ok], np.asarray(solution.ldot_p)[ok], None,
                            np.asarray(solution.dp)[ok], lo, hi, limits)  # fmt: skip
    out = _violations(arrays, t[ok], "response", facility)
    times = t[ok][_exceeded(arrays)] if np.any(ok) else np.zeros(0)
    if Status(int(solution.status)) == Status.STROKE:
        t_end = float(solution.t_end)
        leg, bound = stroke_leg(params, solution, lo, hi)
        out = [v for v in out if v.limit != "stroke"]
        out.insert(0, LimitViolation("stroke", leg, t_end, bound, bound, "response", facility))
        times = np.append(times, t_end)
    return out, times


def check_response(params: Params, solution, limits: DriveLimits,
                   facility: int | None = None) -> list[LimitViolation]:
    """Stroke, leg velocity and pressure deviation of a simulated `Solution` (see
    `response_limits`)."""
    return response_limits(params, solution, limits, facility)[0]


def stroke_leg(params: Params, solution, lo: float | None = None,
               hi: float | None = None) -> tuple[int, float]:
    """(leg 1-6, stroke end) of a run that left its stroke: the leg nearest an end at the last
    valid sample (leg 1 when there is none)."""
    if lo is None:
        lo, hi = stroke_bounds(float(params.actuator.l_0), float(params.actuator.l_pm))
    ok = np.asarray(solution.valid)
    l_p = np.asarray(solution.l_p)[ok]
    if not l_p.size:
        return 1, lo
    last = l_p[-1]
    j = int(np.argmin(stroke_margins(last, lo, hi)))
    return j + 1, float(lo if nearer_end_is_lower(last[j], lo, hi) else hi)


@dataclasses.dataclass(frozen=True)
class Failure:
    """A simulation of a drive that did not complete: `status` (a `Status`), `t` (the
    failure time, s), `leg` (1-6, for a stroke failure; else None), `facility` (the index of
    the perturbed facility under `robust`; None for the facility itself)."""

    status: Status
    t: float
    leg: int | None = None
    facility: int | None = None

    def message(self) -> str:
        where = "" if self.facility is None else f" on perturbed facility {self.facility}"
        leg = "" if self.leg is None else f", leg {self.leg}"
        return f"{self.status.message}{where} at t = {self.t:.4g} s{leg}"

    def to_dict(self) -> dict:
        return {"status": self.status.message, "code": int(self.status), "t": self.t,
                "leg": self.leg, "facility": self.facility, "message": self.message()}


def solution_failure(params: Params, solution, facility: int | None = None) -> Failure | None:
    """The `Failure` of a simulated `Solution` (None when its status is OK)."""
    code = Status(int(solution.status))
    if code == Status.OK:
        return None
    leg = stroke_leg(params, solution)[0] if code == Status.STROKE else None
    return Failure(code, float(solution.t_end), leg, facility)


def margins(params: Params, solution, command: AbstractCommand, t_cmd: np.ndarray) -> dict:
    """The largest value of each limited quantity (for the report), SI units."""
    ok = np.asarray(solution.valid)
    l_p = np.asarray(solution.l_p)[ok]
    lo, hi = stroke_bounds(float(params.actuator.l_0), float(params.actuator.l_pm))
    dp = np.asarray(solution.dp)[ok]
    lddot_c = command_legs(params, command, t_cmd)[2]
    return {
        "min_stroke_margin_m": float(np.min(stroke_margins(l_p, lo, hi))) if l_p.size else float("nan"),
        "max_leg_velocity_m_s": float(np.max(np.abs(np.asarray(solution.ldot_p)[ok]))) if l_p.size else float("nan"),
        "max_pressure_deviation_Pa": float(np.max(np.abs(dp - dp[:1]))) if dp.size else float("nan"),
        "max_command_acceleration_m_s2": float(np.max(np.abs(lddot_c))),
    }  # fmt: skip

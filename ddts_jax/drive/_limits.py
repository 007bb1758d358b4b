"""Facility limits a drive must respect, and the checks (host side, NumPy).

Four limits, each per leg: the stroke [l_0, l_0 + l_pm] (less a margin), the leg velocity
|ldot_p|, the deviation of the differential pressure dp = p1 - p2 from its value at t = 0
(the load the table sits on), and the commanded leg acceleration |lddot_c| (eqs 17-21 of the
drive's pose, rate and acceleration: what the servo is asked to do).  The seed gives none of
these numbers; the defaults are engineering assumptions stated in `DriveLimits`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .._commands import AbstractCommand
from .._kinematics import leg_commands
from .._errors import InputError
from .._params import Params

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
    `value` and `bound` (SI units), `where` ("target", "drive" or "response")."""

    limit: str
    leg: int
    t: float
    value: float
    bound: float
    where: str = "response"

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
        return (f"{self.limit} limit exceeded by the {self.where}: leg {self.leg} {what} "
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


def check_kinematics(params: Params, command: AbstractCommand, t: np.ndarray,
                     limits: DriveLimits, where: str) -> list[LimitViolation]:
    """Stroke, leg velocity and commanded acceleration of a pose history followed exactly
    (the target, or a drive as a command)."""
    l_c, ldot_c, lddot_c = command_legs(params, command, t)
    out = []
    lo = float(params.actuator.l_0) + limits.stroke_margin
    hi = float(params.actuator.l_0 + params.actuator.l_pm) - limits.stroke_margin
    out += _stroke(l_c, t, lo, hi, where)
    hit = _worst(np.abs(ldot_c) - limits.leg_velocity, t)
    if hit:
        i, j = hit
        out.append(LimitViolation("leg velocity", j + 1, float(t[i]), float(abs(ldot_c[i, j])),
                                  limits.leg_velocity, where))  # fmt: skip
    hit = _worst(np.abs(lddot_c) - limits.command_acceleration, t)
    if hit:
        i, j = hit
        out.append(LimitViolation("command acceleration", j + 1, float(t[i]),
                                  float(abs(lddot_c[i, j])), limits.command_acceleration,
                                  where))  # fmt: skip
    return out


def _stroke(l: np.ndarray, t: np.ndarray, lo: float, hi: float, where: str):
    excess = np.maximum(lo - l, l - hi)
    hit = _worst(np.where(np.isfinite(excess), excess, -np.inf), t)
    if not hit:
        return []
    i, j = hit
    return [LimitViolation("stroke", j + 1, float(t[i]), float(l[i, j]),
                           lo if l[i, j] < lo else hi, where)]  # fmt: skip


def check_response(params: Params, solution, limits: DriveLimits) -> list[LimitViolation]:
    """Stroke, leg velocity and pressure deviation of a simulated `Solution`.  A run that a
    leg left its stroke (status 3) is reported at its failure time."""
    t = np.asarray(solution.t)
    ok = np.asarray(solution.valid)
    l_p = np.asarray(solution.l_p)[ok]
    out = []
    lo = float(params.actuator.l_0) + limits.stroke_margin
    hi = float(params.actuator.l_0 + params.actuator.l_pm) - limits.stroke_margin
    if int(solution.status) == 3 and not np.any(ok):
        out.append(LimitViolation("stroke", 1, float(solution.t_end), float("nan"), lo))
    elif int(solution.status) == 3:
        # the leg nearest an end at the last valid sample left the stroke
        last = l_p[-1]
        j = int(np.argmin(np.minimum(last - lo, hi - last)))
        bound = lo if last[j] - lo < hi - last[j] else hi
        out.append(LimitViolation("stroke", j + 1, float(solution.t_end), float(bound), bound))
    else:
        out += _stroke(l_p, t[ok], lo, hi, "response")
    ldot = np.abs(np.asarray(solution.ldot_p)[ok])
    hit = _worst(ldot - limits.leg_velocity, t[ok])
    if hit:
        i, j = hit
        out.append(LimitViolation("leg velocity", j + 1, float(t[ok][i]), float(ldot[i, j]),
                                  limits.leg_velocity))  # fmt: skip
    dp = np.asarray(solution.dp)[ok]
    dev = np.abs(dp - dp[:1]) if dp.size else dp
    hit = _worst(dev - limits.pressure_deviation, t[ok])
    if hit:
        i, j = hit
        out.append(LimitViolation("pressure deviation", j + 1, float(t[ok][i]),
                                  float(dev[i, j]), limits.pressure_deviation))  # fmt: skip
    return out


def margins(params: Params, solution, command: AbstractCommand, t_cmd: np.ndarray) -> dict:
    """The largest value of each limited quantity (for the report), SI units."""
    ok = np.asarray(solution.valid)
    l_p = np.asarray(solution.l_p)[ok]
    lo = float(params.actuator.l_0)
    hi = lo + float(params.actuator.l_pm)
    dp = np.asarray(solution.dp)[ok]
    lddot_c = command_legs(params, command, t_cmd)[2]
    return {
        "min_stroke_margin_m": float(np.min(np.minimum(l_p - lo, hi - l_p))) if l_p.size else float("nan"),
        "max_leg_velocity_m_s": float(np.max(np.abs(np.asarray(solution.ldot_p)[ok]))) if l_p.size else float("nan"),
        "max_pressure_deviation_Pa": float(np.max(np.abs(dp - dp[:1]))) if dp.size else float("nan"),
        "max_command_acceleration_m_s2": float(np.max(np.abs(lddot_c))),
    }  # fmt: skip

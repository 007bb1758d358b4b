"""The output channels of the model and the stroke margin: one definition each.

Every path that reports what the table does (`simulate` and `simulate_batch` for a
`Solution`, the fixed-step loop `fixed_step_batch`, the sweep's metrics, the drive's limit
checks, the stroke-failure messages) takes its channels and its stroke margin from here.

Channels (six columns each, one per leg or pose component), from (params, command, t,
state):

| name | meaning | seed |
|---|---|---|
| `pose` | (x_I, y_I, z_I, theta, psi, phi) of the table | state |
| `cmd_pose` | the commanded pose at t | `command.trajectory` |
| `l_p` | actuator lengths, m | eqs 113-114 |
| `ldot_p` | actuator rates, m/s: J_i . (v_T, omega) | eqs 46, 82-84 |
| `l_c` | commanded leg lengths, m | eqs 17-21 |
| `p1`, `p2` | chamber pressures (deviations from the valve null), Pa | eqs 38-40 |
| `dp` | p1 - p2, Pa | |

The stroke margin of a leg is its distance to the nearer end of the stroke
[l_0, l_0 + l_pm]: min(l_p - l_0, l_0 + l_pm - l_p), negative when the leg is outside.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ..model._kinematics import actuator_frames, leg_commands, leg_vectors, rotation_matrix
from ..model._linalg import rows_dot

#: every output channel, in `Solution` order
CHANNELS: tuple[str, ...] = ("pose", "cmd_pose", "l_p", "ldot_p", "l_c", "p1", "p2", "dp")
#: the channels that are functions of the state alone
STATE_CHANNELS: tuple[str, ...] = ("pose", "p1", "p2", "dp")


def _xp(*xs):
    """NumPy for host arrays and numbers (no JAX operation is compiled), else jax.numpy."""
    return np if all(isinstance(x, (np.ndarray, np.generic, float, int)) for x in xs) else jnp


def state_channels(y, names=STATE_CHANNELS) -> dict:
    """`pose`, `p1`, `p2`, `dp` (those of `names`) of a state `y` (any leading axes; NumPy
    leaves give NumPy arrays, with the same operations)."""
    xp = _xp(y.r_I, y.euler, y.p1, y.p2)
    out = {}
    for name in names:
        if name == "pose":
            out[name] = xp.concatenate([y.r_I, y.euler], axis=-1)
        elif name == "p1":
            out[name] = y.p1
        elif name == "p2":
            out[name] = y.p2
        elif name == "dp":
            out[name] = y.p1 - y.p2
        else:
            raise ValueError(f"{name!r} is not a state channel ({', '.join(STATE_CHANNELS)})")
    return out


def leg_lengths(params, y):
    """The actuator lengths l_p (6,) of one state, m (eqs 113-114)."""
    r_s = leg_vectors(params.geometry, y.r_I, rotation_matrix(y.euler))
    return jnp.sqrt(jnp.sum(r_s**2, axis=-1))


def output_channels(params, command, t, y, names=CHANNELS) -> dict:
    """The channels `names` (of `CHANNELS`) of one member at time `t` in state `y`:
    {name: (6,) array}.  Only what they need is computed (the actuator frames for
    `ldot_p`, the command for `cmd_pose` and `l_c`)."""
    bad = [n for n in names if n not in CHANNELS]
    if bad:
        raise ValueError(f"unknown channels {bad}: use some of {', '.join(CHANNELS)}")
    out = {}
    A = rotation_matrix(y.euler)
    if "ldot_p" in names:
        frames = actuator_frames(params, y.r_I, A)
        out["l_p"] = frames.l_p
        out["ldot_p"] = rows_dot(frames.J, jnp.concatenate([y.v_T, y.omega]))
    elif "l_p" in names:
        out["l_p"] = jnp.sqrt(jnp.sum(leg_vectors(params.geometry, y.r_I, A) ** 2, axis=-1))
    if "cmd_pose" in names or "l_c" in names:
        pose_c, rate_c, acc_c = command.trajectory(t)
        out["cmd_pose"] = pose_c
        out["l_c"] = leg_commands(params, pose_c, rate_c, acc_c)[0]
    out.update(state_channels(y, [n for n in names if n in STATE_CHANNELS]))
    return {n: out[n] for n in names}


def stroke_bounds(l_0, l_pm, clearance=0.0):
    """(lo, hi) = (l_0 + clearance, l_0 + l_pm - clearance): the stroke less a clearance."""
    return l_0 + clearance, l_0 + l_pm - clearance


def stroke_margins(l_p, lo, hi):
    """Each leg's stroke margin, m: min(l_p - lo, hi - l_p), negative outside [lo, hi]
    (`stroke_bounds`).  Arrays of any shape; NumPy in, NumPy out (the host-side checks
    compile nothing)."""
    return _xp(l_p, lo, hi).minimum(l_p - lo, hi - l_p)


def nearer_end_is_lower(l_p, lo, hi):
    """Whether each leg is nearer the lower end `lo` of [lo, hi] than the upper one."""
    return (l_p - lo) < (hi - l_p)


def stroke_margin(params, y):
    """Smallest stroke margin of the six legs of a state, m (negative when a leg is
    outside): the terminating event of `simulate` and the freeze of `simulate_batch`."""
    return jnp.min(stroke_margins(leg_lengths(params, y), *stroke_bounds(
        params.actuator.l_0, params.actuator.l_pm)))

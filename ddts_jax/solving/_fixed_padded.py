"""`fixed_step_padded`: `fixed_step_batch` with the dense output, as a program keyed by its
structure only (issue 20: one compiled program per kind of question).

`fixed_step_batch` takes the end time, the step and the output times as host numbers: the
number of steps n = ceil((t1 - t0) / dt) is the length of its `lax.scan` and the output
times are laid out per step (`_dense.points`) into constant tables, so every other t1, dt
or grid is another trace and compile.  Here the step `h` and the number of steps to take
`live_steps` are traced values, and the output times come laid out already
(`_dense.padded_points`): tables of a padded number of rows (the scan's length, a bucket,
`_segments.bucket`) and a padded number of output slots, which may be traced arguments.
Steps from `live_steps` on are skipped by a `lax.cond` (no vector field is evaluated there:
the padding costs a scan iteration, not a step) and their outputs are NaN; padded output
slots repeat the last time and are dropped on the host.  Steps taken are the same as
`fixed_step_batch`'s at t1 = t0 + live_steps h (the same `_dense_solve`), so are its
results, up to rounding of the traced step.
"""

from __future__ import annotations

from ..model._commands import AbstractCommand
from ..model._params import Params
from ..model._state import State
from ._dense import Points
from ._fixed_batch import METHODS, FixedStepResult, _dense_solve, _setup
from ._rk import DEFAULT_ADJOINT

__all__ = ["fixed_step_padded"]


def fixed_step_padded(params: Params, command: AbstractCommand, h, live_steps,
                      layout: Points, *, method: str = "tsit5", t0: float = 0.0,
                      y0: State | None = None, batched_command: bool = False,
                      channels: tuple[str, ...] = ("pose",),
                      checkpoint_steps: bool = True,
                      adjoint=DEFAULT_ADJOINT) -> FixedStepResult:  # fmt: skip
    """`live_steps` steps of `h` (both may be traced) from `t0` of B facilities, `channels`
    saved from the dense output at the times of `layout` (`_dense.padded_points(times, t0,
    h, live_steps, rows, size)`; its rows are the scan's length).  The other arguments and
    the result are `fixed_step_batch`'s (`t` holds the padded times; `n_steps` the rows)."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    n = int(layout.theta.shape[0])
    common, _ = _setup(params, command, method=method, t0=float(t0), h=h, n=n, y0=y0,
                       batched_command=batched_command, channels=channels, mset=None,
                       settle=0.0, checkpoint_steps=checkpoint_steps,
                       adjoint=adjoint)  # fmt: skip
    return _dense_solve(**common, channels=tuple(channels), metric_times=None,
                        save_times=layout, live_steps=live_steps)

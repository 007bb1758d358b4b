"""Failed simulations during a fit: the error raised when the start fails, and the text that
names the log, the `Status`, the time and (at the stroke limit) the legs.

Levenberg-Marquardt rejects a trial step whose simulation failed (`_lm._lm_step`) and counts
it in the report (`rejected_steps`); a start whose simulation fails cannot be improved (there
is no accepted point to step from), so `identify` raises `FitError` there.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from .._errors import SimulationError
from ..solving._status import Status


class FitError(SimulationError):
    """The simulation of a log failed at the initial parameters of a fit (exit 1 in the CLI).

    `log` names the log (its file), `status` is the `Status`, `t` the failure time (s),
    `detail` the legs at the stroke limit (or "")."""

    def __init__(self, log: str, status: int, t: float, detail: str = ""):
        self.log, self.status, self.detail = log, Status(int(status)), detail
        # the legs' text names the time already (once per leg)
        what = f"{self.status.message}: {detail}" if detail else \
            f"{self.status.message} at t = {t:.6g} s"
        super().__init__(f"{log}: simulation failed at the initial parameters: {what}", None)
        self.t = float(t)


def failure_detail(problem, theta, index: int) -> str:
    """The legs that hit the stroke limit in log `index` at `theta` (one host-side solve;
    "" for any other status)."""
    from ..solving._outputs import format_stroke_failure, stroke_failure
    from ..solving._simulate import simulate
    from ._loss import params_at

    log = problem.logs[index]
    params = params_at(problem, jnp.asarray(theta))
    sol = simulate(params, log.command, log.t1, t0=log.t0, rate=log.rate, throw=False,
                   options=problem.options)  # fmt: skip
    return format_stroke_failure(stroke_failure(sol, params))


def first_failure(status, t_end) -> tuple[int, int, float] | None:
    """(log index, status, time) of the first failed log, or None (host arrays (L,))."""
    status = np.asarray(status)
    bad = np.flatnonzero(status != Status.OK)
    if bad.size == 0:
        return None
    k = int(bad[0])
    return k, int(status[k]), float(np.asarray(t_end)[k])


def rejection_text(rejected: dict) -> str:
    """One line for the summary: how many trial steps were rejected and why."""
    n = rejected["total"]
    if n == 0:
        return "no trial step rejected"
    parts = []
    failed = rejected["failed_simulation"]
    if failed:
        first = rejected["failures"][0]
        parts.append(f"{failed} because the simulation failed (first: iteration "
                     f"{first['iteration']}, {first['log']}: {first['status']} at "
                     f"t = {first['t']:.6g} s)")  # fmt: skip
    if rejected["no_decrease"]:
        parts.append(f"{rejected['no_decrease']} because the loss did not decrease enough")
    return f"{n} trial step(s) rejected: " + "; ".join(parts)

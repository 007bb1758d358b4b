"""Drive iteration on a rig: a measured FRF in the update, and one update step from a
recorded response.

* **Measured FRF** (`measured_frf`): the FRF table of `ddts freqresp --from-log --out`
  (`analysis.read_frf`, commanded pose -> pose) replaces the model's closed loop G(f) in
  the FRF update (`_frf.py`): its complex entries are interpolated linearly (real and
  imaginary parts) onto the drive's frequency grid, held at the lowest measured frequency
  below it (the closed loop is flat there) and at the highest above it (where the taper
  W(f) is 0).  The file must cover the drive's band, `LOW_HZ` .. f_stop, on every entry
  of the iterated axes.
* **One step** (`step`): given the target r, the drive d_k just played and the response y_k
  the rig recorded (a log read by `identify.load_log`), the next drive
  d_{k+1} = d_k + gain K(f) (r - y_k), K the regularised inverse of the model's or the
  measured FRF: the same update as one FRF iteration of `iterate`, and the same local
  enforcement of the limits (`_enforce.py`): a candidate over a limit has its step halved,
  then zeroed, in windows about where it exceeds.  The limit checks are the only
  computation besides the update: the drive followed exactly (stroke, |ldot_c|, |lddot_c|:
  inverse kinematics, no simulation) and, unless `check_model=False`, one simulation of the
  candidate on the model (stroke, |ldot_p|, |dp - dp(0)|; retried at most twice with the
  step reduced), whose error is reported as the model's prediction.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from ..model._commands import POSE_NAMES, AbstractCommand, TableCommand
from ..model._params import Params
from ._enforce import mask as enforce_mask
from ._frf import closed_loop_frf, frequencies, frf_inverse
from ._grid import axes_indices, error_weights, sample_command, table_command, to_knots
from ._limits import DriveLimits, kinematic_limits, response_limits, solution_failure
from ._result import _clean, format_errors, peak_by_axis, peak_error, split_errors

#: the lowest frequency, Hz, a measured FRF must reach (below it, its value there is held)
LOW_HZ = 2.0


def measured_frf(frf, f: np.ndarray, axes: Sequence[int], f_stop: float) -> np.ndarray:
    """G (nf, 6, 6) on the drive's frequencies `f` from a measured FRF: a path to the CSV of
    `ddts freqresp --from-log --out`, or `(frequency_hz, H)` with H (nm, 6, 6).  Entries off
    the iterated `axes` are the identity.  `InputError` when the file's frequencies (where
    every entry of the iterated axes is finite) do not cover `LOW_HZ` .. `f_stop`."""
    from ..analysis import read_frf

    source = str(frf) if isinstance(frf, (str, os.PathLike)) else "the measured FRF"
    fm, H = read_frf(frf) if isinstance(frf, (str, os.PathLike)) else (
        np.asarray(frf[0], dtype=float), np.asarray(frf[1], dtype=complex))
    ax = list(axes)
    sub = H[:, ax][:, :, ax]
    ok = np.all(np.isfinite(sub), axis=(1, 2)) & (fm > 0)
    lo, hi = min(LOW_HZ, float(f_stop)), float(f_stop)
    if not ok.any():
        missing = [f"{POSE_NAMES[i]} <- cmd_{POSE_NAMES[j]}" for i in ax for j in ax
                   if not np.isfinite(H[:, i, j]).any()]  # fmt: skip
        raise InputError(f"{source}: no frequency with every entry of the iterated axes "
                         f"({', '.join(POSE_NAMES[a] for a in ax)})"
                         + (f"; missing {missing[0]}" if missing else ""))
    given = (float(fm[ok].min()), float(fm[ok].max()))
    if given[0] > lo * (1 + 1e-9) or given[1] < hi * (1 - 1e-9):
        raise InputError(f"{source}: frequencies {given[0]:g} .. {given[1]:g} Hz (every entry "
                         f"of the iterated axes) do not cover the drive's band {lo:g} .. "
                         f"{hi:g} Hz (f_stop)")  # fmt: skip
    G = np.broadcast_to(np.eye(6, dtype=complex), (f.size, 6, 6)).copy()
    for i in ax:
        for j in ax:
            h = H[ok, i, j]
            G[:, i, j] = np.interp(f, fm[ok], h.real) + 1j * np.interp(f, fm[ok], h.imag)
    return G


@dataclasses.dataclass
class StepResult:
    """Outcome of `step`: the next drive (`t_knots`, `values`, `drive`), the error of the
    response given (`errors_before`, `peak_before`, `peak_by_axis`), the model's prediction
    for the next drive (`errors_predicted`, None without the model check) and what the
    limits did."""

    t_knots: np.ndarray
    values: np.ndarray
    drive: TableCommand
    axes: tuple[str, ...]
    peak_before: float
    errors_before: dict
    peak_by_axis: dict
    errors_predicted: dict | None
    step_limited: bool
    rejected: list
    stopped: str | None
    settings: dict

    @property
    def ok(self) -> bool:
        return self.stopped is None

    def message(self) -> str:
        if self.stopped:
            return f"no next drive: {self.stopped}"
        out = f"error of the response given: {format_errors(self.errors_before)}"
        if self.errors_predicted is not None:
            out += f"; next drive on the model: {format_errors(self.errors_predicted)}"
        return out + (" (step reduced locally at a limit)" if self.step_limited else "")

    def report(self) -> dict:
        return _clean({
            "mode": "step", "ok": self.ok, "message": self.message(), "axes": list(self.axes),
            "error_before": self.errors_before, "peak_error_before": self.peak_before,
            "peak_by_axis_before": self.peak_by_axis,
            "error_predicted_on_model": self.errors_predicted,
            "step_limited": self.step_limited, "rejected_attempts": self.rejected,
            "settings": self.settings,
        })  # fmt: skip


def _uniform_knots(tk: np.ndarray, values: np.ndarray, t1: float, source: str) -> None:
    h = np.diff(tk)
    if tk.size < 4 or abs(tk[0]) > 1e-9 or np.ptp(h) > 1e-6 * h.mean():
        raise InputError(f"{source}: not a drive: knots must be uniform from t = 0 (the CSV "
                         "that ddts drive writes)")  # fmt: skip
    if abs(tk[-1] - t1) > 1e-6 * max(t1, 1.0):
        raise InputError(f"{source}: the drive spans 0 .. {tk[-1]:g} s; the target spans "
                         f"0 .. {t1:g} s")  # fmt: skip


def _response_pose(response, t1: float, target_rate: float, source: str):
    """(times, poses (n, 6)) of a response log (a path or an `identify.Log`), checked to be
    on the target's time base."""
    from ..identify import load_log

    log = load_log(response, need_command=False, channels=("pose",)) \
        if isinstance(response, (str, os.PathLike)) else response
    tol = 1.0 / log.rate + 1e-9
    if abs(log.t0) > tol or abs(log.t1 - t1) > tol:
        raise InputError(f"{source}: the response spans {log.t0:g} .. {log.t1:g} s at "
                         f"{log.rate:g} Hz; the target spans 0 .. {t1:g} s at "
                         f"{target_rate:g} Hz: record the response on the target's time "
                         "base (t from 0 to the target's end)")  # fmt: skip
    t = log.t
    poses = []
    for name in POSE_NAMES:
        v, m = log.channels[name], log.masks[name]
        poses.append(np.interp(t, t[m], v[m]))
    return t, np.stack(poses, axis=1)


def step(
    params: Params,
    target: AbstractCommand,
    drive: tuple[np.ndarray, np.ndarray],
    response,
    *,
    frf=None,
    axes: Sequence[str] | None = None,
    settle: float = 0.0,
    limits: DriveLimits | None = None,
    mu: float = 1e-3,
    f_pass: float = 15.0,
    f_stop: float = 25.0,
    gain: float = 1.0,
    limit_pad: float = 0.05,
    check_model: bool = True,
    rtol: float = 1e-6,
    max_steps: int = 100_000,
    t1: float | None = None,
    names: dict | None = None,
) -> StepResult:
    """One drive update from a recorded response (the rig loop: play, record, step).

    **Arguments:**
    - `params`: the model (its FRF when `frf` is None, its limits check); `target`: the
      motion to reproduce (`t1` its end, default the last knot of a `TableCommand`).
    - `drive`: (knot times (n,), knot values (n, 6)) of the drive just played (the CSV of
      `ddts drive`, `read_pose_table`).
    - `response`: what the rig recorded while playing it: a log path (`identify.load_log`
      formats, a `ddts simulate` CSV included) or an `identify.Log`; it needs the pose
      columns and must span the target's 0 .. t1 (to one sample).
    - `frf`: a measured FRF (`measured_frf`), else the model's closed loop linearised at the
      drive's pose at t = 0.  `mu`, `f_pass`, `f_stop`, `gain`, `settle`, `axes`,
      `limits`, `limit_pad`: as in `iterate`.
    - `check_model`: simulate the candidate once on the model for the response limits.
    - `names`: labels for messages (`{"drive": ..., "response": ..., "target": ...}`).

    **Returns:** a `StepResult`.  Raises `InputError` for bad input (time base, columns,
    FRF band); a candidate that cannot be brought within the limits is `stopped`.
    """
    from ..solving._simulate import simulate

    names = {"drive": "the drive", "response": "the response", **(names or {})}
    limits = DriveLimits() if limits is None else limits
    ax = axes_indices(axes)
    if t1 is None:
        if not isinstance(target, TableCommand):
            raise InputError(argument="t1", what="needed for a target that is not a TableCommand")
        t1 = float(np.asarray(target.knots)[-1])
    if not gain > 0:
        raise InputError(argument="gain", value=gain, what="must be positive")
    tk, d = (np.asarray(a, dtype=np.float64) for a in drive)
    _uniform_knots(tk, d, t1, names["drive"])
    rate_target = (1.0 / float(np.median(np.diff(np.asarray(target.knots))))
                   if isinstance(target, TableCommand) else float("nan"))  # fmt: skip
    tf, y = _response_pose(response, t1, rate_target, names["response"])
    if not 0 <= settle < t1:
        raise InputError(argument="settle", value=settle,
                         what=f"must be in [0, t1) (t1 = {t1:g} s)")
    f = frequencies(tk.size, tk[1] - tk[0])
    external = target.external
    G = measured_frf(frf, f, ax, f_stop) if frf is not None else \
        closed_loop_frf(params, table_command(tk, d, external), f)
    K = frf_inverse(G, f, tk.size, ax, mu=mu, f_pass=f_pass, f_stop=f_stop)

    r_f = sample_command(target, tf)
    e = r_f - y
    w_k = error_weights(tk, settle)[:, None]
    s = gain * np.asarray(K(jnp.asarray(w_k * to_knots(e, tf, tk))))
    pad = max(float(limit_pad), 3.0 * float(tk[1] - tk[0]))

    rejected, times_acc, s_try, limited, predicted, stopped = [], np.zeros(0), s, False, None, None
    for attempt in range(3):
        cmd = table_command(tk, d + s_try, external)
        viol, times = kinematic_limits(params, cmd, tf, limits, "drive")
        fails = []
        if check_model:
            sol = simulate(params, cmd, t1, rate=1.0 / float(tf[1] - tf[0]), rtol=rtol,
                           max_steps=max_steps, throw=False)  # fmt: skip
            fails = [x for x in [solution_failure(params, sol)] if x is not None]
            v2, t2 = response_limits(params, sol, limits)
            viol, times = viol + v2, np.concatenate([times, t2])
            pose = np.asarray(sol.pose)
            n = min(pose.shape[0], tf.size)
            predicted = split_errors(r_f[:n] - pose[:n], tf[:n], settle, ax)
        if not viol and not fails:
            break
        rejected.append({"failures": [x.message() for x in fails],
                         "violations": [v.message() for v in viol]})
        if attempt == 2:
            what = fails[0].message() if fails else viol[0].message()
            stopped = f"the next drive exceeds a limit also with the step reduced locally ({what})"
            break
        if fails and not times.size:
            s_try = 0.5 * s_try
        else:
            times_acc = np.concatenate([times_acc, times])
            share = 0.5 if attempt == 0 else 1.0
            s_try = s * (1.0 - share * enforce_mask(tk, times_acc, pad))[:, None]
            limited = True
    values = d + s_try
    return StepResult(
        t_knots=tk, values=values, drive=table_command(tk, values, external),
        axes=tuple(POSE_NAMES[j] for j in ax), peak_before=peak_error(e, tf, settle, ax),
        errors_before=split_errors(e, tf, settle, ax), peak_by_axis=peak_by_axis(e, tf, settle),
        errors_predicted=predicted, step_limited=limited, rejected=rejected, stopped=stopped,
        settings={"frf": str(frf) if isinstance(frf, (str, os.PathLike)) else
                  ("measured" if frf is not None else "model"),
                  "mu": mu, "f_pass": f_pass, "f_stop": f_stop, "gain": gain, "settle": settle,
                  "limit_pad": pad, "check_model": bool(check_model), "t1": t1,
                  "response_rate": 1.0 / float(tf[1] - tf[0]),
                  "knot_spacing": float(tk[1] - tk[0])},
    )  # fmt: skip

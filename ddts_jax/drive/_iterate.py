"""`iterate`: drive iteration, the command that makes the table reproduce a target motion.

Iteration 0 is the plain command (the target itself, resampled on the knot grid).  Each
iteration simulates the current drive on the nonlinear model, takes the pose error against
the target and corrects the drive, by the FRF update (`_frf.py`) or by Gauss-Newton in an
FRF-preconditioned subspace (`_gn.py`, started from the FRF method's first iterate).

Every trial (the plain command, each candidate, and under `robust` each perturbed facility)
is read through its `Status` and checked against the facility limits (`_limits.py`).  The
limits are enforced locally in time (`_enforce.py`): a target that exceeds a limit is
limited in windows about where it does (the iteration aims at that limited target; errors
are reported against the original one), and a candidate over a limit is retried with the
step reduced in windows about where it exceeds, then dropped.  A candidate that fails (a
solver failure, a non-finite state, ...) is retried with half the step, then dropped; a
plain command that fails ends the iteration (`DriveResult.failure`).  The result is the best
iterate that respects every limit and completed on every facility.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from .._errors import InputError
from ..model._commands import POSE_NAMES, AbstractCommand, TableCommand
from ..model._params import Params
from ..solving._simulate import sample_times, simulate
from ..solving._status import Status
from ._enforce import deepen, limit_motion
from ._enforce import mask as enforce_mask
from ._frf import closed_loop_frf, frequencies, frf_inverse
from ._gn import directions, lm_coefficients, response_and_jacobian
from ._gn import windows as windows_gn
from ._grid import (
    SplineMap,
    axes_indices,
    error_weights,
    knot_grid,
    sample_command,
    table_command,
    to_knots,
)
from ._limits import (
    DriveLimits,
    check_kinematics,
    kinematic_limits,
    margins,
    response_limits,
    solution_failure,
)
from ._result import DriveResult as DriveResult
from ._result import (
    _finite,
    split_errors,
)
from ._result import peak_by_axis as peak_by_axis
from ._result import peak_error as peak_error
from ._result import rms_error as rms_error
from ._rig import measured_frf
from ._robust import ROBUST_KEYS, ROBUST_REL, batch_solutions, perturbed_facilities

METHODS = ("frf", "gauss-newton")


# --- error measures ------------------------------------------------------------------------


# --- the iteration -------------------------------------------------------------------------


def _scaled(ref0: np.ndarray, values: np.ndarray, s: float) -> np.ndarray:
    return ref0[None, :] + s * (values - ref0[None, :])


def _fit_kinematics(params, tk, tf, ref, external, limits) -> tuple[float, list]:
    """Largest scale s in (0, 1] of the target about its t = 0 pose that the limits allow
    kinematically, and the target's own violations."""
    viol = check_kinematics(params, table_command(tk, ref, external), tf, limits, "target")
    if not viol:
        return 1.0, []
    lo, hi = 0.0, 1.0
    for _ in range(30):
        mid = 0.5 * (lo + hi)
        cmd = table_command(tk, _scaled(ref[0], ref, mid), external)
        if check_kinematics(params, cmd, tf, limits, "target"):
            hi = mid
        else:
            lo = mid
    return 0.98 * lo, viol


def iterate(
    params: Params,
    target: AbstractCommand,
    t1: float | None = None,
    *,
    method: str = "frf",
    iterations: int = 10,
    axes: Sequence[str] | None = None,
    knot_spacing: float = 0.01,
    rate: float = 1000.0,
    settle: float = 0.0,
    limits: DriveLimits | None = None,
    mu: float = 1e-3,
    f_pass: float = 15.0,
    f_stop: float = 25.0,
    gain: float = 1.0,
    gn_windows: int | None = None,
    robust: bool = False,
    robust_keys: Sequence[str] = ROBUST_KEYS,
    robust_rel: float = ROBUST_REL,
    rtol: float = 1e-6,
    max_steps: int = 100_000,
    tol: float = 0.0,
    limit_pad: float = 0.05,
    frf=None,
    progress: Callable[[dict], None] | None = None,
) -> DriveResult:
    """Find the command (the drive) that makes the table reproduce the target motion.

    **Arguments:**
    - `params`: the facility (`load_params`); `target`: the motion to reproduce, any
      command (a `TableCommand` read from a pose history, a `SineCommand`, ...); its
      external load is kept in the drive.
    - `t1`: end of the target, s (default: the last knot of a `TableCommand` target).
    - `method`: `"frf"` (d_{k+1} = d_k + K(r - y_k), K the regularised inverse of the
      linearised closed loop) or `"gauss-newton"` (Levenberg-Marquardt on the nonlinear
      model, Jacobian by batched forward-mode autodiff, started from the FRF first iterate).
    - `iterations`: number of updates after the plain command (iteration 0).
    - `axes`: pose components iterated on (default all six): their error is minimised and
      their command corrected; the others keep the target as command.
    - `knot_spacing`: spacing of the drive's spline knots, s; `rate`: the rate at which the
      error is evaluated and reported, Hz.
    - `settle`: the error before t = settle is not counted (the table starts at rest: a
      target that is already moving at t = 0 cannot be followed at first).
    - `limits`: `DriveLimits` (stroke margin, leg velocity, pressure deviation, commanded
      acceleration); default `DriveLimits()`.  Enforced: the returned drive respects each
      of them (on every facility under `robust`) unless the plain command itself cannot be
      made to (`DriveResult.stopped` says so); a target beyond them is limited locally
      (`DriveResult.limited`).
    - `mu`, `f_pass`, `f_stop`, `gain`: the FRF inverse's regularisation, its taper (Hz)
      and the relaxation of the update.  `gn_windows`: time windows of the Gauss-Newton
      subspace (default one per 2 s).
    - `robust`: optimise over the facilities of `perturbed_facilities(params, robust_keys,
      robust_rel)` at once (`vmap`): the FRF update uses the mean error of the batch and
      the best iterate is the one with the smallest worst-facility peak error (FRF only).
    - `rtol`, `max_steps`: the simulations' tolerance and step budget.
    - `tol`: stop when the peak error is at most `tol`.
    - `limit_pad`: the taper, s, of the windows in which the target or a step is limited
      (at least 3 knot spacings).
    - `frf`: a measured FRF to use instead of the model's closed loop (a path to the CSV of
      `ddts freqresp --from-log --out`, or `(frequency_hz, H)`; `_rig.measured_frf`); it
      must cover 2 Hz .. `f_stop` (else `InputError`, before any simulation).
    - `progress`: called with each iteration's record.

    **Returns:** a `DriveResult` (`message()` says what was returned and why; `ok` is False
    when the plain command failed, the target was limited where the error counts, or a limit
    or a failure stopped the iteration).  Raises `InputError` naming the argument for bad
    options; a failed simulation is data in the result, never an exception.
    """
    t_start = time.perf_counter()
    limits = DriveLimits() if limits is None else limits
    if method not in METHODS:
        raise InputError(argument="method", value=method, what=f"use one of {', '.join(METHODS)}")
    if robust and method != "frf":
        raise InputError(argument="robust", value=robust, what="needs method 'frf'")
    if int(iterations) != iterations or iterations < 0:
        raise InputError(argument="iterations", value=iterations, what="must be a non-negative integer")
    ax = axes_indices(axes)
    if t1 is None:
        if not isinstance(target, TableCommand):
            raise InputError(argument="t1", what="needed for a target that is not a TableCommand")
        t1 = float(np.asarray(target.knots)[-1])
    t1 = float(t1)
    if not t1 > 0:
        raise InputError(argument="t1", value=t1, what="must be positive")
    if not 0 < knot_spacing <= t1 / 3:
        raise InputError(argument="knot_spacing", value=knot_spacing, what=f"must be in (0, t1/3] (t1 = {t1:g} s)")
    if not rate * knot_spacing >= 2:
        raise InputError(argument="rate", value=rate, what=f"must be at least 2/knot_spacing = {2 / knot_spacing:g} Hz")
    if not 0 <= settle < t1:
        raise InputError(argument="settle", value=settle, what=f"must be in [0, t1) (t1 = {t1:g} s)")
    if not gain > 0:
        raise InputError(argument="gain", value=gain, what="must be positive")

    external = target.external
    tk = knot_grid(t1, knot_spacing)
    f = frequencies(tk.size, tk[1] - tk[0])
    G_measured = measured_frf(frf, f, ax, f_stop) if frf is not None else None
    tf = sample_times(0.0, t1, rate)
    r_k = sample_command(target, tk)
    r_f = sample_command(target, tf)
    w_k = error_weights(tk, settle)[:, None]
    batch = perturbed_facilities(params, robust_keys, robust_rel)[0] if robust else None
    iterated = np.isin(np.arange(6), ax)
    pad = max(float(limit_pad), 3.0 * float(tk[1] - tk[0]))
    aim = {"f": r_f}  # the reference the update aims at: the target, limited where needed

    def evaluate(values):
        cmd = table_command(tk, values, external)
        sol = simulate(params, cmd, t1, rate=rate, rtol=rtol, max_steps=max_steps, throw=False)
        pose = np.asarray(sol.pose)
        fails = [f for f in [solution_failure(params, sol)] if f is not None]
        viol, times = response_limits(params, sol, limits)
        kv, kt = kinematic_limits(params, cmd, tf, limits, "drive")
        viol, times = viol + kv, np.concatenate([times, kt])
        poses = [pose]
        if batch is not None:  # every perturbed facility: its status and its limits
            for i, sb in enumerate(batch_solutions(batch, cmd, t1, rate, rtol, max_steps)):
                f = solution_failure(params, sb, facility=i)
                fails += [f] if f is not None else []
                v, ti = response_limits(params, sb, limits, facility=i)
                viol, times = viol + v, np.concatenate([times, ti])
                poses.append(sb.pose)
        errs = [aim["f"] - p for p in poses]  # against the aim: the update, the selection
        e_t = [r_f - p for p in poses]  # against the original target: what is reported
        peaks = [peak_error(e, tf, settle, ax) for e in e_t]
        return {"cmd": cmd, "sol": sol, "pose": pose, "viol": viol, "times": times,
                "failures": fails, "hard": any(f.status != Status.STROKE for f in fails),
                "errors": errs,
                "peak": max(peak_error(e, tf, settle, ax) for e in errs),
                "rms": float(np.sqrt(np.mean([rms_error(e, tf, settle, ax)**2 for e in errs]))),
                "peak_target": peaks[0], "rms_target": rms_error(e_t[0], tf, settle, ax),
                "split": split_errors(e_t[0], tf, settle, ax),
                "peak_batch": max(peaks[1:]) if batch is not None else None,
                "peaks_batch": peaks[1:]}  # fmt: skip

    # the target, limited locally where it exceeds a limit followed exactly (no simulation)
    def kin_check(values):
        return kinematic_limits(params, table_command(tk, values, external), tf, limits,
                                "target")  # fmt: skip

    windows, scale = [], 1.0
    violations, times = kin_check(r_k)
    violations, now, ref_k = list(violations), list(violations), r_k
    for _ in range(80):
        if not times.size:
            break
        deepen(windows, times, now, pad, 0.85, t1)
        ref_k = limit_motion(r_k, tk, iterated, windows)
        now, times = kin_check(ref_k)
    if not times.size:  # refine each window's share kept: the largest that fits, to 0.3 %
        for w in windows:
            lo_k, hi_k = w.keep, min(1.0, w.keep / 0.85)
            for _ in range(6):
                w.keep = 0.5 * (lo_k + hi_k)
                fits = not kin_check(limit_motion(r_k, tk, iterated, windows))[1].size
                lo_k, hi_k = (w.keep, hi_k) if fits else (lo_k, w.keep)
            w.keep = lo_k
        ref_k = limit_motion(r_k, tk, iterated, windows)
    else:  # local limiting did not fit: scale the whole target (the fallback)
        windows = []
        scale = _fit_kinematics(params, tk, tf, r_k, external, limits)[0]
        ref_k = np.where(iterated, _scaled(r_k[0], r_k, scale), r_k)

    def set_aim(values):
        delta = table_command(tk, values - r_k, None)
        aim["f"] = r_f + sample_command(delta, tf) if windows or scale < 1 else r_f

    # the plain command: the (limited) target; limited further where its response exceeds
    set_aim(ref_k)
    cur = evaluate(ref_k)
    for _ in range(8):
        if cur["hard"] or not (cur["viol"] or cur["failures"]):
            break
        violations += [v for v in cur["viol"][:1] if not violations]
        deepen(windows, cur["times"], cur["viol"], pad, 0.7, t1)
        ref_k = limit_motion(r_k, tk, iterated, windows)
        if scale < 1:
            ref_k = np.where(iterated, _scaled(r_k[0], ref_k, scale), r_k)
        set_aim(ref_k)
        cur = evaluate(ref_k)
    d, plain = ref_k, cur
    history = [_record(0, method, cur, tf, settle, True, 0.0, False, [], t_start)]
    if progress is not None:
        progress(history[-1])
    limited = [w.to_dict(t1) for w in windows]
    outside = np.ones((tf.size, 1))  # 0 in the windows where the target was limited
    for w in limited:
        outside[(tf >= w["t_start"]) & (tf <= w["t_stop"])] = 0.0

    def result(best_k, values, state, stopped, failure=None):
        e_before, e_after = r_f - plain["pose"], r_f - state["pose"]
        robust_info = None
        if batch is not None:
            robust_info = {
                "keys": list(robust_keys), "rel": robust_rel,
                "facilities": len(plain["peaks_batch"]),
                "peak_error_before": [_finite(p) for p in plain["peaks_batch"]],
                "peak_error_after": [_finite(p) for p in state["peaks_batch"]],
                "worst_before": _finite(plain["peak_batch"]),
                "worst_after": _finite(state["peak_batch"]),
                "failures_after": [f.to_dict() for f in state["failures"]],
            }  # fmt: skip
        return DriveResult(
            drive=state["cmd"], t_knots=tk, values=values, t=tf, target=r_f,
            reference=aim["f"], pose_before=plain["pose"], pose_after=state["pose"],
            axes=tuple(POSE_NAMES[j] for j in ax), settle=float(settle), method=method,
            history=history, best_iteration=int(best_k),
            peak_before=peak_error(e_before, tf, settle, ax),
            peak_after=peak_error(e_after, tf, settle, ax),
            rms_before=rms_error(e_before, tf, settle, ax),
            rms_after=rms_error(e_after, tf, settle, ax),
            errors_before=split_errors(e_before, tf, settle, ax),
            errors_after=split_errors(e_after, tf, settle, ax),
            errors_outside=({"before": split_errors(e_before * outside, tf, settle, ax),
                             "after": split_errors(e_after * outside, tf, settle, ax)}
                            if limited else None),
            violations=violations, limited=limited, scale=float(scale),
            margins=margins(params, state["sol"], state["cmd"], tf), limits=limits,
            wall_s=time.perf_counter() - t_start,
            settings={"knot_spacing": knot_spacing, "rate": rate, "mu": mu, "f_pass": f_pass,
                      "f_stop": f_stop, "gain": gain, "rtol": rtol, "iterations": int(iterations),
                      "robust": bool(robust), "t1": t1, "limit_pad": pad,
                      "frf": "model" if frf is None else str(frf)
                      if isinstance(frf, (str, os.PathLike)) else "measured"},
            failure=failure, stopped=stopped, robust=robust_info,
        )  # fmt: skip

    if plain["failures"]:  # nothing to iterate from: the verb's exit 1
        return result(0, d, plain, None, plain["failures"][0])
    if plain["viol"]:
        stop = (f"the plain command exceeds a limit also with the target limited: "
                f"{plain['viol'][0].message()}")  # fmt: skip
        return result(0, d, plain, stop)

    # the linear model and its regularised inverse
    G = closed_loop_frf(params, table_command(tk, d, external), f) if G_measured is None \
        else G_measured
    K = frf_inverse(G, f, tk.size, ax, mu=mu, f_pass=f_pass, f_stop=f_stop)
    ref_aim_k = ref_k  # the aim on the knots (the Gauss-Newton residual)

    def frf_step(state):
        # the mean error against the aim over the facilities (one without `robust`)
        e = np.mean([to_knots(err, tf, tk) for err in state["errors"]], axis=0)
        return gain * np.asarray(K(jnp.asarray(w_k * e)))

    def try_step(values, s):
        """The candidate values + s; one over a limit is retried with s reduced in windows
        about the times it exceeds (1/2, then 0 there), one that failed otherwise with half
        the step.  (trial, step used or None, the rejected attempts)."""
        attempts, times_acc, s_try, limited_step = [], np.zeros(0), s, False
        for attempt in range(3):
            trial = evaluate(values + s_try)
            if not trial["viol"] and not trial["failures"]:
                return trial, s_try, attempts, limited_step
            attempts.append({"failures": [f.message() for f in trial["failures"]],
                             "violations": [v.message() for v in trial["viol"]]})
            if trial["hard"]:
                s_try = 0.5 * s_try
            else:
                times_acc = np.concatenate([times_acc, trial["times"]])
                share = 0.5 if attempt == 0 else 1.0
                s_try = s * (1.0 - share * enforce_mask(tk, times_acc, pad))[:, None]
                limited_step = True
        return trial, None, attempts, limited_step

    best = (cur["peak"], 0, d, cur)
    spline = SplineMap.build(tk) if method == "gauss-newton" else None
    bumps = windows_gn(tk, gn_windows or max(1, int(np.ceil(t1 / 2.0)))) if spline else None
    prev_step, lam, stopped = None, 1e-3, None
    for k in range(1, int(iterations) + 1):
        if cur["peak"] <= tol:
            break
        corr = frf_step(cur)
        if method == "frf" or k == 1:
            steps = [corr]
        else:
            D = directions(corr, ax, bumps, prev_step)
            y_k, dy = response_and_jacobian(params, spline, external, d, D, t1,
                                            (tk.size - 1) / t1, rtol, max_steps)  # fmt: skip
            e_k = w_k * (ref_aim_k - y_k)
            M = (w_k[None] * dy)[:, :, list(ax)].reshape(D.shape[0], -1).T
            steps = []
            for lam_try in (lam, lam * 10, lam * 100):
                c = lm_coefficients(M, e_k[:, list(ax)].ravel(), lam_try)
                steps.append(np.tensordot(c, D, axes=1))
        accepted, step, attempts, limited_step = False, None, [], False
        for i, s in enumerate(steps):
            trial, used, tried, lim_i = try_step(d, s)
            attempts += tried
            limited_step = limited_step or lim_i
            worse = (used is not None and method == "gauss-newton" and k > 1
                     and not trial["rms"] < cur["rms"])  # fmt: skip
            if used is not None and not worse:
                accepted, step = True, used
                if method == "gauss-newton" and k > 1:
                    lam = max(lam * 10**i / 3.0, 1e-8)
                break
        if accepted:
            d, cur, prev_step = d + step, trial, step
            if cur["peak"] < best[0]:
                best = (cur["peak"], k, d, cur)
        rel = float(np.max(np.abs(step))) if accepted else 0.0
        history.append(_record(k, method, trial if not accepted else cur, tf, settle,
                               accepted, rel, limited_step, attempts, t_start))  # fmt: skip
        if progress is not None:
            progress(history[-1])
        if not accepted:
            lam *= 1000.0
            if trial["failures"]:
                stopped = (f"iteration {k}: the candidate failed ({trial['failures'][0].message()})"
                           ", also with a smaller step")  # fmt: skip
            elif trial["viol"]:
                stopped = (f"iteration {k}: the candidate exceeds a limit also with the step "
                           f"reduced locally ({trial['viol'][0].message()})")  # fmt: skip
                violations += [v for v in trial["viol"][:1]]
            if method == "frf" or stopped:
                break
    _, k_best, d_best, s_best = best
    return result(k_best, d_best, s_best, stopped)


def _record(k, method, state, tf, settle, accepted, step, limited_step, attempts,
            t_start) -> dict:
    """One history entry; every error is against the original target (None after a failed
    run); `status` is "ok" or the first failure's message."""
    fails = state["failures"]
    out = {
        "iteration": k,
        "method": "plain" if k == 0 else ("frf" if method == "frf" or k == 1 else method),
        "peak_error": _finite(state["peak_target"]),
        "rms_error": _finite(state["rms_target"]),
        **state["split"],
        "peak_by_axis": peak_by_axis(state["errors"][0], tf, settle) if not fails else None,
        "accepted": bool(accepted),
        "status": fails[0].message() if fails else "ok",
        "failures": [f.to_dict() for f in fails],
        "step": step,
        "step_limited": bool(limited_step),
        "rejected_attempts": attempts,
        "violations": [v.message() for v in state["viol"]],
        "wall_s": time.perf_counter() - t_start,
    }
    if state["peak_batch"] is not None:
        out["peak_error_batch"] = _finite(state["peak_batch"])
    return out

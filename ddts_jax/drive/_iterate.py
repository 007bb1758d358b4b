"""`iterate`: drive iteration, the command that makes the table reproduce a target motion.

Iteration 0 is the plain command (the target itself, resampled on the knot grid).  Each
iteration simulates the current drive on the nonlinear model, takes the pose error against
the target and corrects the drive, by the FRF update (`_frf.py`) or by Gauss-Newton in an
FRF-preconditioned subspace (`_gn.py`, started from the FRF method's first iterate).  Every
candidate is checked against the facility limits (`_limits.py`): one that exceeds a limit is
retried with half the step (twice), then the iteration stops.  The result is the best
iterate that respects every limit.  A target whose motion itself exceeds a limit (stroke,
leg velocity, commanded acceleration) is followed as well as the limits allow: the
iteration aims at the target scaled about its pose at t = 0 by the largest factor that
keeps it inside, and the result names the limit, the leg and the time.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence

import jax.numpy as jnp
import numpy as np

from .._commands import POSE_NAMES, AbstractCommand, TableCommand
from .._errors import InputError
from .._params import Params
from .._simulate import sample_times, simulate
from ._frf import closed_loop_frf, frequencies, frf_inverse
from ._gn import directions, lm_coefficients, response_and_jacobian, windows
from ._grid import SplineMap, knot_grid, sample_command, table_command
from ._limits import DriveLimits, LimitViolation, check_kinematics, check_response, margins
from ._robust import ROBUST_KEYS, ROBUST_REL, batch_response, perturbed_facilities

METHODS = ("frf", "gauss-newton")


# --- error measures ------------------------------------------------------------------------


def error_weights(t: np.ndarray, settle: float) -> np.ndarray:
    """Weight of the error in the update: 0 before settle/2, a half-cosine ramp to 1 at
    `settle`, 1 after (all 1 for settle = 0)."""
    if settle <= 0:
        return np.ones_like(t)
    x = np.clip((t - 0.5 * settle) / (0.5 * settle), 0.0, 1.0)
    return 0.5 * (1.0 - np.cos(np.pi * x))


def peak_error(error: np.ndarray, t: np.ndarray, settle: float, axes: Sequence[int]) -> float:
    """max over t >= settle and the axes of |error| (m for translations, rad for rotations;
    NaN samples, after a failed run, count as infinite)."""
    e = np.abs(np.asarray(error)[t >= settle][:, list(axes)])
    return float(np.max(np.where(np.isfinite(e), e, np.inf))) if e.size else 0.0


def rms_error(error: np.ndarray, t: np.ndarray, settle: float, axes: Sequence[int]) -> float:
    e = np.asarray(error)[t >= settle][:, list(axes)]
    return float(np.sqrt(np.mean(e**2))) if e.size else 0.0


def peak_by_axis(error: np.ndarray, t: np.ndarray, settle: float) -> dict[str, float]:
    e = np.abs(np.asarray(error)[t >= settle])
    return {n: float(np.max(e[:, j])) if e.size else 0.0 for j, n in enumerate(POSE_NAMES)}


# --- the result ----------------------------------------------------------------------------


@dataclasses.dataclass
class DriveResult:
    """Outcome of `iterate` (host-side NumPy values).

    - `drive`: the best drive that respects the limits, a `TableCommand` on the knots
      `t_knots` with values `values` (n, 6); `save(path)` writes it as a command file.
    - `t`, `target`, `pose_before`, `pose_after`: the evaluation grid (the `rate` of
      `iterate`), the target and the table pose with the plain command and with the drive.
    - `peak_before`, `peak_after`, `improvement`: peak pose error over t >= `settle` and
      the iterated axes (m and rad), and their ratio; `rms_*` likewise.
    - `history`: one dict per iteration (`iteration`, `peak_error`, `rms_error`,
      `peak_by_axis`, `accepted`, `step`, `violations`, `wall_s`).
    - `violations`: the limits that stopped or scaled the iteration (`LimitViolation`);
      empty when none was reached.  `scale`: the factor the target was scaled by to fit
      the limits (1 when it fits).  `margins`: the largest value of each limited quantity.
    - `robust`: for `robust=True`, the facilities optimised over and their peak errors.
    """

    drive: TableCommand
    t_knots: np.ndarray
    values: np.ndarray
    t: np.ndarray
    target: np.ndarray
    pose_before: np.ndarray
    pose_after: np.ndarray
    axes: tuple[str, ...]
    settle: float
    method: str
    history: list[dict]
    best_iteration: int
    peak_before: float
    peak_after: float
    rms_before: float
    rms_after: float
    violations: list[LimitViolation]
    scale: float
    margins: dict
    limits: DriveLimits
    wall_s: float
    settings: dict
    robust: dict | None = None

    @property
    def improvement(self) -> float:
        return self.peak_before / self.peak_after if self.peak_after > 0 else float("inf")

    @property
    def feasible(self) -> bool:
        """True when no limit was reached (the drive is then the unconstrained best)."""
        return not self.violations

    def message(self) -> str:
        """One line: the improvement, or the limit (leg, time) that stopped the iteration."""
        head = (f"peak pose error {self.peak_before:.3e} -> {self.peak_after:.3e} "
                f"({self.improvement:.1f}x, iteration {self.best_iteration})")  # fmt: skip
        if self.feasible:
            return head
        first = self.violations[0].message()
        extra = f"; target scaled by {self.scale:.3g} to fit" if self.scale < 1 else ""
        return f"{first}; best feasible drive: {head}{extra}"

    def report(self) -> dict:
        """The JSON report (plain Python values)."""
        return {
            "method": self.method,
            "axes": list(self.axes),
            "settle_s": self.settle,
            "peak_error_before": self.peak_before,
            "peak_error_after": self.peak_after,
            "rms_error_before": self.rms_before,
            "rms_error_after": self.rms_after,
            "improvement": self.improvement,
            "peak_by_axis_before": peak_by_axis(self.target - self.pose_before, self.t,
                                                self.settle),
            "peak_by_axis_after": peak_by_axis(self.target - self.pose_after, self.t,
                                               self.settle),
            "best_iteration": self.best_iteration,
            "iterations": self.history,
            "feasible": self.feasible,
            "violations": [v.to_dict() for v in self.violations],
            "target_scale": self.scale,
            "message": self.message(),
            "margins": self.margins,
            "limits": dataclasses.asdict(self.limits),
            "knots": int(self.t_knots.size),
            "knot_spacing_s": float(self.t_knots[1] - self.t_knots[0]),
            "wall_s": self.wall_s,
            "settings": self.settings,
            "robust": self.robust,
        }

    def save(self, path) -> None:
        """Write the drive as a command file: `path` with suffix `.toml` and its pose
        table beside it with suffix `.csv` (each written atomically)."""
        from pathlib import Path

        from ..io import save_command

        save_command(self.drive, Path(path).with_suffix(".toml"))


# --- the iteration -------------------------------------------------------------------------


def _axes_indices(axes) -> tuple[int, ...]:
    if axes is None:
        return tuple(range(6))
    names = [axes] if isinstance(axes, str) else list(axes)
    if not names:
        raise InputError(argument="axes", value=axes, what="must name at least one of " + ", ".join(POSE_NAMES))
    out = []
    for a in names:
        if a not in POSE_NAMES:
            raise InputError(argument="axes", value=a, what=f"unknown axis; use {', '.join(POSE_NAMES)}")
        out.append(POSE_NAMES.index(a))
    return tuple(sorted(set(out)))


def _to_knots(e: np.ndarray, t: np.ndarray, tk: np.ndarray) -> np.ndarray:
    e = np.where(np.isfinite(e), e, 0.0)
    return np.stack([np.interp(tk, t, e[:, j]) for j in range(6)], axis=1)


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
      acceleration); default `DriveLimits()`.
    - `mu`, `f_pass`, `f_stop`, `gain`: the FRF inverse's regularisation, its taper (Hz)
      and the relaxation of the update.  `gn_windows`: time windows of the Gauss-Newton
      subspace (default one per 2 s).
    - `robust`: optimise over the facilities of `perturbed_facilities(params, robust_keys,
      robust_rel)` at once (`vmap`): the FRF update uses the mean error of the batch and
      the best iterate is the one with the smallest worst-facility peak error (FRF only).
    - `rtol`, `max_steps`: the simulations' tolerance and step budget.
    - `tol`: stop when the peak error is at most `tol`.
    - `progress`: called with each iteration's record.

    **Returns:** a `DriveResult`.  Raises `InputError` naming the argument for bad options.
    """
    t_start = time.perf_counter()
    limits = DriveLimits() if limits is None else limits
    if method not in METHODS:
        raise InputError(argument="method", value=method, what=f"use one of {', '.join(METHODS)}")
    if robust and method != "frf":
        raise InputError(argument="robust", value=robust, what="needs method 'frf'")
    if int(iterations) != iterations or iterations < 0:
        raise InputError(argument="iterations", value=iterations, what="must be a non-negative integer")
    ax = _axes_indices(axes)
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
    tf = sample_times(0.0, t1, rate)
    r_k = sample_command(target, tk)
    r_f = sample_command(target, tf)
    w_k = error_weights(tk, settle)[:, None]
    batch = perturbed_facilities(params, robust_keys, robust_rel)[0] if robust else None

    def evaluate(values):
        cmd = table_command(tk, values, external)
        sol = simulate(params, cmd, t1, rate=rate, rtol=rtol, max_steps=max_steps, throw=False)
        pose = np.asarray(sol.pose)
        viol = check_response(params, sol, limits)
        viol += check_kinematics(params, cmd, tf, limits, "drive")
        viol = [v for v in viol if v.limit != "command acceleration" or v.where == "drive"]
        # errors against the reference (the target, scaled when the limits need it): on
        # the facility, then on each member of the robust batch
        ref_f = np.where(iterated, _scaled(r_f[0], r_f, scale), r_f)
        errs = [ref_f - pose]
        if batch is not None:
            pb, status, _ = batch_response(batch, cmd, t1, rate, rtol, max_steps)
            errs += list(ref_f[None] - pb)
        peaks = [peak_error(e, tf, settle, ax) for e in errs]
        return {"cmd": cmd, "sol": sol, "pose": pose, "viol": viol, "errors": errs,
                "peak": max(peaks), "peak_target": peak_error(r_f - pose, tf, settle, ax),
                "peak_batch": max(peaks[1:]) if batch is not None else None,
                "peak_reference": peaks[0] if scale < 1 else None,
                "rms": float(np.sqrt(np.mean([rms_error(e, tf, settle, ax)**2 for e in errs])))}  # fmt: skip

    # the target itself, scaled to what the limits allow kinematically
    iterated = np.isin(np.arange(6), ax)[None, :]
    scale, violations = _fit_kinematics(params, tk, tf, r_k, external, limits)
    ref = _scaled(r_k[0], r_k, scale)
    d = np.where(iterated, ref, r_k)
    cur = evaluate(d)
    for _ in range(8):  # the plain command must be feasible: scale further if it is not
        if not cur["viol"]:
            break
        violations = violations or list(cur["viol"])
        scale *= 0.8
        ref = _scaled(r_k[0], r_k, scale)
        d = np.where(iterated, ref, r_k)
        cur = evaluate(d)
    plain = cur
    history = [_record(0, method, cur, tf, settle, True, 0.0, t_start)]
    if progress is not None:
        progress(history[-1])

    # the linear model and its regularised inverse
    f = frequencies(tk.size, tk[1] - tk[0])
    G = closed_loop_frf(params, table_command(tk, d, external), f)
    K = frf_inverse(G, f, tk.size, ax, mu=mu, f_pass=f_pass, f_stop=f_stop)

    def frf_step(state):
        # the mean error against the reference over the facilities (one without `robust`)
        e = np.mean([_to_knots(err, tf, tk) for err in state["errors"]], axis=0)
        return gain * np.asarray(K(jnp.asarray(w_k * e)))

    best = (cur["peak"], 0, d, cur) if not cur["viol"] else (np.inf, -1, d, cur)
    spline = SplineMap.build(tk) if method == "gauss-newton" else None
    bumps = windows(tk, gn_windows or max(1, int(np.ceil(t1 / 2.0)))) if spline else None
    prev_step, lam = None, 1e-3
    for k in range(1, int(iterations) + 1):
        if cur["peak"] <= tol:
            break
        corr = frf_step(cur)
        if method == "frf" or k == 1:
            steps = [corr, 0.5 * corr, 0.25 * corr]
        else:
            D = directions(corr, ax, bumps, prev_step)
            y_k, dy = response_and_jacobian(params, spline, external, d, D, t1,
                                            (tk.size - 1) / t1, rtol, max_steps)  # fmt: skip
            e_k = w_k * (ref - y_k)
            M = (w_k[None] * dy)[:, :, list(ax)].reshape(D.shape[0], -1).T
            steps = []
            for lam_try in (lam, lam * 10, lam * 100):
                c = lm_coefficients(M, e_k[:, list(ax)].ravel(), lam_try)
                steps.append(np.tensordot(c, D, axes=1))
        accepted, step = False, None
        for i, s in enumerate(steps):
            trial = evaluate(d + s)
            worse = method == "gauss-newton" and k > 1 and trial["rms"] >= cur["rms"]
            if not trial["viol"] and not worse:
                accepted, step = True, s
                if method == "gauss-newton" and k > 1:
                    lam = max(lam * 10**i / 3.0, 1e-8)
                break
            if trial["viol"] and not violations:
                violations = list(trial["viol"])
        if accepted:
            d, cur, prev_step = d + step, trial, step
            if cur["peak"] < best[0]:
                best = (cur["peak"], k, d, cur)
        rel = float(np.max(np.abs(step))) if accepted else 0.0
        history.append(_record(k, method, trial if not accepted else cur, tf, settle,
                               accepted, rel, t_start))  # fmt: skip
        if progress is not None:
            progress(history[-1])
        if not accepted:
            lam *= 1000.0
            if method == "frf" or trial["viol"]:
                break
    peak_best, k_best, d_best, s_best = best
    if k_best < 0:  # nothing feasible: report the plain command as it is
        k_best, d_best, s_best = 0, d, plain
    robust_info = None
    if batch is not None:
        robust_info = {
            "keys": list(robust_keys), "rel": robust_rel,
            "facilities": int(len(s_best["errors"]) - 1),
            "peak_error_before": [peak_error(e, tf, settle, ax) for e in plain["errors"][1:]],
            "peak_error_after": [peak_error(e, tf, settle, ax) for e in s_best["errors"][1:]],
            "worst_before": plain["peak_batch"], "worst_after": s_best["peak_batch"],
        }  # fmt: skip
    e_before = r_f - plain["pose"]
    e_after = r_f - s_best["pose"]
    return DriveResult(
        drive=s_best["cmd"], t_knots=tk, values=d_best, t=tf, target=r_f,
        pose_before=plain["pose"], pose_after=s_best["pose"],
        axes=tuple(POSE_NAMES[j] for j in ax), settle=float(settle), method=method,
        history=history, best_iteration=int(k_best),
        peak_before=peak_error(e_before, tf, settle, ax),
        peak_after=peak_error(e_after, tf, settle, ax),
        rms_before=rms_error(e_before, tf, settle, ax),
        rms_after=rms_error(e_after, tf, settle, ax),
        violations=violations, scale=float(scale),
        margins=margins(params, s_best["sol"], s_best["cmd"], tf), limits=limits,
        wall_s=time.perf_counter() - t_start,
        settings={"knot_spacing": knot_spacing, "rate": rate, "mu": mu, "f_pass": f_pass,
                  "f_stop": f_stop, "gain": gain, "rtol": rtol, "iterations": int(iterations),
                  "robust": bool(robust), "t1": t1},
        robust=robust_info,
    )  # fmt: skip


def _record(k, method, state, tf, settle, accepted, step, t_start) -> dict:
    e = state["errors"][0]
    out = {
        "iteration": k,
        "method": "plain" if k == 0 else ("frf" if method == "frf" or k == 1 else method),
        "peak_error": state["peak_target"],
        "rms_error": state["rms"],
        "peak_by_axis": peak_by_axis(e, tf, settle),
        "accepted": bool(accepted),
        "step": step,
        "violations": [v.message() for v in state["viol"]],
        "wall_s": time.perf_counter() - t_start,
    }
    if state["peak_batch"] is not None:
        out["peak_error_batch"] = state["peak_batch"]
    if state["peak_reference"] is not None:
        out["peak_error_reference"] = state["peak_reference"]
    return out

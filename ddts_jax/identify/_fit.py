"""`identify`: fit parameters to logs by Levenberg-Marquardt (optimistix) or Adam (optax).

Levenberg-Marquardt is `optimistix.LevenbergMarquardt` on the residual vector, stepped from
Python (its `init` / `step` / `terminate`, the step jitted once) so that each iteration can be
reported and the budget `max_iter` enforced.  Each step evaluates the residual and the
simulations' `Status` at the solver's trial point (one solve, no derivative), asks the
solver whether it accepts the trial (its trust region judges by the loss there alone), and
only for an accepted trial evaluates the Jacobian (one forward-mode solve with one tangent
per fitted key, or the fixed-step loop's), which is the expensive part: a rejected trial
costs one plain solve.  It hands the linear model r + J (y - y0) to optimistix: a trial
whose simulation failed is rejected (and counted in the report), a start that fails raises
`FitError`.  It stops when the Gauss-Newton step promises no further decrease of the loss
(`_run_lm`).  Several starts run together under `vmap` (a batch of solves); the start with
the smallest loss wins.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from .._errors import InputError, ParameterError
from ..model._commands import AbstractCommand
from ..model._params import Params, set_value, validate_params
from ..solving._options import SolverOptions
from ..solving._status import Status
from ._fixed_jacobian import JACOBIANS, FixedStepEvaluate, accurate_jacobian, jacobian_step
from ._logs import Log
from ._loss import (
    build_problem,
    dvalue_dtheta,
    from_theta,
    initial_values,
    residuals_and_jacobian,
    residuals_jacobian_status,
    residuals_status,
    to_theta,
    values_text,
)
from ._report import rms_by_group as _rms
from ._uncertainty import (
    correlation,
    gauss_newton_covariance,
    identifiability_warnings,
    t_quantile,
)

OPTIMIZERS = ("lm", "adam")
_TAGS: frozenset = frozenset()
_OPTIONS = {"jac": "fwd"}
#: Levenberg-Marquardt has converged when the full Gauss-Newton step at an accepted point
#: would move the parameters by less than this many standard errors (`_run_lm`)
STEP_TOL_SE = 0.05
#: a stall (no decrease for `patience` iterations) counts as converged only when the last
#: accepted point's Gauss-Newton step is shorter than this many standard errors
STALL_TOL_SE = 1.0


@dataclasses.dataclass
class IdentifyResult:
    """Outcome of `identify` (host-side NumPy values).

    Per fitted key (in `keys` order): `initial`, `estimate`, `std_error`, `ci95_low`,
    `ci95_high`; `correlation` (p, p); `rms_before` / `rms_after`: RMS residual per channel
    group in its unit (m, m/s, Pa; the pose as `pose_position` in m and `pose_angle` in rad); `iterations`, `converged`,
    `loss_history` (0.5 sum r^2 after each iteration), `wall_s`, `warnings`; `params` the
    complete fitted parameter set; `theta`, `jacobian`, `residual` at the optimum;
    `stopped`: why the optimiser stopped; `rejected_steps`: trial steps rejected in total,
    because their simulation failed (`failures`: iteration, log, status, time of the first
    20) and because the loss did not decrease enough; `jacobian_method`: how Levenberg-Marquardt
    formed its Jacobians (`identify`'s argument; "adaptive" where the fixed step failed at the
    start), `jacobian_fallback`: the iteration where the fixed-step Jacobian failed and
    the accurate one took over (empty: none).
    """

    keys: tuple[str, ...]
    initial: np.ndarray
    estimate: np.ndarray
    std_error: np.ndarray
    ci95_low: np.ndarray
    ci95_high: np.ndarray
    correlation: np.ndarray
    covariance: np.ndarray
    condition_number: float
    s2: float
    rms_before: dict[str, float]
    rms_after: dict[str, float]
    iterations: int
    converged: bool
    loss_history: list[float]
    wall_s: float
    warnings: list[str]
    params: Params
    theta: np.ndarray
    theta0: np.ndarray
    jacobian: np.ndarray
    residual: np.ndarray
    optimizer: str
    info: dict
    stopped: str = ""
    rejected_steps: dict = dataclasses.field(default_factory=dict)
    jacobian_method: str = "adaptive"
    jacobian_fallback: list = dataclasses.field(default_factory=list)

    def report(self) -> dict:
        """The JSON report (plain Python values)."""
        return {
            "optimizer": self.optimizer,
            "parameters": {
                k: {"initial": float(self.initial[i]), "estimate": float(self.estimate[i]),
                    "std_error": float(self.std_error[i]), "ci95_low": float(self.ci95_low[i]),
                    "ci95_high": float(self.ci95_high[i])}
                for i, k in enumerate(self.keys)
            },  # fmt: skip
            "correlation": {"keys": list(self.keys), "matrix": self.correlation.tolist()},
            "condition_number": self.condition_number,
            "residual_variance_factor": self.s2,
            "rms_residual": {g: {"before": self.rms_before[g], "after": self.rms_after[g]}
                             for g in self.rms_after},  # fmt: skip
            "iterations": self.iterations,
            "converged": self.converged,
            "stopped": self.stopped,
            "rejected_steps": self.rejected_steps,
            "loss_history": self.loss_history,
            "wall_s": self.wall_s,
            "warnings": self.warnings,
            "logs": self.info["logs"],
        }


# --- Levenberg-Marquardt ---------------------------------------------------------------------


def _linearised(y, args):
    """The residual's Gauss-Newton model at the point `y0` the solver evaluates,
    r(y0) + J(y0) (y - y0): the step below computes r, J (and the simulations' status) there
    in one forward-mode solve and hands them to optimistix through this function, which the
    solver only evaluates (and linearises) at y0."""
    r, J, y0 = args
    return r + J @ (y - y0), None


def _lm_solver(rtol: float, atol: float) -> optx.LevenbergMarquardt:
    return optx.LevenbergMarquardt(rtol=rtol, atol=atol)


@eqx.filter_jit
def _lm_init(solver, ys, problem, n_res: int):
    f_struct = jax.ShapeDtypeStruct((n_res,), jnp.float64)
    zeros = (jnp.zeros(n_res), jnp.zeros((n_res, ys.shape[1])))

    def one(y):
        return solver.init(_linearised, y, (*zeros, y), _OPTIONS, f_struct, None, _TAGS)

    return eqx.filter_vmap(one)(ys)


def _gauss_newton_prediction(solver, y, r, J):
    """At an accepted point: the decrease of the loss 0.5 |r|^2 that the full Gauss-Newton
    step d = argmin |r + J d| promises, and whether that step is negligible by the solver's
    own test (optimistix's Cauchy criterion on y, `norm(d / (atol + rtol |y|)) < 1`)."""
    d = jnp.linalg.lstsq(J, -r)[0]
    promised = 0.5 * (jnp.sum(r**2) - jnp.sum((r + J @ d) ** 2))
    small = solver.norm(jnp.abs(d) / (solver.atol + solver.rtol * jnp.abs(y))) < 1
    return promised, small


def _trial_residual(state, r, status):
    """The residual the solver judges a trial by: a trial whose simulation failed gets a
    loss far above the current one, so that it is rejected (the first step, at the start,
    is always accepted: the caller stops there)."""
    failed = jnp.any(status != Status.OK)
    loss_now = 0.5 * jnp.sum(state.f_info.residual**2)
    high = jnp.full_like(r, jnp.sqrt((4.0 * loss_now + 2e6) / r.size))
    return jnp.where(failed & ~state.first_step, high, r), failed


@eqx.filter_jit
def _lm_trial(solver, ys, states, problem, residual):
    """Every start's trial point evaluated without a derivative: r, status, t_end there
    (`residual(theta, problem)`, `residuals_status`) and whether the solver accepts it.
    Optimistix's trust region accepts or rejects by the loss at the trial point and the
    current point's linear model alone, so the trial's Jacobian is not needed for that
    (a zero one stands in): only an accepted trial needs it (`_run_lm`)."""

    def one(y, state):
        y_eval = state.y_eval
        r, status, t_end = residual(y_eval, problem)
        r_used, _ = _trial_residual(state, r, status)
        J0 = jnp.zeros((r.size, y.size), r.dtype)
        _, state_new, _ = solver.step(_linearised, y, (r_used, J0, y_eval), _OPTIONS, state,
                                      _TAGS)  # fmt: skip
        return r, status, t_end, state_new.num_accepted_steps > state.num_accepted_steps

    return eqx.filter_vmap(one)(ys, states)


@eqx.filter_jit
def _trial_jacobians(states, problem, fixed):
    """J (starts, N, p) at every start's trial point: forward mode through the adaptive
    solve (`residuals_jacobian_status`) where `fixed` is None, else `fixed.jacobian` (a
    `FixedStepEvaluate`: through the fixed-step loop)."""

    def one(y):
        if fixed is None:
            return residuals_jacobian_status(y, problem)[1]
        return fixed.jacobian(y, problem)

    return eqx.filter_vmap(one)(states.y_eval)


@eqx.filter_jit
def _lm_step(solver, ys, states, done, r, J, status, t_end):
    """One iteration of every start, given r, status, t_end at its trial point (`_lm_trial`)
    and J there (the trial's Jacobian where it is accepted; anything where rejected)."""

    def one(y, state, finished, r, J, status, t_end):
        y_eval = state.y_eval  # the trial point optimistix evaluates in this step
        r_used, failed = _trial_residual(state, r, status)
        y_new, state_new, _ = solver.step(_linearised, y, (r_used, J, y_eval), _OPTIONS,
                                          state, _TAGS)  # fmt: skip
        term, result = solver.terminate(_linearised, y_new, (r_used, J, y_eval), _OPTIONS,
                                        state_new, _TAGS)  # fmt: skip
        accepted = state_new.num_accepted_steps > state.num_accepted_steps
        promised, small = _gauss_newton_prediction(solver, y_eval, r, J)
        promised = jnp.where(accepted, promised, jnp.inf)
        small = accepted & small
        keep = lambda a, b: jax.tree.map(  # noqa: E731
            lambda u, v: jnp.where(finished, u, v), a, b)
        y_out = jnp.where(finished, y, y_new)
        state_arrays, state_static = eqx.partition(state_new, eqx.is_array)
        old_arrays, _ = eqx.partition(state, eqx.is_array)
        state_out = eqx.combine(keep(old_arrays, state_arrays), state_static)
        res = state_out.f_info.residual
        trial = {"loss": 0.5 * jnp.sum(r**2), "accepted": accepted, "status": status,
                 "t_end": t_end, "promised": promised, "small_step": small}  # fmt: skip
        return y_out, state_out, finished | term, result, 0.5 * jnp.sum(res**2), trial

    return eqx.filter_vmap(one)(ys, states, done, r, J, status, t_end)


def _jacobian_of(state):
    return state.f_info.jac.as_matrix()  # (the linearised model's J: that of the residual)


# --- the public entry point ---------------------------------------------------------------


def identify(
    logs: Sequence[Log],
    params: Params,
    keys: Sequence[str],
    *,
    channels: Sequence[str] | None = None,
    sigma: Mapping[str, float] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    commands: Sequence[AbstractCommand | None] | None = None,
    optimizer: str = "lm",
    max_iter: int = 50,
    starts: int = 1,
    spread: float = 0.2,
    seed: int = 0,
    learning_rate: float = 0.02,
    fit_rtol: float = 1e-8,
    fit_atol: float = 1e-10,
    options: SolverOptions | None = None,
    skip: float = 0.0,
    noise_known: bool = False,
    progress: Callable[[int, float, str], None] | None = None,
    jacobian_method: str = "adaptive",
    **removed,
) -> IdentifyResult:
    """Fit `keys` of `params` so that simulations reproduce the logs.

    **Arguments:**
    - `logs`: `Log`s from `load_log` (several: fitted jointly, each with its own command).
    - `params`: the initial facility (`load_params`); unfitted keys stay as they are.
    - `keys`: dotted scalar keys to fit, e.g. `("hydraulics.beta_e", "friction.B_p")`.
    - `channels`: channel groups or columns (`"l_p"`, `"dp"`, `"pose"`, `"dp_3"`...);
      default those of `l_p`, `dp`, `pose` the logs have.
    - `sigma`: noise level per group or column (`{"l_p": 1e-5, "dp": 5e3}`); default
      estimated from each channel's second differences.
    - `bounds`: `{key: (lo, hi)}` (a logistic map keeps the value inside).
    - `commands`: per log, a command replacing the log's `cmd_*` columns.
    - `optimizer`: `"lm"` (Levenberg-Marquardt, optimistix) or `"adam"` (optax, cosine
      schedule from `learning_rate`); `max_iter` iterations at most.
    - `starts`: number of initial guesses solved together under `vmap` (the first is
      `params`, the others log-normally perturbed by `spread`, with `seed`).
    - `fit_rtol`, `fit_atol`: optimiser termination (Cauchy test on theta and the residual).
    - `options`: the `SolverOptions` of the simulations (default `SolverOptions()`:
      Tsit5, rtol 1e-6); e.g. `options=SolverOptions(rtol=1e-8)`.
    - `skip`: seconds at the start of each log left out of the loss.
    - `noise_known`: the sigmas are the true noise levels: covariance (J^T J)^-1 (the
      Cramer-Rao bound at the optimum) instead of (J^T J)^-1 RSS / (N - p).
    - `progress`: called as `progress(iteration, loss, text)` after each iteration; `text`
      gives the current parameter values by key with units (`values_text`).
    - `jacobian_method` (Levenberg-Marquardt): ``"adaptive"`` (default) the Jacobian by
      forward mode through the adaptive solve, or ``"fixed-step"`` by forward mode through
      the fixed-step loop, the residual from the adaptive solve (`_fixed_jacobian`; the
      accurate one from the iteration where a fixed-step solve fails; the covariance from
      one accurate Jacobian at the optimum): faster per iteration when warm, slower to
      compile (docs/identify.md).

    **Returns:** an `IdentifyResult`.  Raises `InputError` for bad keys, channels, bounds,
    sigmas or options.
    """
    if removed:
        raise TypeError(_removed_message(removed))
    rtol, atol = fit_rtol, fit_atol
    if optimizer not in OPTIMIZERS:
        raise InputError(argument="optimizer", value=optimizer,
                         what=f"use one of {', '.join(OPTIMIZERS)}")
    if jacobian_method not in JACOBIANS:
        raise InputError(argument="jacobian_method", value=jacobian_method,
                         what=f"use one of {', '.join(JACOBIANS)}")
    if max_iter < 1:
        raise InputError(argument="max_iter", value=max_iter, what="must be at least 1")
    if starts < 1:
        raise InputError(argument="starts", value=starts, what="must be at least 1")
    t_start = time.perf_counter()
    problem, info = build_problem(logs, params, keys, channels=channels, sigma=sigma,
                                  bounds=bounds, commands=commands, skip=skip,
                                  options=options)  # fmt: skip
    v0 = initial_values(problem)
    theta0 = np.asarray(to_theta(problem, v0))
    rng = np.random.default_rng(seed)
    thetas = [theta0] + [theta0 + rng.normal(0.0, spread, theta0.size) for _ in range(starts - 1)]
    ys = jnp.asarray(np.stack(thetas))
    n_res = sum(int(np.prod(log.data.shape)) for log in problem.logs)

    sources = [entry["source"] for entry in info["logs"]]
    if optimizer == "lm":
        theta, J, r, r0, iterations, converged, history, extra = _run_lm(
            problem, ys, n_res, max_iter, rtol, atol, progress, sources,
            jacobian_method=jacobian_method)  # fmt: skip
    else:
        from ._adam import run_adam

        theta, J, r, r0, iterations, converged, history, extra = run_adam(
            problem, ys, max_iter, learning_rate, rtol, progress, sources)  # fmt: skip

    if extra.get("jacobian_method") == "fixed-step":  # the covariance: the accurate J
        J = accurate_jacobian(problem, theta, J)
    gn = gauss_newton_covariance(J, r, noise_known=noise_known)
    dv = np.abs(np.asarray(dvalue_dtheta(problem, jnp.asarray(theta))))
    estimate = np.asarray(from_theta(problem, jnp.asarray(theta)))
    se_value = dv * gn["se"]
    tq = t_quantile(gn["dof"])
    lo_th, hi_th = theta - tq * gn["se"], theta + tq * gn["se"]
    with np.errstate(over="ignore", invalid="ignore"):
        ci_a = np.asarray(from_theta(problem, jnp.asarray(np.where(np.isfinite(lo_th), lo_th, -700.0))))
        ci_b = np.asarray(from_theta(problem, jnp.asarray(np.where(np.isfinite(hi_th), hi_th, 700.0))))
    ci_low, ci_high = np.minimum(ci_a, ci_b), np.maximum(ci_a, ci_b)
    corr = correlation(gn["cov"])
    warnings = identifiability_warnings(problem.keys, estimate, se_value, ci_low, ci_high, corr,
                                        gn["cond"])  # fmt: skip
    fitted = params
    for i, key in enumerate(problem.keys):
        fitted = set_value(fitted, key, float(estimate[i]))
    try:
        validate_params(fitted, "fitted parameters")
    except ParameterError as err:
        warnings.append(f"the fitted parameters are not physically valid: {err}")
    warnings += extra["dropped_starts"]
    if not converged:
        warnings.append(f"not converged in {iterations} iterations (raise --max-iter)")
    return IdentifyResult(
        keys=problem.keys, initial=v0, estimate=estimate, std_error=se_value, ci95_low=ci_low,
        ci95_high=ci_high, correlation=corr, covariance=gn["cov"],
        condition_number=gn["cond"], s2=gn["s2"], rms_before=_rms(problem, r0),
        rms_after=_rms(problem, r), iterations=iterations, converged=converged,
        loss_history=history, wall_s=time.perf_counter() - t_start, warnings=warnings,
        params=fitted, theta=theta, theta0=theta0, jacobian=J, residual=r,
        optimizer=optimizer, info=info, stopped=extra["stopped"],
        rejected_steps=extra["rejected_steps"],
        jacobian_method=extra.get("jacobian_method", "adaptive"),
        jacobian_fallback=extra.get("jacobian_fallback", []),
    )  # fmt: skip


_RENAMED = {
    "rtol": "fit_rtol (the optimiser's tolerance)",
    "atol": "fit_atol (the optimiser's tolerance)",
    "sim_rtol": "options=SolverOptions(rtol=...) (the solver's tolerance)",
}


def _removed_message(removed: Mapping) -> str:
    parts = [f"{k}= is now {_RENAMED[k]}" if k in _RENAMED else f"unexpected argument {k}="
             for k in removed]  # fmt: skip
    return "identify: " + "; ".join(parts)


def _run_lm(problem, ys, n_res, max_iter, rtol, atol, progress, sources, patience=4,
            jacobian_method="adaptive"):
    """Levenberg-Marquardt from Python, one jitted step per iteration (all starts at once).

    Stops a start when (a) optimistix's Cauchy test fires on an accepted step; (b) at an
    accepted point the full Gauss-Newton step d = argmin |r + J d| is negligible: it
    promises a loss decrease 0.5 d^T J^T J d of at most max(rtol * loss + atol,
    0.5 STEP_TOL_SE^2 s^2) (it would move theta by less than STEP_TOL_SE standard errors,
    s^2 = 2 loss / (N - p)), or is below optimistix's own tolerance on y,
    `norm(|d| / (atol + rtol |y|)) < 1`: the loss and the parameters stop changing, which
    saves the steps an LM solver otherwise takes, and rejects, at the solver's noise floor
    while its trust region shrinks; or (c) `patience` iterations pass without a relative
    decrease above rtol (a stall: converged where the last accepted point's Gauss-Newton
    step is within STALL_TOL_SE standard errors, at the solver's noise floor; otherwise
    stuck, not converged).  A trial whose simulation failed is
    rejected and recorded; a start that fails raises `FitError` (every start failed) or is
    dropped with a warning."""
    from ._failures import FitError, failure_detail, first_failure

    solver = _lm_solver(rtol, atol)
    states = _lm_init(solver, ys, problem, n_res)
    fixed = FixedStepEvaluate(jacobian_step()) if jacobian_method == "fixed-step" else None
    fallback: list[int] = []  # iterations whose fixed-step Jacobian failed
    n_eff = sum(int(np.sum(np.asarray(log.weight) > 0)) for log in problem.logs)
    n_starts = ys.shape[0]
    done = np.zeros(n_starts, dtype=bool)
    failed = np.zeros(n_starts, dtype=bool)  # starts whose first simulation failed
    why = [""] * n_starts  # how each start stopped
    losses: list[np.ndarray] = []  # loss of every start after each iteration
    history: list[float] = []
    rejected = [{"total": 0, "failed_simulation": 0, "no_decrease": 0, "failures": []}
                for _ in range(n_starts)]  # fmt: skip
    dropped: list[str] = []
    r0 = None
    last_promised = np.full(n_starts, np.inf)  # at the last accepted point, in units of s^2
    it = 0
    n_jacobians = 0
    for it in range(1, max_iter + 1):
        was_done = done.copy()
        # the trial points without a derivative first; the Jacobian only where accepted
        r, status, t_end, accept = _lm_trial(solver, ys, states, problem, residuals_status)
        need = np.asarray(accept) & ~was_done
        if need.any():
            J = _trial_jacobians(states, problem, fixed)
            n_jacobians += 1
            sim_failed = np.any(np.asarray(status) != Status.OK, axis=1)
            ok = np.all(np.isfinite(np.asarray(J)), axis=(1, 2)) | ~need | sim_failed
            if fixed is not None and not np.all(ok):
                fixed = None  # the fixed step failed: accurately, and so on to the end
                fallback.append(it)
                J = _trial_jacobians(states, problem, fixed)
        else:  # every trial rejected: the solver keeps its current linear model
            J = jnp.zeros((ys.shape[0], n_res, ys.shape[1]), jnp.float64)
        out = _lm_step(solver, ys, states, jnp.asarray(done), r, J, status, t_end)
        ys, states, term, _, loss, trial = out
        trial = jax.tree.map(np.asarray, trial)
        loss = np.where(np.isfinite(np.asarray(loss)) & ~failed, np.asarray(loss), np.inf)
        if it == 1:
            # the first step evaluates every start; a start that fails cannot be improved
            fails = [first_failure(trial["status"][i], trial["t_end"][i]) for i in range(n_starts)]
            if all(f is not None for f in fails):
                k, code, t = fails[0]
                raise FitError(sources[k], code, t, failure_detail(problem, ys[0], k))
            for i, f in enumerate(fails):
                if f is not None:
                    k, code, t = f
                    done[i], failed[i], loss[i], why[i] = True, True, np.inf, "failed"
                    dropped.append(f"start {i + 1} dropped: its simulation of {sources[k]} "
                                   f"failed ({Status(code).message} at t = {t:.6g} s)")
            # the first step evaluates at y0 (the rms "before": the given start, or the
            # first start that did not fail)
            r0 = np.asarray(states.f_info.residual[int(np.argmin(failed))])
        else:
            for i in np.flatnonzero(~was_done & ~trial["accepted"]):
                rec = rejected[i]
                rec["total"] += 1
                f = first_failure(trial["status"][i], trial["t_end"][i])
                if f is None:
                    rec["no_decrease"] += 1
                else:
                    rec["failed_simulation"] += 1
                    if len(rec["failures"]) < 20:
                        rec["failures"].append({"iteration": it, "log": sources[f[0]],
                                                "status": Status(f[1]).message, "t": f[2]})
        losses.append(loss)
        # the Gauss-Newton step would move theta by at most STEP_TOL_SE standard errors:
        # 0.5 d^T J^T J d = promised, se^2 = s^2 diag((J^T J)^-1), s^2 = 2 loss / (N - p)
        s2 = 2.0 * loss / max(n_eff - ys.shape[1], 1)
        promised_ok = trial["promised"] <= np.maximum(rtol * np.abs(loss) + atol,
                                                      0.5 * STEP_TOL_SE**2 * s2)  # fmt: skip
        gn = ~was_done & ~done & (promised_ok | trial["small_step"])
        cauchy = ~was_done & ~done & np.asarray(term)
        stalled = np.zeros(n_starts, dtype=bool)
        if len(losses) > patience:
            before = losses[-1 - patience]
            stalled = ~was_done & ~done & (before - loss <= rtol * np.abs(loss) + 1e-300)
        accepted_now = ~was_done & trial["accepted"]
        last_promised = np.where(accepted_now, trial["promised"] / np.maximum(s2, 1e-300),
                                 last_promised)  # fmt: skip
        for i in range(n_starts):
            if cauchy[i]:
                why[i] = "cauchy"
            elif gn[i]:
                why[i] = "gauss-newton"
            elif stalled[i]:
                # a stall is convergence only where the last accepted point's Gauss-Newton
                # step is within STALL_TOL_SE standard errors (the solver's noise floor);
                # elsewhere the start is stuck (a plateau, a poor start)
                ok = last_promised[i] <= 0.5 * STALL_TOL_SE**2
                why[i] = "stall" if ok else "stuck"
        done = done | cauchy | gn | stalled
        best = int(np.argmin(loss))
        history.append(float(loss[best]))
        if progress is not None:
            text = values_text(problem, ys[best])
            if n_starts > 1:
                text += f", {int(np.sum(done))}/{n_starts} starts converged"
            progress(it, float(loss[best]), text)
        if bool(np.all(done)):
            break
    best = int(np.argmin(losses[-1]))
    state = jax.tree.map(lambda a: a[best] if eqx.is_array(a) else a, states)
    J = np.asarray(_jacobian_of(state))
    r = np.asarray(state.f_info.residual)
    converged = bool(done[best]) and why[best] not in ("failed", "stuck")
    stop = {"cauchy": "the accepted step and the residual change below fit_rtol/fit_atol "
                      "(optimistix's Cauchy test)",
            "gauss-newton": f"the Gauss-Newton step is negligible (under {STEP_TOL_SE:g} "
                            "standard errors, or below fit_rtol/fit_atol)",
            "stall": f"no relative loss decrease above fit_rtol in {patience} iterations, "
                     f"the Gauss-Newton step within {STALL_TOL_SE:g} standard error",
            "stuck": f"no relative loss decrease above fit_rtol in {patience} iterations "
                     f"although the Gauss-Newton step is longer than {STALL_TOL_SE:g} "
                     "standard error (a plateau or a poor start: not converged)",
            "": f"iteration budget ({max_iter}) spent"}.get(why[best], why[best])  # fmt: skip
    extra = {"stopped": stop, "rejected_steps": rejected[best], "dropped_starts": dropped,
             "jacobian_evaluations": n_jacobians,
             "jacobian_method": "adaptive" if fallback[:1] == [1] else jacobian_method,
             "jacobian_fallback": fallback[:1]}
    return np.asarray(ys[best]), J, r, r0, it, converged, history, extra


_rj = eqx.filter_jit(residuals_and_jacobian)

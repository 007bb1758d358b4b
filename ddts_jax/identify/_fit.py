"""`identify`: fit parameters to logs by Levenberg-Marquardt (optimistix) or Adam (optax).

Levenberg-Marquardt is `optimistix.LevenbergMarquardt` on the residual vector, stepped from
Python (its `init` / `step` / `terminate`, the step jitted once) so that each iteration can be
reported and the budget `max_iter` enforced.  The Jacobian comes from the residual's custom
JVP: one forward-mode solve with one tangent per fitted key.  Several starts run together
under `vmap` (a batch of solves); the start with the smallest loss wins.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from .._commands import AbstractCommand
from .._errors import InputError, ParameterError
from .._options import SolverOptions
from .._params import Params, set_value, validate_params
from ._logs import Log, column_group
from ._loss import (
    Problem,
    build_problem,
    dvalue_dtheta,
    from_theta,
    initial_values,
    residuals,
    residuals_and_jacobian,
    residuals_plain,
    to_theta,
)
from ._uncertainty import (
    correlation,
    gauss_newton_covariance,
    identifiability_warnings,
    t_quantile,
)

OPTIMIZERS = ("lm", "adam")
_TAGS: frozenset = frozenset()
_OPTIONS = {"jac": "fwd"}


@dataclasses.dataclass
class IdentifyResult:
    """Outcome of `identify` (host-side NumPy values).

    Per fitted key (in `keys` order): `initial`, `estimate`, `std_error`, `ci95_low`,
    `ci95_high`; `correlation` (p, p); `rms_before` / `rms_after`: RMS residual per channel
    group in its unit (m, Pa, rad/m mixed for pose); `iterations`, `converged`,
    `loss_history` (0.5 sum r^2 after each iteration), `wall_s`, `warnings`; `params` the
    complete fitted parameter set; `theta`, `jacobian`, `residual` at the optimum.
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
            "loss_history": self.loss_history,
            "wall_s": self.wall_s,
            "warnings": self.warnings,
            "logs": self.info["logs"],
        }


# --- Levenberg-Marquardt ---------------------------------------------------------------------


def _fn(y, problem):
    return residuals(y, problem), None


def _lm_solver(rtol: float, atol: float) -> optx.LevenbergMarquardt:
    return optx.LevenbergMarquardt(rtol=rtol, atol=atol)


@eqx.filter_jit
def _lm_init(solver, ys, problem, n_res: int):
    f_struct = jax.ShapeDtypeStruct((n_res,), jnp.float64)

    def one(y):
        return solver.init(_fn, y, problem, _OPTIONS, f_struct, None, _TAGS)

    return eqx.filter_vmap(one)(ys)


@eqx.filter_jit
def _lm_step(solver, ys, states, done, problem):
    def one(y, state, finished):
        y_new, state_new, _ = solver.step(_fn, y, problem, _OPTIONS, state, _TAGS)
        term, result = solver.terminate(_fn, y_new, problem, _OPTIONS, state_new, _TAGS)
        keep = lambda a, b: jax.tree.map(  # noqa: E731
            lambda u, v: jnp.where(finished, u, v), a, b)
        y_out = jnp.where(finished, y, y_new)
        state_arrays, state_static = eqx.partition(state_new, eqx.is_array)
        old_arrays, _ = eqx.partition(state, eqx.is_array)
        state_out = eqx.combine(keep(old_arrays, state_arrays), state_static)
        res = state_out.f_info.residual
        return y_out, state_out, finished | term, result, 0.5 * jnp.sum(res**2)

    return eqx.filter_vmap(one)(ys, states, done)


def _jacobian_of(state):
    return state.f_info.jac.as_matrix()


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

    **Returns:** an `IdentifyResult`.  Raises `InputError` for bad keys, channels, bounds,
    sigmas or options.
    """
    if removed:
        raise TypeError(_removed_message(removed))
    rtol, atol = fit_rtol, fit_atol
    if optimizer not in OPTIMIZERS:
        raise InputError(argument="optimizer", value=optimizer,
                         what=f"use one of {', '.join(OPTIMIZERS)}")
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

    if optimizer == "lm":
        theta, J, r, r0, iterations, converged, history = _run_lm(
            problem, ys, n_res, max_iter, rtol, atol, progress)  # fmt: skip
    else:
        theta, J, r, r0, iterations, converged, history = _run_adam(
            problem, ys, max_iter, learning_rate, rtol, progress)  # fmt: skip

    # uncertainty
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
    if not converged:
        warnings.append(f"not converged in {iterations} iterations (raise --max-iter)")
    return IdentifyResult(
        keys=problem.keys, initial=v0, estimate=estimate, std_error=se_value, ci95_low=ci_low,
        ci95_high=ci_high, correlation=corr, covariance=gn["cov"],
        condition_number=gn["cond"], s2=gn["s2"], rms_before=_rms(problem, r0),
        rms_after=_rms(problem, r), iterations=iterations, converged=converged,
        loss_history=history, wall_s=time.perf_counter() - t_start, warnings=warnings,
        params=fitted, theta=theta, theta0=theta0, jacobian=J, residual=r,
        optimizer=optimizer, info=info,
    )  # fmt: skip


def values_text(problem: Problem, theta) -> str:
    """The parameter values at `theta`, by key with units, for progress lines:
    `hydraulics.beta_e = 7.00123e+08 Pa, friction.B_p = 2000.00 N s/m` (6 significant
    digits; the optimiser's log-space theta is not shown)."""
    from .._units import format_value, param_unit

    values = np.asarray(from_theta(problem, jnp.asarray(theta)))
    return ", ".join(f"{k} = {format_value(v, param_unit(k), 6)}"
                     for k, v in zip(problem.keys, values))  # fmt: skip


_RENAMED = {
    "rtol": "fit_rtol (the optimiser's tolerance)",
    "atol": "fit_atol (the optimiser's tolerance)",
    "sim_rtol": "options=SolverOptions(rtol=...) (the solver's tolerance)",
}


def _removed_message(removed: Mapping) -> str:
    parts = [f"{k}= is now {_RENAMED[k]}" if k in _RENAMED else f"unexpected argument {k}="
             for k in removed]  # fmt: skip
    return "identify: " + "; ".join(parts)


def _run_lm(problem, ys, n_res, max_iter, rtol, atol, progress, patience=4):
    solver = _lm_solver(rtol, atol)
    states = _lm_init(solver, ys, problem, n_res)
    n_starts = ys.shape[0]
    done = np.zeros(n_starts, dtype=bool)
    losses: list[np.ndarray] = []  # loss of every start after each iteration
    history: list[float] = []
    r0 = None
    it = 0
    for it in range(1, max_iter + 1):
        ys, states, term, _, loss = _lm_step(solver, ys, states, jnp.asarray(done), problem)
        loss = np.where(np.isfinite(np.asarray(loss)), np.asarray(loss), np.inf)
        losses.append(loss)
        if it == 1:
            r0 = np.asarray(states.f_info.residual[0])  # the first step evaluates at y0
        # optimistix's Cauchy test, or a stall: `patience` iterations without a relative
        # decrease of the loss above rtol (at the noise floor of the solve every trial step
        # is rejected and the trust region only shrinks)
        stalled = np.zeros(n_starts, dtype=bool)
        if len(losses) > patience:
            before = losses[-1 - patience]
            stalled = before - loss <= rtol * np.abs(loss) + 1e-300
        done = done | np.asarray(term) | stalled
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
    return np.asarray(ys[best]), J, r, r0, it, bool(done[best]), history


_rj = eqx.filter_jit(residuals_and_jacobian)


@eqx.filter_jit
def _loss_grad_rev(theta, problem):
    def loss(th):
        r = residuals_plain(th, problem)
        return 0.5 * jnp.sum(r**2)

    return jax.value_and_grad(loss)(theta)


def _run_adam(problem, ys, max_iter, learning_rate, rtol, progress):
    # Forward mode for a few parameters (one batched solve per gradient), reverse mode
    # (checkpointed adjoint) for many.
    p = ys.shape[1]
    schedule = optax.cosine_decay_schedule(learning_rate, max_iter, alpha=0.01)
    opt = optax.adam(schedule)
    history: list[float] = []
    best_theta, best_loss, r0 = None, np.inf, None
    converged = False
    thetas = [ys[i] for i in range(ys.shape[0])]
    # several starts run one after another (adam is the fallback for many parameters,
    # where a batch of forward-mode solves would be too large)
    it = 0
    for k, theta in enumerate(thetas):
        state = opt.init(theta)
        prev = None
        for it in range(1, max_iter + 1):
            if p <= 16:
                r, J = _rj(theta, problem)
                loss, g = 0.5 * jnp.sum(r**2), J.T @ r
            else:
                loss, g = _loss_grad_rev(theta, problem)
            loss_f = float(loss)
            if k == 0 and it == 1:
                r0 = np.asarray(r) if p <= 16 else np.asarray(residuals_plain(theta, problem))
            if loss_f < best_loss:
                best_loss, best_theta = loss_f, theta
            history.append(min(best_loss, loss_f))
            if progress is not None:
                progress(it, loss_f, f"start {k + 1}, {values_text(problem, theta)}")
            updates, state = opt.update(g, state)
            theta = optax.apply_updates(theta, updates)
            if prev is not None and abs(prev - loss_f) <= rtol * max(loss_f, 1e-300):
                converged = True
                break
            prev = loss_f
    r, J = _rj(best_theta, problem)
    return (np.asarray(best_theta), np.asarray(J), np.asarray(r), r0, it, converged, history)


def _rms(problem: Problem, r: np.ndarray | None) -> dict[str, float]:
    """RMS residual per channel group in physical units (masked samples left out)."""
    if r is None:
        return {}
    r = np.asarray(r)
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    offset = 0
    for log in problem.logs:
        w = np.asarray(log.weight)
        n = w.shape[0]
        for j, col in enumerate(log.columns):
            rj = r[offset:offset + n]
            offset += n
            ok = w[:, j] > 0
            if not np.any(ok):
                continue
            phys = rj[ok] / w[ok, j]
            g = column_group(col)
            sums[g] = sums.get(g, 0.0) + float(np.sum(phys**2))
            counts[g] = counts.get(g, 0) + int(ok.sum())
    return {g: float(np.sqrt(sums[g] / counts[g])) for g in sums}

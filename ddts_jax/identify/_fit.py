"""`identify`: fit parameters to logs by Levenberg-Marquardt (optimistix, `_lm.py`) or Adam
(optax, `_adam.py`), with the Gauss-Newton covariance, standard errors and report.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._errors import InputError, ParameterError
from ..model._commands import AbstractCommand
from ..model._params import Params, set_value, validate_params
from ..solving._options import SolverOptions
from ._fixed_jacobian import JACOBIANS, accurate_jacobian
from ._lm import STALL_TOL_SE as STALL_TOL_SE
from ._lm import STEP_TOL_SE as STEP_TOL_SE
from ._lm import _run_lm
from ._logs import Log
from ._loss import (
    build_problem,
    dvalue_dtheta,
    from_theta,
    initial_values,
    residuals_and_jacobian,
    to_theta,
)
from ._report import rms_by_group as _rms
from ._uncertainty import (
    correlation,
    gauss_newton_covariance,
    identifiability_warnings,
    t_quantile,
)

OPTIMIZERS = ("lm", "adam")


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


_rj = eqx.filter_jit(residuals_and_jacobian)

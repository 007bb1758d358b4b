"""Levenberg-Marquardt for `identify`: optimistix's solver stepped from Python.

`optimistix.LevenbergMarquardt` on the residual vector, stepped from Python (its `init` /
`step` / `terminate`) so that each iteration can be reported and the budget `max_iter`
enforced.  Each iteration evaluates the residual and the simulations' `Status` at the
solver's trial point (one solve, no derivative: `_trial_residuals`), asks the solver whether
it accepts the trial (its trust region judges by the loss there and the current point's
linear model alone: `_lm_accepts`), and only for an accepted trial evaluates the Jacobian
(one forward-mode solve with one tangent per fitted key, or the fixed-step loop's:
`_trial_jacobians`), the expensive part; so a rejected trial costs one plain solve.  It
hands the linear model r + J (y - y0) to optimistix (`_lm_step`): a trial whose simulation
failed is rejected (and counted in the report), a start that fails raises `FitError`.  It
stops when the Gauss-Newton step promises no further decrease of the loss (`_run_lm`).
Several starts run together under `vmap` (a batch of solves).  The two programs with the
solves are exported to disk while the compilation cache is on (`runtime._export`), so that
a later process loads them instead of tracing the model.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from ..runtime import _export
from ..solving._status import Status
from ._fixed_jacobian import FixedStepEvaluate, jacobian_step
from ._loss import residuals_jacobian_status, residuals_status, values_text

_TAGS: frozenset = frozenset()
_OPTIONS = {"jac": "fwd"}
#: Levenberg-Marquardt has converged when the full Gauss-Newton step at an accepted point
#: would move the parameters by less than this many standard errors (`_run_lm`)
STEP_TOL_SE = 0.05
#: a stall (no decrease for `patience` iterations) counts as converged only when the last
#: accepted point's Gauss-Newton step is shorter than this many standard errors
STALL_TOL_SE = 1.0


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


def _trial_residuals_fn(y_evals, problem):
    """r, status, t_end at every start's trial point (`residuals_status`: one solve each, no
    derivative)."""
    return jax.vmap(lambda y: residuals_status(y, problem))(y_evals)


def _trial_jacobians_fn(y_evals, problem, fixed):
    """J (starts, N, p) at every start's trial point: forward mode through the adaptive
    solve (`residuals_jacobian_status`) where `fixed` is None, else `fixed.jacobian` (a
    `FixedStepEvaluate`: through the fixed-step loop)."""

    def one(y):
        if fixed is None:
            return residuals_jacobian_status(y, problem)[1]
        return fixed.jacobian(y, problem)

    return jax.vmap(one)(y_evals)


#: the folder (under the compilation cache's) of identification's programs
EXPORT_FOLDER = "ddts_identify_exports"
#: the two programs that hold the solves, kept on disk while the compilation cache is on
#: (`runtime._export`): a later `ddts identify` with logs of the same structure (columns,
#: lengths, rates, fitted keys) loads them instead of tracing the model; the parameter
#: values, the data and the trial points are their arguments
_trial_residuals = _export.on_disk(eqx.filter_jit(_trial_residuals_fn), "identify_residuals",
                                   EXPORT_FOLDER)  # fmt: skip
_trial_jacobians = _export.on_disk(eqx.filter_jit(_trial_jacobians_fn), "identify_jacobians",
                                   EXPORT_FOLDER)  # fmt: skip


@eqx.filter_jit
def _lm_accepts(solver, ys, states, r, status):
    """Whether the solver accepts each start's trial, given r and status there.
    Optimistix's trust region accepts or rejects by the loss at the trial point and the
    current point's linear model alone, so the trial's Jacobian is not needed for that (a
    zero one stands in): only an accepted trial needs it (`_run_lm`)."""

    def one(y, state, r, status):
        r_used, _ = _trial_residual(state, r, status)
        J0 = jnp.zeros((r.size, y.size), r.dtype)
        _, state_new, _ = solver.step(_linearised, y, (r_used, J0, state.y_eval), _OPTIONS,
                                      state, _TAGS)  # fmt: skip
        return state_new.num_accepted_steps > state.num_accepted_steps

    return eqx.filter_vmap(one)(ys, states, r, status)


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


def stall_verdict(promised_se2: float, promised: float, spread: float) -> str:
    """How a stalled start ended (`_run_lm`): "stall" (converged) where the last accepted
    point's Gauss-Newton step promises at most 0.5 STALL_TOL_SE^2 s^2 (`promised_se2`: the
    promise in units of s^2), "floor" (converged to the adaptive solve's resolution) where
    the promise (`promised`, in units of the loss) is no more than `spread`, the largest
    |trial loss - loss| of the trials rejected since, else "stuck" (not converged)."""
    if promised_se2 <= 0.5 * STALL_TOL_SE**2:
        return "stall"
    return "floor" if promised <= spread else "stuck"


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
    decrease above rtol, or a rejected trial lands on the very point of the one before (its
    loss equal bit for bit: the trust region has not moved it), a stall: converged where the
    last accepted point's Gauss-Newton step is within STALL_TOL_SE standard errors, or
    where it promises less than the rejected trials' losses differ from the current one
    by (the adaptive solve's resolution: "floor"); otherwise stuck, not converged.  A trial
    whose simulation failed is rejected and recorded; a start that fails raises `FitError`
    (every start failed) or is dropped with a warning."""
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
    floor_text = [("", "")] * n_starts  # (promised, spread) of a "floor" stop
    losses: list[np.ndarray] = []  # loss of every start after each iteration
    history: list[float] = []
    rejected = [{"total": 0, "failed_simulation": 0, "no_decrease": 0, "failures": []}
                for _ in range(n_starts)]  # fmt: skip
    dropped: list[str] = []
    r0 = None
    last_promised = np.full(n_starts, np.inf)  # at the last accepted point, in units of s^2
    promised_abs = np.full(n_starts, np.inf)  # the same, in units of the loss
    spread = np.zeros(n_starts)  # largest |trial loss - loss| of the trials since accepted
    last_trial = np.full(n_starts, np.nan)  # the loss of the last rejected trial
    repeated = np.zeros(n_starts, dtype=bool)  # ... equal to the one before: the same point
    it = 0
    n_jacobians = 0
    for it in range(1, max_iter + 1):
        was_done = done.copy()
        # the trial points without a derivative first; the Jacobian only where accepted
        r, status, t_end = _trial_residuals(states.y_eval, problem)
        need = np.asarray(_lm_accepts(solver, ys, states, r, status)) & ~was_done
        if need.any():
            J = _trial_jacobians(states.y_eval, problem, fixed)
            n_jacobians += 1
            sim_failed = np.any(np.asarray(status) != Status.OK, axis=1)
            ok = np.all(np.isfinite(np.asarray(J)), axis=(1, 2)) | ~need | sim_failed
            if fixed is not None and not np.all(ok):
                fixed = None  # the fixed step failed: accurately, and so on to the end
                fallback.append(it)
                J = _trial_jacobians(states.y_eval, problem, fixed)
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
            repeated[:] = False
            for i in np.flatnonzero(~was_done & ~trial["accepted"]):
                rec = rejected[i]
                rec["total"] += 1
                f = first_failure(trial["status"][i], trial["t_end"][i])
                if f is None:
                    rec["no_decrease"] += 1
                    t_loss = float(trial["loss"][i])
                    spread[i] = max(spread[i], abs(t_loss - float(loss[i])))
                    repeated[i] = t_loss == last_trial[i]
                    last_trial[i] = t_loss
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
        # a rejected trial at the very point of the one before (the same loss, bit for bit):
        # the trust region has not moved it, and will not for several more iterations
        # (optimistix's damping is small next to J^T J there): the step and the loss have
        # stopped changing, so the stall is decided now rather than after `patience`
        stalled = stalled | (~was_done & ~done & repeated)
        accepted_now = ~was_done & trial["accepted"]
        last_promised = np.where(accepted_now, trial["promised"] / np.maximum(s2, 1e-300),
                                 last_promised)  # fmt: skip
        promised_abs = np.where(accepted_now, trial["promised"], promised_abs)
        spread = np.where(accepted_now, 0.0, spread)
        last_trial = np.where(accepted_now, np.nan, last_trial)
        for i in range(n_starts):
            if cauchy[i]:
                why[i] = "cauchy"
            elif gn[i]:
                why[i] = "gauss-newton"
            elif stalled[i]:
                # a stall is convergence where the last accepted point's Gauss-Newton step
                # is within STALL_TOL_SE standard errors, or where it promises less than the
                # loss changes by between the rejected trials (the adaptive solve's
                # resolution of the residual: a nearby point takes other steps, and its loss
                # differs by more than the linear model can promise); elsewhere the start
                # is stuck (a plateau, a poor start, a wrong Jacobian)
                why[i] = stall_verdict(last_promised[i], promised_abs[i], spread[i])
                floor_text[i] = (f"{promised_abs[i]:.3g}", f"{spread[i]:.3g}")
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
            "floor": "the trial steps are rejected, and their loss differs from the current "
                     f"one by up to {floor_text[best][1]}, more than the Gauss-Newton step "
                     f"promises ({floor_text[best][0]}): converged to the resolution of the "
                     "adaptive solve (a tighter solver tolerance resolves more; the standard "
                     "errors do not include this floor)",
            "stuck": f"no relative loss decrease above fit_rtol in {patience} iterations "
                     f"although the Gauss-Newton step is longer than {STALL_TOL_SE:g} "
                     "standard error and promises more than the trial losses vary by (a "
                     "plateau, a poor start or a wrong Jacobian: not converged)",
            "": f"iteration budget ({max_iter}) spent"}.get(why[best], why[best])  # fmt: skip
    extra = {"stopped": stop, "rejected_steps": rejected[best], "dropped_starts": dropped,
             "jacobian_evaluations": n_jacobians,
             "jacobian_method": "adaptive" if fallback[:1] == [1] else jacobian_method,
             "jacobian_fallback": fallback[:1]}
    return np.asarray(ys[best]), J, r, r0, it, converged, history, extra

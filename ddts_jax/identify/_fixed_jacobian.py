"""The fast Jacobian of the identification residual: forward mode through the fixed-step loop.

Levenberg-Marquardt needs at each trial point the residual r(theta) exactly (it decides which
steps are accepted, and where the fit ends) but the Jacobian J only well enough to point the
step: an approximate J changes how fast the iterations converge, not where (the fit ends
where J^T r ~ 0, and r ~ 0 or orthogonal to J's error at a good fit).  Here

- r, the `Status` and the time reached come from the accurate adaptive solve (`simulate`,
  no tangents: one primal solve per log, as `residuals_plain`);
- J comes from `jax.jacfwd` (one tangent per fitted key) through `fixed_step_batch` (the
  lean fixed-step Tsit5 loop, dense output at the log's sample times) at the step
  `step_for_accuracy(JACOBIAN_ACCURACY)`: no step-size control to differentiate, no dense
  output of diffrax; benchmarks/identify_profile.json compares the two.

A fixed step is stable only below a limit set by the fastest closed-loop poles: where the
fixed-step solve of any log fails (non-finite state, stroke), J is returned as NaN and the
caller (`_lm._run_lm`) redoes that iteration, and the rest of the fit, with the accurate
forward-mode Jacobian (`_loss.residuals_jacobian_status`).  `FixedStepEvaluate` is what
the iterations call.  The covariance (standard errors, intervals, correlations) is always
taken from the accurate Jacobian at the optimum (`accurate_jacobian`: one forward-mode
adaptive solve after the iterations).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..solving._fixed_batch import fixed_step_batch, step_for_accuracy
from ..solving._segments import sample_times
from ..solving._status import Status
from ._loss import Problem, _residuals_of, params_at, residuals_jacobian_status, simulate_logs

#: leg-length accuracy (m, over 10 s of the reference facility) of the fixed step used for
#: the Jacobian: `step_for_accuracy` gives 5 ms (Tsit5), inside its stability limit with a
#: margin (benchmarks/matched_accuracy.json)
JACOBIAN_ACCURACY = 6e-7
JACOBIANS = ("fixed-step", "adaptive")


def jacobian_step() -> float:
    """The fixed step of the Jacobian's solves, s."""
    return step_for_accuracy(JACOBIAN_ACCURACY, "tsit5")


def _fixed_step_sims(problem: Problem, theta, dt: float):
    """Simulated columns of every log by the fixed-step loop at step `dt`, and whether every
    solve reached its end (a bool scalar)."""
    params = jax.tree.map(lambda a: jnp.asarray(a)[None], params_at(problem, theta))  # B = 1
    sims, ok = [], jnp.asarray(True)
    for log in problem.logs:
        groups = tuple(dict.fromkeys(g for g, _ in log.picks))
        out = fixed_step_batch(params, log.command, log.t1, dt, t0=log.t0, save_every=None,
                               channels=groups, checkpoint_steps=False,
                               adjoint=diffrax.ForwardMode(),
                               save_times=sample_times(log.t0, log.t1, log.rate))  # fmt: skip
        sim = jnp.stack([out.channels[g][0, :, i] for g, i in log.picks], axis=1)
        if sim.shape != log.data.shape:  # the grid and the solver's sample times disagree
            raise ValueError(f"simulated {sim.shape} samples, log has {log.data.shape}")
        sims.append(sim)
        ok = ok & (out.status[0] == Status.OK)
    return tuple(sims), ok


def fixed_step_jacobian(theta, problem: Problem, dt: float | None = None):
    """J (N, p) of the residual by forward mode through the fixed-step loop at step `dt`
    (default `jacobian_step()`); NaN where a fixed-step solve failed."""
    dt = jacobian_step() if dt is None else float(dt)

    def f(th):
        sims, ok = _fixed_step_sims(problem, th, dt)
        return _residuals_of(problem, sims), ok

    J, ok = jax.jacfwd(f, has_aux=True)(theta)
    return jnp.where(ok, J, jnp.nan)


class FixedStepEvaluate(eqx.Module):
    """`evaluate(theta, problem)` as `_loss.residuals_jacobian_status` (r (N,), J (N, p),
    per log the `Status` and the time reached), with r, status and time from the adaptive
    solve and J from `fixed_step_jacobian` at step `dt` (module docs).  A Module with one
    static field, so that a compiled step is keyed by its `dt`."""

    dt: float = eqx.field(static=True)

    def __call__(self, theta, problem: Problem):
        sims, status, t_end = simulate_logs(problem, theta)
        J = fixed_step_jacobian(theta, problem, self.dt)
        return _residuals_of(problem, sims), J, status, t_end

    def jacobian(self, theta, problem: Problem):
        """J alone (what Levenberg-Marquardt asks for at an accepted trial point, whose
        residual it already has: `_lm._run_lm`)."""
        return fixed_step_jacobian(theta, problem, self.dt)


_accurate = eqx.filter_jit(residuals_jacobian_status)


def accurate_jacobian(problem: Problem, theta, J_fixed):
    """The accurate Jacobian (forward mode through the adaptive solve) at the optimum
    `theta`, for the covariance (the standard errors then match the Cramer-Rao bound of
    the adaptive residual, `tests/test_identify_joint.py`); `J_fixed` where that solve
    fails."""
    _, J, status, _ = _accurate(jnp.asarray(theta), problem)
    J = np.asarray(J)
    return J if np.all(np.asarray(status) == Status.OK) and np.all(np.isfinite(J)) else J_fixed

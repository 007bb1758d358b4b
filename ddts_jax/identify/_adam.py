"""Adam (optax) for `identify`: the fallback for many keys (forward-mode gradients J^T r
for up to 16 keys, reverse mode beyond)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..solving._status import Status
from ._loss import (
    residuals_and_jacobian,
    residuals_jacobian_status,
    residuals_plain,
    values_text,
)

_rj = eqx.filter_jit(residuals_and_jacobian)
_rjs = eqx.filter_jit(residuals_jacobian_status)


@eqx.filter_jit
def _loss_grad_rev(theta, problem):
    def loss(th):
        r = residuals_plain(th, problem)
        return 0.5 * jnp.sum(r**2)

    return jax.value_and_grad(loss)(theta)


def run_adam(problem, ys, max_iter, learning_rate, rtol, progress, sources):
    # Forward mode for a few parameters (one batched solve per gradient), reverse mode
    # (checkpointed adjoint) for many.  An evaluation whose simulation failed is never taken
    # as the best point (and counted); a failed start raises `FitError`.
    from ._failures import FitError, failure_detail, first_failure

    p = ys.shape[1]
    schedule = optax.cosine_decay_schedule(learning_rate, max_iter, alpha=0.01)
    opt = optax.adam(schedule)
    history: list[float] = []
    best_theta, best_loss, r0 = None, np.inf, None
    converged = False
    rejected = {"total": 0, "failed_simulation": 0, "no_decrease": 0, "failures": []}
    thetas = [ys[i] for i in range(ys.shape[0])]
    # several starts run one after another (adam is the fallback for many parameters,
    # where a batch of forward-mode solves would be too large)
    it = 0
    for k, theta in enumerate(thetas):
        state = opt.init(theta)
        prev = None
        for it in range(1, max_iter + 1):
            if p <= 16:
                r, J, status, t_end = _rjs(theta, problem)
                loss, g = 0.5 * jnp.sum(r**2), J.T @ r
                fail = first_failure(status, t_end)
            else:
                loss, g = _loss_grad_rev(theta, problem)
                fail = None
            loss_f = float(loss)
            if fail is not None and it == 1 and k == 0:
                raise FitError(sources[fail[0]], fail[1], fail[2],
                               failure_detail(problem, theta, fail[0]))  # fmt: skip
            if fail is not None:
                rejected["total"] += 1
                rejected["failed_simulation"] += 1
                if len(rejected["failures"]) < 20:
                    rejected["failures"].append({"iteration": it, "log": sources[fail[0]],
                                                 "status": Status(fail[1]).message,
                                                 "t": fail[2]})  # fmt: skip
            if k == 0 and it == 1:
                r0 = np.asarray(r) if p <= 16 else np.asarray(residuals_plain(theta, problem))
            if fail is None and loss_f < best_loss:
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
    extra = {"stopped": "relative loss change below fit_rtol" if converged else
             f"iteration budget ({max_iter}) spent", "rejected_steps": rejected,
             "dropped_starts": []}  # fmt: skip
    return (np.asarray(best_theta), np.asarray(J), np.asarray(r), r0, it, converged, history,
            extra)

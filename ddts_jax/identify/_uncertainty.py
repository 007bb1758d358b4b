"""Uncertainty of a least-squares fit from the Gauss-Newton covariance (host side, NumPy).

With the normalised residual r(theta) (N,) and its Jacobian J (N, p) at the optimum,
cov(theta) = (J^T J)^-1 s^2, s^2 = RSS / (N - p) (so a misjudged noise level is corrected by
the scatter of the fit itself).  Standard errors of the physical values follow by the delta
method, se_value = |d value / d theta| se_theta (= value * se_theta for keys fitted in log
space), and the 95 % intervals are taken in theta space and mapped back (so they stay inside
the physical range: a log-space interval is value * exp(+-t se_theta)).
"""

from __future__ import annotations

import numpy as np
from scipy import stats

#: condition number of J^T J (of the column-normalised Jacobian) above which the data cannot
#: separate the parameters.
ILL_CONDITIONED = 1e10


def gauss_newton_covariance(J: np.ndarray, r: np.ndarray, *, noise_known: bool = False) -> dict:
    """Covariance of theta from the Jacobian and residual at the optimum.

    **Arguments:**
    - `J`: (N, p) Jacobian of the normalised residuals with respect to theta.
    - `r`: (N,) normalised residuals (masked entries are exactly 0 and have zero rows in J;
      they are not counted in N).
    - `noise_known`: use s^2 = 1 (the residuals are normalised by the true noise) instead of
      RSS / (N - p).

    **Returns:** a dict with `cov` (p, p), `se` (p,), `s2`, `dof`, `cond` (condition number of
    J^T J after scaling its columns to unit norm), `rank_deficient` (bool).
    """
    J = np.asarray(J, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    used = np.any(J != 0, axis=1) | (r != 0)
    n, p = int(np.sum(used)), J.shape[1]
    dof = max(n - p, 1)
    s2 = 1.0 if noise_known else float(np.sum(r**2) / dof)
    norms = np.linalg.norm(J, axis=0)
    safe = np.where(norms > 0, norms, 1.0)
    Js = J / safe
    sv = np.linalg.svd(Js, compute_uv=False)
    cond = float((sv[0] / sv[-1]) ** 2) if sv[-1] > 0 else float("inf")
    JTJ = Js.T @ Js
    cov_s = np.linalg.pinv(JTJ, rcond=1e-15, hermitian=True)
    cov = cov_s / np.outer(safe, safe) * s2
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    se = np.where(norms > 0, se, np.inf)
    return {"cov": cov, "se": se, "s2": s2, "dof": dof, "n": n, "cond": cond,
            "rank_deficient": bool(np.any(norms == 0) or cond > ILL_CONDITIONED)}  # fmt: skip


def correlation(cov: np.ndarray) -> np.ndarray:
    d = np.sqrt(np.maximum(np.diag(cov), 0.0))
    safe = np.where(d > 0, d, 1.0)
    c = cov / np.outer(safe, safe)
    np.fill_diagonal(c, 1.0)
    return np.clip(c, -1.0, 1.0)


def t_quantile(dof: int, level: float = 0.95) -> float:
    return float(stats.t.ppf(0.5 + level / 2, dof))


def identifiability_warnings(keys, values, se_value, ci_low, ci_high, corr, cond) -> list[str]:
    """Plain-text warnings for parameters the data cannot pin down."""
    out = []
    if not np.isfinite(cond) or cond > ILL_CONDITIONED:
        out.append(f"J^T J is near-singular (condition number {cond:.3g}): the data cannot "
                   "separate some of the fitted parameters")  # fmt: skip
    for i, key in enumerate(keys):
        width = ci_high[i] - ci_low[i]
        if not np.isfinite(se_value[i]) or width > abs(values[i]):
            out.append(f"{key}: 95% interval [{ci_low[i]:.4g}, {ci_high[i]:.4g}] is wider "
                       f"than the value {values[i]:.4g}: poorly identified")  # fmt: skip
    p = len(keys)
    for i in range(p):
        for j in range(i + 1, p):
            if abs(corr[i, j]) > 0.99:
                out.append(f"{keys[i]} and {keys[j]} are correlated {corr[i, j]:+.3f}: the "
                           "data hardly separate them")  # fmt: skip
    return out

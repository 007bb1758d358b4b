"""The identification loss: weighted, masked residuals of simulated against measured channels.

A `Problem` holds everything the residual needs as one pytree: the base parameters, the
fitted keys and their transforms, and one `LogData` per log (its command, grid, measured
columns, weights).  The residual of log k, column j, sample i is

    r = w_ij (sim_ij(theta) - data_ij) / sigma_j,      w_ij = 1 where measured, 0 where masked,

concatenated over columns and logs.  `theta` is the unconstrained vector the optimisers see:
log(value) for positive keys (the default), value / scale for signed keys, and a logistic map
onto (lo, hi) (in log space for positive bounds) when bounds are given.  The residual has a
custom JVP that computes the whole Jacobian in one forward-mode pass through the solve
(`simulate(..., adjoint=diffrax.ForwardMode())`, one tangent per fitted key), so that a
Gauss-Newton step costs one batched solve and not one per matrix-vector product.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import InputError
from ..model._commands import AbstractCommand
from ..model._params import Params, get_value, numeric_keys, set_value
from ..model._schema import did_you_mean
from ..solving._options import UNSET, SolverOptions, resolve_options
from ..solving._simulate import simulate
from ._logs import (
    CHANNEL_GROUPS,
    DEFAULT_CHANNELS,
    Log,
    check_channel,
    column_group,
    estimate_sigma,
)

#: keys whose sign is free (fitted linearly); every other scalar key is a non-negative
#: physical quantity, fitted in log space.
SIGNED_KEYS = frozenset({"table.I_xy", "table.I_xz", "table.I_yz"})
#: Solution field of each channel group.
_GROUP_FIELD = {"pose": "pose", "l_p": "l_p", "ldot_p": "ldot_p", "p1": "p1", "p2": "p2",
                "dp": "dp"}  # fmt: skip
#: smallest noise level per group (noise-free synthetic logs would otherwise give 0).
SIGMA_FLOOR = {"pose": 1e-9, "l_p": 1e-9, "ldot_p": 1e-9, "p1": 1e-2, "p2": 1e-2, "dp": 1e-2}
#: residual of a sample the simulation did not reach (a failed trial): large, finite.  The
#: optimisers do not rely on it: Levenberg-Marquardt rejects every trial whose simulation
#: failed (its `Status`), and `identify` raises `FitError` when the start fails.
FAILED_RESIDUAL = 1e3


class LogData(eqx.Module):
    """One log, ready for the residual: the command, the grid and the selected columns."""

    command: AbstractCommand
    data: Float[Array, "time m"]  # measured values, 0 where masked
    weight: Float[Array, "time m"]  # 1 / sigma where measured, 0 where masked
    t0: float = eqx.field(static=True)
    t1: float = eqx.field(static=True)
    rate: float = eqx.field(static=True)
    columns: tuple[str, ...] = eqx.field(static=True)
    # (group, index within the group) of each column
    picks: tuple[tuple[str, int], ...] = eqx.field(static=True)


class Problem(eqx.Module):
    """Everything the residual depends on (a pytree: new data of the same shapes reuse the
    compiled solve)."""

    params: Params
    logs: tuple[LogData, ...]
    lo: Float[Array, " p"]  # bounds in the transformed space (used by kind "bounded")
    hi: Float[Array, " p"]
    scale: Float[Array, " p"]  # scale of "linear" keys
    keys: tuple[str, ...] = eqx.field(static=True)
    kinds: tuple[str, ...] = eqx.field(static=True)  # "log" | "linear" | "bounded" | "logbounded"
    options: SolverOptions = eqx.field(default_factory=SolverOptions)  # the simulations' solver


# --- transforms ----------------------------------------------------------------------------


def to_theta(problem: Problem, values) -> Array:
    """Physical values (p,) -> unconstrained theta (p,)."""
    values = jnp.asarray(values, dtype=jnp.float64)
    out = []
    for i, kind in enumerate(problem.kinds):
        v = values[i]
        if kind == "log":
            out.append(jnp.log(v))
        elif kind == "linear":
            out.append(v / problem.scale[i])
        else:
            x = jnp.log(v) if kind == "logbounded" else v
            u = (x - problem.lo[i]) / (problem.hi[i] - problem.lo[i])
            u = jnp.clip(u, 1e-12, 1 - 1e-12)
            out.append(jnp.log(u) - jnp.log1p(-u))
    return jnp.stack(out)


def from_theta(problem: Problem, theta) -> Array:
    """Unconstrained theta (p,) -> physical values (p,)."""
    out = []
    for i, kind in enumerate(problem.kinds):
        th = theta[i]
        if kind == "log":
            out.append(jnp.exp(th))
        elif kind == "linear":
            out.append(th * problem.scale[i])
        else:
            x = problem.lo[i] + (problem.hi[i] - problem.lo[i]) * jax.nn.sigmoid(th)
            out.append(jnp.exp(x) if kind == "logbounded" else x)
    return jnp.stack(out)


def dvalue_dtheta(problem: Problem, theta) -> Array:
    """d value / d theta of each key (diagonal of the transform's Jacobian)."""
    return jax.vmap(jax.grad(lambda th, i: from_theta(problem, th)[i]), in_axes=(None, 0))(
        theta, jnp.arange(theta.size)
    ).diagonal()


def params_at(problem: Problem, theta) -> Params:
    values = from_theta(problem, theta)
    params = problem.params
    for i, key in enumerate(problem.keys):
        params = set_value(params, key, values[i])
    return params


# --- simulation and residuals ----------------------------------------------------------------


def simulate_logs(problem: Problem, theta, *, forward: bool = False):
    """Simulated columns of every log at `theta` (a tuple of (time, m) arrays, NaN after a
    failure), and per log the `Status` (int32 (L,)) and the time reached (`t_end`, the
    failure time when the status is not OK; (L,))."""
    params = params_at(problem, theta)
    out, status, t_end = [], [], []
    for log in problem.logs:
        sol = simulate(
            params, log.command, log.t1, t0=log.t0, rate=log.rate, throw=False,
            options=problem.options, adjoint=diffrax.ForwardMode() if forward else UNSET,
        )  # fmt: skip
        cols = [getattr(sol, _GROUP_FIELD[g])[:, i] for g, i in log.picks]
        sim = jnp.stack(cols, axis=1)
        if sim.shape != log.data.shape:  # the grid and the solver's sample times disagree
            raise ValueError(f"simulated {sim.shape} samples, log has {log.data.shape}")
        out.append(sim)
        status.append(jnp.asarray(sol.status, dtype=jnp.int32))
        t_end.append(jnp.asarray(sol.t_end, dtype=jnp.float64))
    return tuple(out), jnp.stack(status), jnp.stack(t_end)


def predict(problem: Problem, theta, *, forward: bool = False) -> tuple[Array, ...]:
    """Simulated columns of every log at `theta`: a tuple of (time, m) arrays (NaN after a
    failure)."""
    return simulate_logs(problem, theta, forward=forward)[0]


def _residuals_of(problem: Problem, sims) -> Array:
    parts = []
    for log, sim in zip(problem.logs, sims):
        ok = jnp.isfinite(sim)
        r = jnp.where(ok, (jnp.where(ok, sim, 0.0) - log.data) * log.weight, FAILED_RESIDUAL)
        parts.append(r.T.ravel())  # column-major: one channel after another
    return jnp.concatenate(parts)


def residuals_plain(theta, problem: Problem) -> Array:
    """The residual vector (no custom derivative; reverse mode works through it)."""
    return _residuals_of(problem, predict(problem, theta))


def residuals_status(theta, problem: Problem):
    """The residual vector (N,) and per log the `Status` (int32 (L,)) and the time reached
    (L,) of the simulation at `theta`, without a derivative (what a Levenberg-Marquardt
    trial needs to be accepted or rejected)."""
    sims, status, t_end = simulate_logs(problem, theta)
    return _residuals_of(problem, sims), status, t_end


def residuals_jacobian_status(theta, problem: Problem):
    """The residual vector (N,), its Jacobian (N, p) by forward mode through the solve, and
    per log the `Status` (int32 (L,)) and the time reached (L,) of the simulation at
    `theta` (one batched forward-mode solve, one tangent per fitted key)."""

    def f(th):
        sims, status, t_end = simulate_logs(problem, th, forward=True)
        return _residuals_of(problem, sims), (status, t_end)

    basis = jnp.eye(theta.size, dtype=theta.dtype)
    r, jt, (status, t_end) = jax.vmap(
        lambda v: jax.jvp(f, (theta,), (v,), has_aux=True))(basis)  # fmt: skip
    return r[0], jt.T, status[0], t_end[0]


def residuals_and_jacobian(theta, problem: Problem) -> tuple[Array, Array]:
    """The residual vector (N,) and its Jacobian (N, p) by forward mode through the solve."""
    r, J, _, _ = residuals_jacobian_status(theta, problem)
    return r, J


@eqx.filter_custom_jvp
def residuals(theta, problem: Problem) -> Array:
    """The residual vector; its JVP materialises the Jacobian in one forward pass."""
    return residuals_plain(theta, problem)


@residuals.def_jvp
def _residuals_jvp(primals, tangents):
    theta, problem = primals
    t_theta = tangents[0]
    r, J = residuals_and_jacobian(theta, problem)
    if t_theta is None:
        return r, jnp.zeros_like(r)
    return r, J @ t_theta


# --- building a problem ---------------------------------------------------------------------


def expand_channels(channels: Sequence[str] | None, log: Log) -> list[str]:
    """Channel groups / columns -> the log's columns to fit, in order."""
    if channels is None:
        wanted = [g for g in DEFAULT_CHANNELS if all(c in log.channels for c in CHANNEL_GROUPS[g])]
        if not wanted:
            raise InputError(f"{log.source}: none of the default channels "
                             f"({', '.join(DEFAULT_CHANNELS)}) is in the log; choose the "
                             "channels to fit")  # fmt: skip
        channels = wanted
    cols: list[str] = []
    for ch in channels:
        check_channel(ch)
        group_cols = CHANNEL_GROUPS.get(ch, (ch,))
        for c in group_cols:
            if c not in log.channels:
                raise InputError(f"{log.source}: requested channel {ch!r} missing: no column {c!r}")
            if c not in cols:
                cols.append(c)
    return cols


def _sigma_for(column: str, given: Mapping[str, float] | None) -> float | None:
    if not given:
        return None
    if column in given:
        return float(given[column])
    group = column_group(column)
    return float(given[group]) if group in given else None


def build_problem(
    logs: Sequence[Log],
    params: Params,
    keys: Sequence[str],
    *,
    channels: Sequence[str] | None = None,
    sigma: Mapping[str, float] | None = None,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    commands: Sequence[AbstractCommand | None] | None = None,
    skip: float = 0.0,
    options: SolverOptions | None = None,
    rtol: float = UNSET,
    max_steps: int | None = UNSET,
) -> tuple[Problem, dict]:
    """Assemble a `Problem`; returns it and a host-side description (sigma per column of each
    log, mask counts).  `options` (`SolverOptions`; `rtol`, `max_steps` override its fields)
    configure the simulations.  Raises `InputError` for bad keys, channels, bounds or
    sigmas."""
    options = resolve_options(options, rtol=rtol, max_steps=max_steps, progress=False)
    keys = tuple(keys)
    if not keys:
        raise InputError(argument="keys", what="no parameter keys given")
    known = set(numeric_keys())
    for key in keys:
        if key not in known:
            raise InputError(argument="keys", value=key,
                             what=f"unknown parameter key{did_you_mean(key, known)}")
        if np.ndim(get_value(params, key)) != 0:
            raise InputError(argument="keys", value=key, what="only scalar keys can be fitted")
    if len(set(keys)) != len(keys):
        raise InputError(argument="keys", what="a key is given twice")
    bounds = dict(bounds or {})
    for key in bounds:
        if key not in keys:
            raise InputError(argument="bounds", value=key, what="not a fitted key")
    kinds, lo, hi, scale = [], [], [], []
    for key in keys:
        v = float(get_value(params, key))
        positive = key not in SIGNED_KEYS
        if key in bounds:
            b_lo, b_hi = map(float, bounds[key])
            if not (np.isfinite(b_lo) and np.isfinite(b_hi) and b_lo < b_hi):
                raise InputError(argument="bounds", value=f"{key}={b_lo}:{b_hi}",
                                 what="need finite LO < HI")
            if not b_lo < v < b_hi:
                raise InputError(argument="bounds", value=f"{key}={b_lo}:{b_hi}",
                                 what=f"initial value {v:g} is not inside the bounds")
            if b_lo > 0:
                kinds.append("logbounded")
                lo.append(np.log(b_lo))
                hi.append(np.log(b_hi))
            else:
                kinds.append("bounded")
                lo.append(b_lo)
                hi.append(b_hi)
            scale.append(1.0)
        elif positive and v > 0:
            kinds.append("log")
            lo.append(0.0), hi.append(1.0), scale.append(1.0)
        else:
            if positive and v < 0:
                raise InputError(argument="keys", value=key,
                                 what=f"initial value {v:g} must not be negative")
            kinds.append("linear")
            lo.append(0.0), hi.append(1.0), scale.append(abs(v) if v != 0 else 1.0)
    if commands is None:
        commands = [None] * len(logs)
    datas, info = [], {"logs": []}
    for log, cmd in zip(logs, commands):
        command = cmd if cmd is not None else log.command
        if command is None:
            raise InputError(f"{log.source}: no command information (no cmd_* columns, and no "
                             "command given)")  # fmt: skip
        cols = expand_channels(channels, log)
        t = log.t
        data = np.zeros((log.n, len(cols)))
        weight = np.zeros((log.n, len(cols)))
        sigmas = {}
        for j, c in enumerate(cols):
            mask = log.masks[c] & (t >= log.t0 + skip)
            if not np.any(mask):
                raise InputError(f"{log.source}: channel {c}: no valid samples to fit")
            s = _sigma_for(c, sigma)
            if s is None:
                vals = log.channels[c]
                s = estimate_sigma(vals, log.masks[c])
                s = max(s, SIGMA_FLOOR[column_group(c)],
                        1e-9 * float(np.nanstd(vals)))  # fmt: skip
            elif not (np.isfinite(s) and s > 0):
                raise InputError(argument="sigma", value=f"{c}={s}",
                                 what="must be a positive number")
            sigmas[c] = s
            data[:, j] = np.where(mask, log.channels[c], 0.0)
            weight[:, j] = np.where(mask, 1.0 / s, 0.0)
        picks = tuple((column_group(c), CHANNEL_GROUPS[column_group(c)].index(c)) for c in cols)
        datas.append(LogData(command=command, data=jnp.asarray(data), weight=jnp.asarray(weight),
                             t0=log.t0, t1=log.t1, rate=log.rate, columns=tuple(cols),
                             picks=picks))  # fmt: skip
        info["logs"].append({"source": log.source, "columns": cols, "sigma": sigmas,
                             "samples": log.n,
                             "masked": int(np.sum(weight == 0))})  # fmt: skip
    problem = Problem(
        params=params, logs=tuple(datas), lo=jnp.asarray(lo), hi=jnp.asarray(hi),
        scale=jnp.asarray(scale), keys=keys, kinds=tuple(kinds), options=options,
    )  # fmt: skip
    return problem, info


def initial_values(problem: Problem) -> np.ndarray:
    return np.array([float(get_value(problem.params, k)) for k in problem.keys])


def values_text(problem: Problem, theta) -> str:
    """The parameter values at `theta`, by key with units, for progress lines:
    `hydraulics.beta_e = 7.00123e+08 Pa, friction.B_p = 2000.00 N s/m` (6 significant
    digits; the optimiser's log-space theta is not shown)."""
    from .._units import format_value, param_unit

    values = np.asarray(from_theta(problem, jnp.asarray(theta)))
    return ", ".join(f"{k} = {format_value(v, param_unit(k), 6)}"
                     for k, v in zip(problem.keys, values))  # fmt: skip

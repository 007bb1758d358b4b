"""Command-to-table frequency response: linearised transfer function and nonlinear sine dwell.

`linear`: G(jw) = C (jwI - A)^-1 (B0 + jw B1 - w^2 B2) of `linearize` (exact Jacobians).
`dwell`: one nonlinear dwell per frequency with amplitude `amplitude` on the commanded axis,
from the closed-loop equilibrium, all frequencies as one batch of the fixed-step batched
engine (`fixed_step_batch`, each member its own `SineCommand`; `_dwell.py`); after a
settling time the steady-state response of each pose component is fitted by least squares
with a sin + cos + offset + drift at the command frequency over a whole number of periods
at the end of the run.  Gain = fitted amplitude / commanded amplitude
(dB), phase of the table relative to the command (degrees, unwrapped along frequency).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ..model._commands import POSE_NAMES, AbstractCommand
from ..model._params import Params
from ..solving._options import SolverOptions, resolve_options
from ._dwell import ENGINES as ENGINES
from ._dwell import dwell_commands as dwell_commands
from ._dwell import dwell_response
from ._dwell import fit_sinusoid as fit_sinusoid
from ._linearize import linearize, without_friction_band

BODE_AXES = POSE_NAMES
METHODS = ("linear", "dwell")


class Bode(NamedTuple):
    """A frequency response of one commanded axis into all six pose components.

    `gain_db[:, j]`, `phase_deg[:, j]`: response of pose component `BODE_AXES[j]` (the
    commanded one and the five cross-axes) to the commanded axis `axis`.
    """

    method: str
    axis: str
    frequency_hz: np.ndarray
    response: np.ndarray  # complex (nf, 6): table pose amplitude / commanded amplitude
    #: the `LinearModel` of a `"linear"` response (None for dwells): `bandwidth` root-finds
    #: on it and `dense` redraws the curve on a fine grid, so neither depends on the grid
    model: Any = None

    @property
    def gain_db(self) -> np.ndarray:
        with np.errstate(divide="ignore"):
            return 20.0 * np.log10(np.abs(self.response))

    @property
    def phase_deg(self) -> np.ndarray:
        return np.degrees(np.unwrap(np.angle(self.response), axis=0))

    def columns(self) -> tuple[str, ...]:
        others = [a for a in BODE_AXES if a != self.axis]
        return ("method", "frequency_hz", "gain_db", "phase_deg",
                *[c for a in others for c in (f"gain_db_{a}", f"phase_deg_{a}")])  # fmt: skip

    def rows(self) -> list[list]:
        k = BODE_AXES.index(self.axis)
        g, p = self.gain_db, self.phase_deg
        order = [k] + [j for j in range(6) if j != k]
        return [[self.method, float(f)] + [float(x) for j in order for x in (g[i, j], p[i, j])]
                for i, f in enumerate(self.frequency_hz)]  # fmt: skip


def _axis_index(axis: str) -> int:
    if axis not in BODE_AXES:
        raise ValueError(f"unknown axis {axis!r}; use one of {', '.join(BODE_AXES)}")
    return BODE_AXES.index(axis)


def _first_below(y: np.ndarray, level: float) -> int | None:
    """Index of the first sample of `y` below `level` (None: never)."""
    below = np.flatnonzero(y < level)
    return None if below.size == 0 else int(below[0])


def _crossing(f: np.ndarray, y: np.ndarray, level: float) -> float:
    """First frequency where y falls below `level` (linear interpolation in log f)."""
    i = _first_below(y, level)
    if i is None:
        return float("nan")
    if i == 0:
        return float(f[0])
    t = (y[i - 1] - level) / (y[i - 1] - y[i])
    return float(np.exp(np.log(f[i - 1]) + t * (np.log(f[i]) - np.log(f[i - 1]))))


#: points per decade of the grid on which `linear_bandwidth` brackets the crossings and
#: `dense` draws linear curves (phase steps between points stay far below 180 degrees even
#: at the lightly damped bending modes, zeta 0.02)
DENSE_PER_DECADE = 400


def dense_grid(fmin: float, fmax: float, per_decade: int = DENSE_PER_DECADE) -> np.ndarray:
    """Log-spaced frequencies from `fmin` to `fmax` (Hz), `per_decade` per decade."""
    n = max(2, int(np.ceil(per_decade * np.log10(fmax / fmin))) + 1)
    return np.geomspace(fmin, fmax, n)


def _siso(model, k: int):
    """H(f) of commanded axis k -> pose component k of a `LinearModel`, vectorised over f."""

    def H(f):
        return model.transfer(np.atleast_1d(f))[:, k, k]

    return H


def linear_bandwidth(model, axis: str, fmin: float, fmax: float) -> tuple[float, float]:
    """(-3 dB bandwidth, frequency of 90 degrees phase lag), Hz, of `axis` from the linear
    model itself, not from a sampled response.

    Each crossing is bracketed on `dense_grid(fmin, fmax)` (the first grid interval where the
    gain falls below -3 dB, or the phase, unwrapped from `fmin`, below -90 degrees) and then
    located with `scipy.optimize.brentq` on 20 log10 |H(jw)| + 3 and on the phase + 90 (the
    phase continued from the interval's left end, so the unwrapping carries over), to
    xtol 1e-12 relative.  The result depends on `fmin` and `fmax` only through which
    crossing is the first one inside them: not on any output grid.  NaN where a crossing is
    not reached by `fmax`; `fmin` when the response is already past it at `fmin`.
    """
    from scipy.optimize import brentq

    k = _axis_index(axis)
    H = _siso(model, k)
    f = dense_grid(float(fmin), float(fmax))
    h = H(f)
    with np.errstate(divide="ignore"):
        gain = 20.0 * np.log10(np.abs(h))
    phase = np.degrees(np.unwrap(np.angle(h)))

    def root(y, level, fun):
        i = _first_below(y, level)
        if i is None:
            return float("nan")
        if i == 0:
            return float(f[0])
        return float(brentq(lambda x: fun(x, i) - level, f[i - 1], f[i], xtol=1e-12 * f[i],
                            rtol=1e-14))  # fmt: skip

    def gain_at(x, i):
        return 20.0 * np.log10(abs(H(x)[0]))

    def phase_at(x, i):  # continued from the unwrapped value at the bracket's left end
        return phase[i - 1] + np.degrees(np.angle(H(x)[0] / h[i - 1]))

    return root(gain, -3.0, gain_at), root(phase, -90.0, phase_at)


def bandwidth(bode: Bode) -> tuple[float, float]:
    """(-3 dB bandwidth, frequency of 90 degrees phase lag), Hz, of the commanded axis;
    NaN where the response does not get there within the frequencies of `bode`.

    A linear response (`bode.model` set by `frequency_response`) is root-found on the
    transfer function (`linear_bandwidth`): the value does not depend on the number of
    frequencies.  A sine dwell is only known at its frequencies: the crossing is interpolated
    linearly in log frequency between the two dwell frequencies around it (say so where the
    number is shown: `bandwidth_text`).
    """
    k = BODE_AXES.index(bode.axis)
    f = bode.frequency_hz
    if bode.model is not None:
        return linear_bandwidth(bode.model, bode.axis, float(f.min()), float(f.max()))
    return _crossing(f, bode.gain_db[:, k], -3.0), _crossing(f, bode.phase_deg[:, k], -90.0)


def bandwidth_text(bode: Bode) -> str:
    """One line: the -3 dB bandwidth and the 90-degree frequency of `bode` and how they
    were obtained, e.g. `linear: x_I -3 dB bandwidth 27.93 Hz, 90 deg phase lag at
    19.11 Hz (root of the linear transfer function)`."""
    f3, f90 = bandwidth(bode)
    if bode.model is not None:
        how = "root of the linear transfer function"
    else:
        how = (f"interpolated between the {bode.frequency_hz.size} {bode.method} frequencies "
               f"{bode.frequency_hz.min():g} .. {bode.frequency_hz.max():g} Hz")  # fmt: skip
    return (f"{bode.method}: {bode.axis} -3 dB bandwidth {f3:.4g} Hz, 90 deg phase lag at "
            f"{f90:.4g} Hz ({how})")  # fmt: skip


def dense(bode: Bode, per_decade: int = DENSE_PER_DECADE) -> Bode:
    """A linear `Bode` re-evaluated on `dense_grid` over its frequency range (for drawing
    the curve whatever the number of frequencies asked for); other Bodes unchanged."""
    if bode.model is None:
        return bode
    f = dense_grid(float(bode.frequency_hz.min()), float(bode.frequency_hz.max()), per_decade)
    k = _axis_index(bode.axis)
    return bode._replace(frequency_hz=f, response=bode.model.transfer(f)[:, :, k])


def _linear(params, command, k, f, friction_band):
    model = linearize(params, command, 0.0, friction_band=friction_band)
    return model.transfer(f)[:, :, k], model


def frequency_response(
    params: Params,
    command: AbstractCommand,
    axis: str,
    amplitude: float,
    frequency_hz,
    *,
    method: str = "linear",
    friction_band: bool = True,
    settle: float = 1.0,
    periods: int = 4,
    rtol: float = 1e-8,
    samples_per_period: float = 20.0,
    options: SolverOptions | None = None,
    engine: str = "fixed",
    dt: float | None = None,
) -> Bode:
    """Response of the table pose to a sine command on `axis` about the pose of `command` at
    t = 0 (its external load is not applied).

    **Arguments:**
    - `axis`: one of `BODE_AXES` (x_I, y_I, z_I, theta, psi, phi); `amplitude` in m or rad
      (used by `dwell`; the linear response does not depend on it).
    - `frequency_hz`: the frequencies, Hz.  `method`: `"linear"` or `"dwell"`.
    - `friction_band`: `False` sets F_f = 0 (no coulomb friction) for both methods.
    - The returned linear `Bode` carries its `LinearModel` (`Bode.model`), from which
      `bandwidth` is computed exactly and `dense` draws the curve on a fine grid.
    - dwell only: `settle` (s) before the fit window; the window holds at least `periods`
      periods of the lowest frequency (each frequency is fitted over the whole periods that
      fit in it); output samples per period of the highest frequency (one grid for all).
      `engine`: `"fixed"` (default: one `fixed_step_batch` of all frequencies, Tsit5 at the
      step `dt`, default `_dwell.dwell_step(frequency_hz)`: 1e-3 dB / 0.01 deg) or
      `"adaptive"` (one adaptive `simulate` per frequency under `jax.vmap`, `rtol` and
      `options` of that solver; the earlier method, much slower).
    """
    k = _axis_index(axis)
    f = np.asarray(frequency_hz, dtype=float)
    if f.ndim != 1 or f.size == 0 or not np.all(f > 0):
        raise ValueError("frequencies must be a non-empty 1-D array of positive values")
    if not friction_band:
        params = without_friction_band(params)
    model = None
    if method == "linear":
        resp, model = _linear(params, command, k, f, True)
    elif method == "dwell":
        opts = resolve_options(options, rtol=rtol, progress=False) if engine == "adaptive" \
            else None  # fmt: skip
        resp = dwell_response(params, command, k, float(amplitude), f, settle=settle,
                              periods=periods, samples_per_period=samples_per_period,
                              engine=engine, dt=dt, options=opts)  # fmt: skip
    else:
        raise ValueError(f"unknown method {method!r}; use 'linear' or 'dwell'")
    return Bode(method, axis, f, resp, model)



"""Test-signal commands: linear and logarithmic chirps, multisines, band-limited random.

What a rig test engineer excites the table with to measure its frequency response
(`analysis.frf_from_logs`).  Each is a command (`AbstractCommand`: pose, rate and
acceleration at t, jittable, a pytree) about a centre pose `x0`:

- `ChirpCommand`: x0 + a w(t) sin(phi(t)) per axis, a swept sine from `f_start` to `f_end`
  over `duration`, linear (f(t) = f0 + (f1 - f0) t / T) or logarithmic
  (f(t) = f0 (f1/f0)^(t/T)); rate and acceleration in closed form.
- `SumOfSinesCommand`: x0 + w(t) sum_k A_kj sin(2 pi f_k t + phi_kj), with the lines,
  amplitudes and phases precomputed on the host: `multisine` (lines k df in a band,
  Schroeder or seeded random phases, flat or sloped amplitude spectrum, scaled to an RMS per
  axis; crest factor reported) and `random` (band-limited Gaussian random: lines at 1/T,
  complex Gaussian coefficients from the seed, independent per axis, hence uncorrelated
  axes; scaled so that each axis has exactly the RMS asked for over the record).  The sum is
  differentiated term by term (no filtering, no FFT).

w(t) is a taper: a raised-cosine fade-in over [0, taper] and fade-out over
[duration - taper, duration], 1 in between, 0 outside [0, duration] (w, w', w'' continuous
when taper > 0).  The file keys are in `_signal_schema.py` (`ddts params --command-keys`).
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._commands import AbstractCommand, ExternalLoad, Pose
from ._signal_schema import AMP_KEYS, DEFAULTS, RMS_KEYS, band_lines


def _f(x) -> Array:
    return jnp.asarray(x, dtype=jnp.float64)


def taper_window(t, duration, taper):
    """(w, w', w'') of the raised-cosine taper at t (see the module docstring)."""
    T, tau = duration, taper
    on = tau > 0
    safe = jnp.where(on, tau, 1.0)
    k = jnp.pi / safe
    # distance into the fade: from the start or from the end, whichever is nearer
    rising = t < T / 2
    u = jnp.where(rising, t, T - t)
    sgn = jnp.where(rising, 1.0, -1.0)  # d u / d t
    in_fade = on & (u < tau)
    w = jnp.where(in_fade, 0.5 * (1 - jnp.cos(k * u)), 1.0)
    w1 = jnp.where(in_fade, 0.5 * k * jnp.sin(k * u) * sgn, 0.0)
    w2 = jnp.where(in_fade, 0.5 * k**2 * jnp.cos(k * u), 0.0)
    inside = (t >= 0) & (t <= T)
    return (jnp.where(inside, w, 0.0), jnp.where(inside, w1, 0.0),
            jnp.where(inside, w2, 0.0))  # fmt: skip


class ChirpCommand(AbstractCommand):
    """A swept sine on every axis with a nonzero `amplitude` (module docstring)."""

    x0: Pose
    amplitude: Pose
    f_start: Float[Array, ""]
    f_end: Float[Array, ""]
    duration: Float[Array, ""]
    taper: Float[Array, ""]
    external: ExternalLoad
    sweep: str = eqx.field(static=True, default="linear")

    @property
    def command_type(self) -> str:
        """Its `type` in a command file (`_commands.command_type_name`)."""
        return "chirp"

    def _phase(self, t):
        """(phi, phi', phi'') of the sweep at t in [0, T]."""
        f0, f1, T = self.f_start, self.f_end, self.duration
        if self.sweep == "linear":
            c = (f1 - f0) / T
            return 2 * jnp.pi * (f0 * t + 0.5 * c * t**2), 2 * jnp.pi * (f0 + c * t), \
                2 * jnp.pi * c
        r = jnp.log(f1 / f0) / T
        f = f0 * jnp.exp(r * t)
        return 2 * jnp.pi * (f - f0) / r, 2 * jnp.pi * f, 2 * jnp.pi * f * r

    def trajectory(self, t):
        tc = jnp.clip(t, 0.0, self.duration)
        ph, ph1, ph2 = self._phase(tc)
        s, c = jnp.sin(ph), jnp.cos(ph)
        s1, s2 = c * ph1, -s * ph1**2 + c * ph2
        w, w1, w2 = taper_window(t, self.duration, self.taper)
        a = self.amplitude
        return (self.x0 + a * (w * s), a * (w1 * s + w * s1),
                a * (w2 * s + 2 * w1 * s1 + w * s2))  # fmt: skip

    def instantaneous_frequency(self, t) -> np.ndarray:
        """The sweep's frequency at t (Hz; host side)."""
        return np.asarray(self._phase(jnp.clip(_f(t), 0.0, self.duration))[1]) / (2 * np.pi)


class SumOfSinesCommand(AbstractCommand):
    """x0 + w(t) sum_k (S_kj sin(w_k t) + C_kj cos(w_k t)) per axis j (module docstring).

    `frequency_hz` (n,), `sin_coef`, `cos_coef` (n, 6) = A cos(phi), A sin(phi) for
    A sin(w t + phi).  `signal_type` ("multisine", "random" or "sines") and `spec` (the
    file's keys, for saving and reporting) are static.
    """

    x0: Pose
    frequency_hz: Float[Array, " n"]
    sin_coef: Float[Array, "n 6"]
    cos_coef: Float[Array, "n 6"]
    duration: Float[Array, ""]
    taper: Float[Array, ""]
    external: ExternalLoad
    signal_type: str = eqx.field(static=True, default="sines")
    spec: tuple = eqx.field(static=True, default=())

    @property
    def command_type(self) -> str | None:
        """Its `type` in a command file (`_commands.command_type_name`); None for plain
        sines, which no command file describes."""
        return self.signal_type if self.signal_type in ("multisine", "random") else None

    def trajectory(self, t):
        om = 2 * jnp.pi * self.frequency_hz
        tc = jnp.clip(t, 0.0, self.duration)
        s, c = jnp.sin(om * tc), jnp.cos(om * tc)
        S, C = self.sin_coef, self.cos_coef
        y = s @ S + c @ C
        y1 = (om * c) @ S - (om * s) @ C
        y2 = -((om**2 * s) @ S + (om**2 * c) @ C)
        w, w1, w2 = taper_window(t, self.duration, self.taper)
        return self.x0 + w * y, w1 * y + w * y1, w2 * y + 2 * w1 * y1 + w * y2

    def amplitudes(self) -> np.ndarray:
        """Line amplitudes A (n, 6)."""
        return np.hypot(np.asarray(self.sin_coef), np.asarray(self.cos_coef))

    def rms(self) -> np.ndarray:
        """RMS per axis of the untapered signal (over its period), sqrt(sum A^2 / 2)."""
        return np.sqrt(0.5 * (self.amplitudes() ** 2).sum(axis=0))

    def crest_factor(self, samples_per_period: int = 40) -> np.ndarray:
        """Peak / RMS per axis of the untapered signal over one period 1/df (or over the
        duration when the lines have no common period inside it), evaluated on a grid of
        `samples_per_period` samples per period of the highest line; NaN for a silent
        axis."""
        f = np.asarray(self.frequency_hz)
        df = np.min(np.diff(f)) if f.size > 1 else f[0]
        span = min(1.0 / df, float(self.duration)) if f.size > 1 else 1.0 / f[0]
        t = np.arange(int(np.ceil(span * f.max() * samples_per_period))) / (
            f.max() * samples_per_period)
        arg = 2 * np.pi * np.outer(t, f)
        y = np.sin(arg) @ np.asarray(self.sin_coef) + np.cos(arg) @ np.asarray(self.cos_coef)
        rms = self.rms()
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(rms > 0, np.abs(y).max(axis=0) / rms, np.nan)

    def describe(self) -> str:
        """One line: type, lines, band, RMS and crest factor per axis."""
        f = np.asarray(self.frequency_hz)
        rms, cf = self.rms(), self.crest_factor()
        from ._signal_schema import POSE_NAMES

        parts = [f"{n} rms {r:.4g} crest {c:.3g}" for n, r, c in zip(POSE_NAMES, rms, cf)
                 if r > 0]  # fmt: skip
        return (f"{self.signal_type}: {f.size} lines {f.min():g} .. {f.max():g} Hz; "
                + ("; ".join(parts) or "all axes silent"))  # fmt: skip


def _slope_amplitudes(f: np.ndarray, slope_db_per_decade: float) -> np.ndarray:
    return (f / f[0]) ** (slope_db_per_decade / 20.0)


def schroeder_phases(amplitudes: np.ndarray) -> np.ndarray:
    """Schroeder's low-crest-factor phases for line amplitudes A_k (any spectrum):
    phi_k = -2 pi sum_{l < k} (k - l) p_l, p_l = A_l^2 / sum A^2 (Schroeder 1970, eq 11);
    for a flat spectrum phi_k = -pi k (k - 1) / n."""
    p = amplitudes**2 / np.sum(amplitudes**2)
    k = np.arange(1, p.size + 1)
    return np.array([-2 * np.pi * np.sum((kk - k[: kk - 1]) * p[: kk - 1]) for kk in k])


def _scaled(amp: np.ndarray, phase: np.ndarray, rms: np.ndarray) -> tuple[np.ndarray, ...]:
    """(sin_coef, cos_coef) of A sin(w t + phi) with each axis scaled to `rms`."""
    now = np.sqrt(0.5 * (amp**2).sum(axis=0))
    amp = amp * np.where(now > 0, rms / np.where(now > 0, now, 1.0), 0.0)
    return amp * np.cos(phase), amp * np.sin(phase)


def _external(external):
    return external if external is not None else ExternalLoad.none()


def chirp(x0, amplitude, f_start: float, f_end: float, duration: float, *, taper: float = 0.0,
          sweep: str = "linear", external: ExternalLoad | None = None) -> ChirpCommand:
    """A linear or logarithmic chirp (`ChirpCommand`); `amplitude` (6,) per axis, m or rad."""
    if sweep not in ("linear", "log"):
        raise ValueError(f"sweep must be 'linear' or 'log', got {sweep!r}")
    return ChirpCommand(x0=_f(x0), amplitude=_f(amplitude), f_start=_f(f_start),
                        f_end=_f(f_end), duration=_f(duration), taper=_f(taper),
                        external=_external(external), sweep=sweep)  # fmt: skip


def multisine(x0, rms, f_start: float, f_end: float, df: float, duration: float, *,
              phases: str = "schroeder", seed: int = 0, slope: float = 0.0,
              taper: float = 0.0, external: ExternalLoad | None = None) -> SumOfSinesCommand:
    """A multisine: lines k df in [f_start, f_end] (Hz), amplitude spectrum sloped by
    `slope` dB/decade (0: flat), `phases` "schroeder" (the same on every axis) or "random"
    (uniform, independent per axis, `numpy.random.RandomState(seed)`), scaled to `rms`
    (6,) per axis; periodic with period 1/df."""
    f = band_lines(f_start, f_end, df)
    A = np.repeat(_slope_amplitudes(f, slope)[:, None], 6, axis=1)
    if phases == "schroeder":
        ph = np.repeat(schroeder_phases(A[:, 0])[:, None], 6, axis=1)
    elif phases == "random":
        ph = np.random.RandomState(int(seed)).uniform(0.0, 2 * np.pi, size=(f.size, 6))
    else:
        raise ValueError(f"phases must be 'schroeder' or 'random', got {phases!r}")
    S, C = _scaled(A, ph, np.asarray(rms, dtype=float))
    spec = (("f_start", f_start), ("f_end", f_end), ("df", df), ("duration", duration),
            ("phases", phases), ("seed", int(seed)), ("slope", slope), ("taper", taper),
            *zip(RMS_KEYS, map(float, np.asarray(rms, dtype=float))))  # fmt: skip
    return SumOfSinesCommand(x0=_f(x0), frequency_hz=_f(f), sin_coef=_f(S), cos_coef=_f(C),
                             duration=_f(duration), taper=_f(taper),
                             external=_external(external), signal_type="multisine",
                             spec=spec)  # fmt: skip


def band_limited_random(x0, rms, f_start: float, f_end: float, duration: float, seed: int, *,
                        df: float | None = None, slope: float = 0.0, taper: float = 0.0,
                        external: ExternalLoad | None = None) -> SumOfSinesCommand:
    """Band-limited Gaussian random motion: lines k df in [f_start, f_end] (df default
    1/duration: the record does not repeat), coefficients complex Gaussian from
    `numpy.random.RandomState(seed)` (Rayleigh amplitudes, uniform phases), independent per
    axis, the amplitude spectrum sloped by `slope` dB/decade, each axis scaled to `rms` (6,)
    (exact over the record when duration is a multiple of 1/df, before the taper)."""
    df = 1.0 / duration if df is None else df
    f = band_lines(f_start, f_end, df)
    z = np.random.RandomState(int(seed)).standard_normal(size=(2, f.size, 6))
    coef = (z[0] + 1j * z[1]) * _slope_amplitudes(f, slope)[:, None]
    S, C = _scaled(np.abs(coef), np.angle(coef), np.asarray(rms, dtype=float))
    spec = (("f_start", f_start), ("f_end", f_end), ("df", df), ("duration", duration),
            ("seed", int(seed)), ("slope", slope), ("taper", taper),
            *zip(RMS_KEYS, map(float, np.asarray(rms, dtype=float))))  # fmt: skip
    return SumOfSinesCommand(x0=_f(x0), frequency_hz=_f(f), sin_coef=_f(S), cos_coef=_f(C),
                             duration=_f(duration), taper=_f(taper),
                             external=_external(external), signal_type="random",
                             spec=spec)  # fmt: skip


def signal_from_values(kind: str, x0, values: dict[str, Any],
                       external: ExternalLoad | None = None) -> AbstractCommand:
    """The command of a checked signal file (`_signal_schema.check_signal` values)."""
    v = {**DEFAULTS, **values}
    common = dict(taper=v["taper"], external=external)
    if kind == "chirp":
        return chirp(x0, [v[k] for k in AMP_KEYS], v["f_start"], v["f_end"], v["duration"],
                     sweep=v["sweep"], **common)  # fmt: skip
    rms = [v[k] for k in RMS_KEYS]
    if kind == "multisine":
        return multisine(x0, rms, v["f_start"], v["f_end"], v["df"], v["duration"],
                         phases=v["phases"], seed=v["seed"], slope=v["slope"], **common)
    if kind == "random":
        return band_limited_random(x0, rms, v["f_start"], v["f_end"], v["duration"],
                                   v["seed"], df=v["df"], slope=v["slope"], **common)
    raise ValueError(f"unknown signal type {kind!r}")


def signal_to_values(command: AbstractCommand) -> dict[str, Any]:
    """The file keys of a signal command (inverse of `signal_from_values`)."""
    if isinstance(command, ChirpCommand):
        out = {"f_start": float(command.f_start), "f_end": float(command.f_end),
               "duration": float(command.duration), "taper": float(command.taper),
               "sweep": command.sweep}  # fmt: skip
        out.update(zip(AMP_KEYS, np.asarray(command.amplitude, dtype=float).tolist()))
        return out
    if isinstance(command, SumOfSinesCommand) and command.spec:
        return {k: (v if isinstance(v, str) else (int(v) if k == "seed" else float(v)))
                for k, v in command.spec}  # fmt: skip
    raise ValueError("this command has no signal-file form (a sum of sines built by hand)")

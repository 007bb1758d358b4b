"""The keys and checks of the test-signal command types (`chirp`, `multisine`, `random`).

Plain Python and NumPy (no JAX), like `_schema.py`, which merges these keys into the
command-file schema (`ddts params --command-keys` lists them).  The signals themselves are in
`_signals.py`.  Each signal is fixed by its file alone: the random phases and amplitudes
come from `numpy.random.RandomState(seed)`, whose streams NumPy keeps frozen across versions
(NEP 19).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from .._errors import ParameterError

POSE_NAMES = ("x_I", "y_I", "z_I", "theta", "psi", "phi")
POSE_UNITS = ("m", "m", "m", "rad", "rad", "rad")
AMP_KEYS = tuple(f"amp_{n}" for n in POSE_NAMES)
RMS_KEYS = tuple(f"rms_{n}" for n in POSE_NAMES)
SIGNAL_TYPES = ("chirp", "multisine", "random")

#: the most sinusoids a multisine or random command may hold (each costs a sine and a
#: cosine per evaluation of the vector field)
MAX_LINES = 20000


class SignalKey(NamedTuple):
    unit: str
    meaning: str
    shape: tuple[int, ...] = ()


SIGNAL_KEYS: dict[str, SignalKey] = {
    "f_start": SignalKey("Hz", "chirp: start frequency; multisine, random: lower band edge"),
    "f_end": SignalKey("Hz", "chirp: end frequency; multisine, random: upper band edge"),
    "duration": SignalKey("s", "chirp, multisine, random: length of the signal (the pose is "
                               "held at the centre after it)"),
    "taper": SignalKey("s", "chirp, multisine, random: raised-cosine fade-in and fade-out "
                            "length at each end (0: none; default 0)"),
    "sweep": SignalKey("-", 'chirp: "linear" (default) or "log" (exponential) frequency sweep'),
    "df": SignalKey("Hz", "multisine: frequency resolution (lines at k df in the band, period "
                          "1/df); random: line spacing (default 1/duration)"),
    "phases": SignalKey("-", 'multisine: "schroeder" (default; the same on every axis) or '
                             '"random" (independent per axis, from seed)'),
    "seed": SignalKey("-", "multisine (random phases), random: integer seed of "
                           "numpy.random.RandomState (0 <= seed < 2**32)"),
    "slope": SignalKey("dB/decade", "multisine, random: slope of the amplitude spectrum "
                                    "(0: flat, default; -20: constant velocity; -40: constant "
                                    "acceleration)"),
    **{k: SignalKey(u, f"chirp: amplitude of {n}")
       for k, n, u in zip(AMP_KEYS, POSE_NAMES, POSE_UNITS)},
    **{k: SignalKey(u, f"multisine, random: RMS of {n} (default 0)")
       for k, n, u in zip(RMS_KEYS, POSE_NAMES, POSE_UNITS)},
}  # fmt: skip

#: string-valued keys and their choices (the first is the default)
STRING_CHOICES: dict[str, tuple[str, ...]] = {
    "sweep": ("linear", "log"),
    "phases": ("schroeder", "random"),
}

SIGNAL_REQUIRED: dict[str, tuple[str, ...]] = {
    "chirp": ("f_start", "f_end", "duration"),
    "multisine": ("f_start", "f_end", "df", "duration"),
    "random": ("f_start", "f_end", "duration", "seed"),
}

#: defaults of the optional keys
DEFAULTS: dict[str, Any] = {
    "taper": 0.0, "sweep": "linear", "phases": "schroeder", "slope": 0.0, "seed": 0.0,
    **{k: 0.0 for k in AMP_KEYS + RMS_KEYS},
}  # fmt: skip


def band_lines(f_start: float, f_end: float, df: float) -> np.ndarray:
    """The frequencies k df (k a positive integer) within [f_start, f_end], Hz."""
    k0 = int(np.ceil(f_start / df - 1e-9))
    k1 = int(np.floor(f_end / df + 1e-9))
    return df * np.arange(max(k0, 1), k1 + 1, dtype=np.float64)


def check_signal(source: str, kind: str, cmd: dict[str, Any], num: dict[str, float]
                 ) -> dict[str, Any]:  # fmt: skip
    """Range checks of a signal command's values; returns every signal key's value (the
    defaults filled in).  Raises `ParameterError` naming file, key and value."""
    out: dict[str, Any] = dict(DEFAULTS)
    for key, choices in STRING_CHOICES.items():
        if key in cmd:
            if cmd[key] not in choices:
                options = ", ".join(repr(c) for c in choices)
                raise ParameterError(source, f"command.{key}", cmd[key],
                                     f"must be one of {options}")  # fmt: skip
            out[key] = cmd[key]
    out.update({k: v for k, v in num.items() if k in SIGNAL_KEYS})

    def bad(key, what):
        return ParameterError(source, f"command.{key}", out[key], what)

    if not out["f_start"] > 0:
        raise bad("f_start", "must be positive")
    if not out["f_end"] > out["f_start"]:
        raise bad("f_end", f"must exceed command.f_start = {out['f_start']:g} Hz")
    if not out["duration"] > 0:
        raise bad("duration", "must be positive")
    if not 0 <= out["taper"] <= out["duration"] / 2:
        raise bad("taper", f"must be in [0, duration/2 = {out['duration'] / 2:g}] s")
    for key in AMP_KEYS + RMS_KEYS:
        if out[key] < 0:
            raise bad(key, "must not be negative")
    seed = out["seed"]
    if not (float(seed).is_integer() and 0 <= seed < 2**32):
        raise bad("seed", "must be an integer in [0, 2**32)")
    out["seed"] = int(seed)
    if kind in ("multisine", "random"):
        if kind == "random" and "df" not in num:
            out["df"] = 1.0 / out["duration"]
        if not out["df"] > 0:
            raise bad("df", "must be positive")
        n = band_lines(out["f_start"], out["f_end"], out["df"]).size
        if n == 0:
            raise bad("df", f"no line k df in the band [{out['f_start']:g}, "
                            f"{out['f_end']:g}] Hz")  # fmt: skip
        if n > MAX_LINES:
            raise bad("df", f"gives {n} lines in the band; at most {MAX_LINES}")
    return out

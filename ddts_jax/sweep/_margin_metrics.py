"""Loop-margin metrics of a sweep (opt-in: `SweepSpec(margins=True)`, `ddts sweep --margins`).

Per sample, the stability margins of the six actuator servo loops broken at the valve
command (`analysis.loop_margins`, the same linearisation as `ddts modes --margins`: the
sample's own facility linearised at the closed-loop equilibrium of the command frozen at
t0 = 0, the coulomb friction band as the facility has it, i.e. `friction_band=True` with
the sample's F_f), reduced to the smallest over the six actuators:

- `min_gain_margin_alone`, `min_phase_margin_alone`: the `alone` loops (every other loop
  broken too: the actuator's own servo loop);
- `min_gain_margin_others_closed`, `min_phase_margin_others_closed`: the `others_closed`
  loops (the other five servos working: the loop an actuator sees through the table);
- `min_gain_margin`, `min_phase_margin`: the smallest over both loops and the six actuators.

Gain margins are factors (1 / |L| at the phase crossover; inf where the phase never crosses
-180 degrees; in dB: 20 log10), phase margins degrees (inf where |L| never crosses 1).

They need a linearisation and python-control per sample, on the host: `ChunkRunner.run`
calls `chunk_margins` right after the chunk's compiled solve, in the worker that ran it.
The compiled chunk function is the same with or without margins.  A sample that failed
(status not ok) or was not simulated gets NaN, as for the other metrics; so does one whose
commanded pose at t0 lies outside the stroke (no linearisation: `linearize` raises).
"""

from __future__ import annotations

import numpy as np

#: the margin columns, in column order (after the built-in and user metrics)
MARGIN_METRICS: tuple[str, ...] = (
    "min_gain_margin",
    "min_phase_margin",
    "min_gain_margin_alone",
    "min_phase_margin_alone",
    "min_gain_margin_others_closed",
    "min_phase_margin_others_closed",
)
#: display (and SI: the same) units: gain margins are factors, phase margins degrees
MARGIN_DISPLAY: dict[str, tuple[str, float]] = {
    name: (("-" if "gain" in name else "deg"), 1.0) for name in MARGIN_METRICS
}
MARGIN_SI_UNITS: dict[str, str] = {name: unit for name, (unit, _) in MARGIN_DISPLAY.items()}


def margin_columns(spec) -> tuple[str, ...]:
    """The margin columns of a sweep definition (none unless `spec.margins`)."""
    return MARGIN_METRICS if getattr(spec, "margins", False) else ()


def missing_package() -> str | None:
    """The one-line reason the margins cannot be computed (python-control missing), or
    None; `SweepSpec` raises it as a `SweepError` (exit 2 in the CLI) before any work."""
    from ..analysis._margins import _need_control

    try:
        _need_control()
    except ImportError as err:
        return str(err)
    return None


def reduce_margins(rows) -> np.ndarray:
    """The six `MARGIN_METRICS` values from `loop_margins`' rows (both loops, six actuators)."""
    out = []
    for loops in (("alone", "others_closed"), ("alone",), ("others_closed",)):
        sel = [r for r in rows if r.loop in loops]
        out += [min(r.gain_margin for r in sel), min(r.phase_margin_deg for r in sel)]
    return np.asarray(out, dtype=np.float64)


def sample_margins(params, command, keys, values) -> np.ndarray:
    """The margin metrics of one sample: `params` with `keys` set to `values`."""
    from ..analysis._margins import loop_margins
    from ..model._params import set_value

    p = params
    for key, v in zip(keys, values):
        p = set_value(p, key, float(v))
    try:
        rows, _ = loop_margins(p, command, 0.0, friction_band=True)
    except (ValueError, np.linalg.LinAlgError):  # pose outside the stroke, singular model
        return np.full(len(MARGIN_METRICS), np.nan)
    return reduce_margins(rows)


def chunk_margins(spec, params, command, values: np.ndarray, codes: np.ndarray) -> np.ndarray:
    """(rows, `len(MARGIN_METRICS)`) margins of a chunk's samples; NaN where the sample's
    status code is not ok (failed or not simulated)."""
    from ..solving._status import Status

    out = np.full((len(values), len(MARGIN_METRICS)), np.nan)
    for i, row in enumerate(np.asarray(values, dtype=np.float64)):
        if int(codes[i]) == Status.OK:
            out[i] = sample_margins(params, command, spec.keys, row)
    return out

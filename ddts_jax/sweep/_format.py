"""Display units of the sweep metrics (for the summary table and the plot; host side)."""

from __future__ import annotations

from .._units import param_unit
from ..model._commands import POSE_NAMES
from ._margin_metrics import MARGIN_DISPLAY, MARGIN_SI_UNITS

_LENGTH = ("mm", 1e3)
_ANGLE = ("mrad", 1e3)

#: metric -> (display unit, factor from the SI value in the Parquet file)
METRIC_DISPLAY: dict[str, tuple[str, float]] = {
    "max_leg_error": _LENGTH,
    "rms_leg_error": _LENGTH,
    **{f"max_pose_error_{n}": (_LENGTH if n in ("x_I", "y_I", "z_I") else _ANGLE)
       for n in POSE_NAMES},
    "max_abs_dp": ("MPa", 1e-6),
    "min_stroke_margin": _LENGTH,
    "max_bending": ("um", 1e6),
    "n_steps": ("-", 1.0),
    "t_end": ("s", 1.0),
    "error_estimate": ("um", 1e6),
    **MARGIN_DISPLAY,
}  # fmt: skip

#: SI units of the metrics as stored
METRIC_SI_UNITS: dict[str, str] = {
    "max_leg_error": "m", "rms_leg_error": "m",
    **{f"max_pose_error_{n}": ("m" if n in ("x_I", "y_I", "z_I") else "rad") for n in POSE_NAMES},
    "max_abs_dp": "Pa", "min_stroke_margin": "m", "max_bending": "m", "n_steps": "-",
    "t_end": "s", "error_estimate": "m", **MARGIN_SI_UNITS,
}  # fmt: skip

#: the metrics the sweep figure shows by default (the ones a tolerance study reads first)
PLOT_METRICS: tuple[str, ...] = ("max_leg_error", "rms_leg_error", "max_abs_dp",
                                 "min_stroke_margin")  # fmt: skip


def metric_display(name: str) -> tuple[str, float]:
    """(display unit, factor) of a metric column: `max_leg_error` -> ("mm", 1e3); a gradient
    `d_rms_leg_error/d_hydraulics.beta_e` -> ("mm/Pa", 1e3); user metrics ("", 1)."""
    if name.startswith("d_") and "/d_" in name:
        metric, key = name[2:].split("/d_", 1)
        unit, f = METRIC_DISPLAY.get(metric, ("", 1.0))
        ku = param_unit(key)
        return (f"{unit}/({ku})" if " " in ku or "/" in ku else f"{unit}/{ku}") if ku else unit, f
    return METRIC_DISPLAY.get(name, ("", 1.0))


def metric_label(name: str) -> str:
    unit, _ = metric_display(name)
    return f"{name} [{unit}]" if unit else name

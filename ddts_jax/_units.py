"""Units of parameter keys and output quantities, and number formatting for printed tables.

`param_unit(key)` gives the SI unit of a parameter key from the parameter schema
(`_schema.NUMERIC_KEYS` / `OPTIONAL_KEYS`).  `format_value` prints
a number with its unit; `format_with_error` chooses the significant digits of an estimate
from its standard error, so that an estimate, its error and its interval show the digits
that differ.
"""

from __future__ import annotations

import math


def param_unit(key: str) -> str:
    """The SI unit of a dotted parameter key (`"hydraulics.beta_e"` -> `"Pa"`), from the
    parameter schema (`_schema.NUMERIC_KEYS` / `OPTIONAL_KEYS`); `""` if unknown."""
    from .model._schema import NUMERIC_KEYS, OPTIONAL_KEYS

    section, _, name = key.partition(".")
    for table in (NUMERIC_KEYS, OPTIONAL_KEYS):
        entry = table.get(section, {}).get(name)
        if entry is not None:
            return entry.unit
    return ""


def _unit(unit: str) -> str:
    return "" if unit in ("", "-") else f" {unit}"


def _sig(x: float, digits: int) -> str:
    """`x` with `digits` significant digits (trailing zeros kept): fixed notation for
    1e-4 <= |x| < 10^max(digits, 4), else scientific."""
    if not math.isfinite(x):
        return str(x)
    if x == 0:
        return "0"
    e = math.floor(math.log10(abs(float(f"{x:.{digits - 1}e}"))))  # after rounding
    if -4 <= e < max(digits, 4):
        return f"{x:.{max(digits - 1 - e, 0)}f}"
    return f"{x:.{digits - 1}e}"


def format_value(x: float, unit: str = "", digits: int = 4) -> str:
    """`x` with `digits` significant digits and its unit, e.g. `7.000e+08 Pa`,
    `2.500e-10 m^3/(s Pa)`, `0.4000 m`; `nan` / `inf` as such."""
    return f"{_sig(float(x), int(digits))}{_unit(unit)}"


def significant_digits(value: float, error: float, *, error_digits: int = 2) -> int:
    """Significant digits that show `value` down to the decimal place of the
    `error_digits`-th significant digit of `error` (at least `error_digits`, at most 15)."""
    value, error = abs(float(value)), abs(float(error))
    if not (math.isfinite(error) and error > 0 and math.isfinite(value) and value > 0):
        return 4
    last = math.floor(math.log10(error)) - (error_digits - 1)  # decimal place of the last digit
    return max(error_digits, min(15, math.floor(math.log10(value)) - last + 1))


def format_with_error(value: float, error: float, low: float | None = None,
                      high: float | None = None, unit: str = "") -> str:
    """`value +- error unit (95 %: low .. high unit)` with the digits chosen from the error:
    the error with two significant digits, the value and the interval ends down to the
    same decimal place (so `7.7e+08 .. 7.7e+08` becomes `7.6988e+08 .. 7.7035e+08`)."""
    d = significant_digits(value, error)
    last = None
    if math.isfinite(error) and error > 0:
        last = math.floor(math.log10(abs(error))) - 1

    def same_place(x):
        if x is None or not math.isfinite(x) or x == 0 or last is None:
            return format_value(x if x is not None else float("nan"), "", d)
        return format_value(x, "", max(2, min(15, math.floor(math.log10(abs(x))) - last + 1)))

    text = f"{format_value(value, '', d)} +- {format_value(error, '', 2)}{_unit(unit)}"
    if low is not None and high is not None:
        text += f" (95 %: {same_place(low)} .. {same_place(high)}{_unit(unit)})"
    return text

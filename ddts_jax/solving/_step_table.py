"""The measured fixed-step table: which step of `fixed_step_batch` keeps the leg lengths
within a given error.  Plain Python (no JAX), so that the command line can check
`ddts sweep --accuracy` before it imports JAX; `_fixed_batch` re-exports both names.
"""

from __future__ import annotations

import math

__all__ = ["STEP_TABLE", "step_for_accuracy"]

#: method -> {dt (s): worst leg-length error over 10 s (m)}; filled from
#: benchmarks/matched_accuracy.json (see there for the run; tests/test_fast_batch.py checks
#: that this table is that file's measurement, rounded to 3 digits).
STEP_TABLE: dict[str, dict[float, float]] = {
    'rk4': {0.0036: 9.4e-07, 0.004: 1.51e-06, 0.0045: float("inf")},  # 4.5 ms: unstable
    'tsit5': {0.004: 1.14e-07, 0.005: 5.22e-07, 0.0055: 9.61e-07},
}


def step_for_accuracy(accuracy: float, method: str = "tsit5",
                      table: dict | None = None) -> float:  # fmt: skip
    """The largest step of `STEP_TABLE` (measured for the reference facility and the default
    sine command, 10 s, leg lengths against a tight reference:
    benchmarks/matched_accuracy.json) whose error is at most `accuracy` (m).

    Raises `ValueError` when `accuracy` is not a positive number or no measured step
    reaches it."""
    table = STEP_TABLE if table is None else table
    if method not in table:
        raise ValueError(f"no measured steps for method {method!r} (have {', '.join(table)})")
    try:
        accuracy = float(accuracy)
    except (TypeError, ValueError):
        raise ValueError(f"accuracy must be a number of metres, got {accuracy!r}") from None
    if not (math.isfinite(accuracy) and accuracy > 0):
        raise ValueError(f"accuracy must be a positive number of metres, got {accuracy!r}")
    rows = sorted(table[method].items())
    ok = [dt for dt, err in rows if err <= accuracy]
    if not ok:
        raise ValueError(f"no measured step of {method!r} reaches {accuracy:g} m "
                         f"(best {min(e for _, e in rows):g} m)")  # fmt: skip
    return max(ok)

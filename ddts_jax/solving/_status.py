"""`Status`: the one enumeration of how a simulation ended (like `diffrax.RESULTS`).

`Solution.status` is an int32 array (one value per member under `vmap` or in
`simulate_batch`) whose values are `Status` members; `Status(code).message` is the text
that `Solution.reason()`, the sweep's `status` column and the command line print.  The
sweep's Parquet files store that text (docs/sweep.md), so the messages are part of the file
format: change them only with a note there.

| member | value | message |
|---|---|---|
| `OK` | 0 | ok |
| `SOLVER` | 1 | solver failure |
| `NONFINITE` | 2 | non-finite state |
| `STROKE` | 3 | stroke limit exceeded |
| `INVALID_PARAMS` | 4 | invalid parameters |
| `MAX_STEPS` | 5 | solver failure (max_steps reached) |

Values 0-3 are those `Solution.status` always had.  `MAX_STEPS` used to be reported as
`SOLVER` (1) with diffrax's `max_steps_reached` beside it, and `INVALID_PARAMS` existed
only in the sweep (as 10); both are now statuses of their own.
"""

from __future__ import annotations

import enum

import diffrax
import jax.numpy as jnp

__all__ = ["Status"]


class Status(enum.IntEnum):
    """How a simulation ended (values of `Solution.status`)."""

    OK = 0
    SOLVER = 1
    NONFINITE = 2
    STROKE = 3
    INVALID_PARAMS = 4
    MAX_STEPS = 5

    @property
    def message(self) -> str:
        return _MESSAGES[self]

    @classmethod
    def text(cls, code, detail: str = "") -> str:
        """The message of status `code` (an int or a 0-d array), with `detail` after a colon."""
        msg = cls(int(code)).message
        return f"{msg}: {detail}" if detail else msg


_MESSAGES = {
    Status.OK: "ok",
    Status.SOLVER: "solver failure",
    Status.NONFINITE: "non-finite state",
    Status.STROKE: "stroke limit exceeded",
    Status.INVALID_PARAMS: "invalid parameters",
    Status.MAX_STEPS: "solver failure (max_steps reached)",
}


def from_diffrax(result) -> jnp.ndarray:
    """The `Status` of a diffrax solve that was not stopped by one of our events (traceable):
    OK, MAX_STEPS, or SOLVER for any other diffrax failure."""
    return jnp.where(
        result == diffrax.RESULTS.successful,
        Status.OK,
        jnp.where(result == diffrax.RESULTS.max_steps_reached, Status.MAX_STEPS, Status.SOLVER),
    ).astype(jnp.int32)

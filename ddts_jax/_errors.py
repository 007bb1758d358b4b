"""Exceptions of ddts_jax.

Three tiers, as in diffrax/equinox: structure mistakes raise `ValueError` at trace time;
bad values at the file boundary raise `InputError` subclasses (one line, naming file, key and
value; the command line turns them into exit status 2); a failed simulation is data in
`Solution.status`, and raises `SimulationError` only when asked to (`throw=True`).
"""

from __future__ import annotations

from typing import Any


class InputError(ValueError):
    """Bad input at the file or command-line boundary (exit status 2 in the CLI)."""


class ParameterError(InputError):
    """A parameter or command file (or mapping) has a bad section, key or value."""

    def __init__(self, source: str, key: str | None, value: Any, what: str):
        self.source, self.key, self.value, self.what = source, key, value, what
        where = f"{source}: " if source else ""
        if key is None:
            msg = f"{where}{what}"
        elif value is None:
            msg = f"{where}{key}: {what}"
        else:
            msg = f"{where}{key} = {_short(value)}: {what}"
        super().__init__(msg)


class SimulationError(RuntimeError):
    """A simulation failed (solver failure, non-finite state, stroke limit); exit 1 in the CLI."""

    def __init__(self, reason: str, t: float | None = None):
        self.reason, self.t = reason, t
        super().__init__(reason if t is None else f"{reason} at t = {t:.6g} s")


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def one_line(err: BaseException) -> str:
    """An exception's message folded onto one line (at most 200 characters)."""
    text = " ".join(str(err).split()) or type(err).__name__
    return text if len(text) <= 200 else text[:197] + "..."

"""Exceptions of ddts_jax.

Three tiers, as in diffrax/equinox: structure mistakes raise `ValueError` at trace time;
bad values at the file boundary raise `InputError` subclasses (one line, naming file, key and
value; the command line turns them into exit status 2); a failed simulation is data in
`Solution.status`, and raises `SimulationError` only when asked to (`throw=True`).
"""

from __future__ import annotations

from typing import Any

_NO_VALUE = object()


class InputError(ValueError):
    """Bad input at the file or command-line boundary (exit status 2 in the CLI).

    Raised for a bad Python argument, it names it: `InputError(argument="chunk", value=0,
    what="must be a positive integer")` reads "chunk = 0: must be a positive integer", and
    the command line shows the flag instead ("--chunk 0: ..."; `cli_message`).
    """

    argument: str | None = None

    def __init__(self, *args: Any, argument: str | None = None, value: Any = _NO_VALUE,
                 what: str | None = None):  # fmt: skip
        if argument is not None:
            self.argument, self.value, self.what = argument, value, what or "invalid"
            shown = argument if value is _NO_VALUE else f"{argument} = {_short(value)}"
            args = (f"{shown}: {self.what}",)
        super().__init__(*args)

    def cli_message(self, flags: dict[str, str] | None = None) -> str:
        """The message with the argument named by its command-line flag (`--max-steps` for
        `max_steps`, or `flags[argument]`)."""
        if self.argument is None:
            return str(self)
        flag = (flags or {}).get(self.argument, "--" + self.argument.replace("_", "-"))
        shown = flag if self.value is _NO_VALUE else f"{flag} {self.value}"
        return f"{shown}: {self.what}"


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

"""What every `ddts` verb shares: exit statuses, bad input, argument types, the `--params` /
`--command` options, output-path checks and all-or-nothing writing.

This module imports neither JAX nor the library at import time, so that `--help` and every
argument or file error answer at once (the verbs import the library inside their `run`).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

#: figure formats accepted by every `--plot`: `plots.FIGURE_SUFFIXES`, repeated here so that
#: checking a path needs no matplotlib (tests/test_plots_and_tables.py checks they agree)
PLOT_SUFFIXES = (".png", ".pdf", ".svg")


class BadInput(Exception):
    """Bad command-line input (exit status 2); the message is printed as one line."""


class Parser(argparse.ArgumentParser):
    """argparse prints the usage and exits on a bad argument; this raises one line instead."""

    def error(self, message: str):
        raise BadInput(message)


class Subcommand(NamedTuple):
    """One verb: `add_arguments(parser)` declares its options (no heavy imports there),
    `run(args) -> exit status` does the work.  `single_kernel_loops`: the verb takes no
    reverse-mode derivative through a solve (forward simulation, forward-mode Jacobians), so
    its solver loops may be compiled as one XLA kernel (`_workers.py`); a function of the
    parsed arguments where that depends on an option (`ddts identify --optimizer adam`
    differentiates in reverse mode)."""

    name: str
    help: str
    description: str
    epilog: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]
    single_kernel_loops: bool | Callable[[argparse.Namespace], bool] = False

    def loops_for(self, args: argparse.Namespace) -> bool:
        """Whether this run of the verb gets single-kernel loops."""
        f = self.single_kernel_loops
        return bool(f(args) if callable(f) else f)


def fail(message: str) -> None:
    """Print `ddts: message` on stderr, folded onto one line."""
    print(f"ddts: {' '.join(message.split())}", file=sys.stderr)


def say(message: str) -> None:
    """A progress line on stderr ("compiling ...", "solving ..."), flushed at once."""
    print(f"ddts: {message}", file=sys.stderr, flush=True)


# --- argument types ----------------------------------------------------------------------


def positive_float(unit: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number of {unit}, got {text!r}") from None
        if not (math.isfinite(value) and value > 0):
            raise argparse.ArgumentTypeError(f"must be a positive number of {unit}, got {text!r}")
        return value

    parse.__name__ = f"positive number of {unit}"
    return parse


def non_negative_float(unit: str) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number of {unit}, got {text!r}") from None
        if not (math.isfinite(value) and value >= 0):
            raise argparse.ArgumentTypeError(
                f"must be a non-negative number of {unit}, got {text!r}"
            )
        return value

    parse.__name__ = f"non-negative number of {unit}"
    return parse


def positive_int(what: str) -> Callable[[str], int]:
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer, got {text!r}") from None
        if value < 1:
            raise argparse.ArgumentTypeError(f"{what} must be at least 1, got {text!r}")
        return value

    parse.__name__ = what
    return parse


def finite_float(text: str, what: str) -> float:
    """`float(text)` or `BadInput` naming `what`."""
    try:
        value = float(text)
    except ValueError:
        raise BadInput(f"{what}: expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise BadInput(f"{what}: must be finite, got {text!r}")
    return value


# --- --params / --command ----------------------------------------------------------------


def add_params_command(parser: argparse.ArgumentParser, *, command_help: str | None = None,
                       command: bool = True) -> None:  # fmt: skip
    """The `--params FILE` and (unless `command=False`) `--command FILE` options."""
    parser.add_argument(
        "--params", metavar="FILE", type=Path, default=None,
        help="facility parameter file (TOML, format of ddts_reference.toml; 'ddts params' "
             "lists the keys); default: the embedded reference facility",
    )  # fmt: skip
    if command:
        parser.add_argument(
            "--command", metavar="FILE", type=Path, default=None,
            help=command_help or "table command file (TOML, format of command_sine.toml); "
                                 "default: the embedded sine command",
        )  # fmt: skip


def check_params_command(args: argparse.Namespace) -> None:
    """Check the `--params` and `--command` files without importing JAX (a bad file is an
    `InputError` naming file, key and value: exit 2, before any compile)."""
    from ..model import check_command_file, check_params_file

    if getattr(args, "params", None) is not None:
        check_params_file(args.params)
    commands = getattr(args, "command", None)
    for path in commands if isinstance(commands, list) else [commands]:
        if path is not None:
            check_command_file(path)


def check_keys(keys, flag: str) -> None:
    """Unknown dotted parameter keys (`--vary`, `--fit`) are bad input, with a suggestion."""
    from ..model import split_key

    for key in keys:
        try:
            split_key(key)
        except KeyError as err:
            raise BadInput(f"{flag} {key}: {err.args[0]}") from None


def start_library() -> None:
    """Before the library's first array (after every argument and file check that needs no
    JAX): JAX's 64-bit mode (the model needs float64; the `ddts` process has it from its
    environment already) and the persistent compilation cache on (README, "Time to first
    result"), so that even the small eager operations load from it."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from ..runtime import CLI_MIN_COMPILE_TIME_S, enable_compilation_cache

    enable_compilation_cache(min_compile_time_s=CLI_MIN_COMPILE_TIME_S)


def load_params_command(args: argparse.Namespace) -> tuple[Any, Any]:
    """(params, command) from `--params` / `--command` (the embedded defaults without)."""
    check_params_command(args)
    start_library()
    from ..io import load_command, load_params

    return load_params(args.params), load_command(getattr(args, "command", None))


def source_name(path: Path | None, default: str) -> str:
    return f"{default} (embedded)" if path is None else path.stem


# --- outputs -----------------------------------------------------------------------------


def check_output_path(path: Path, what: str, suffixes: Sequence[str]) -> None:
    """Raise `BadInput` unless `path` has a known suffix and a writable existing folder."""
    if path.suffix.lower() not in suffixes:
        got = f"suffix {path.suffix!r}" if path.suffix else "no suffix"
        raise BadInput(f"{what} {path}: unknown format ({got}; use one of {', '.join(suffixes)})")
    folder = path.parent
    if not folder.is_dir():
        what_is = "is not a folder" if folder.exists() else "does not exist"
        raise BadInput(f"{what} {path}: folder {str(folder)!r} {what_is}")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise BadInput(f"{what} {path}: folder {str(folder)!r} is not writable")
    if path.is_dir():
        raise BadInput(f"{what} {path}: is a directory")


def check_outputs(*outputs: tuple[Path | None, str, Sequence[str]]) -> None:
    """`check_output_path` for each `(path, what, suffixes)` whose path is given."""
    for path, what, suffixes in outputs:
        if path is not None:
            check_output_path(path, what, suffixes)


#: an output: its path and a function that writes it atomically to that path
Output = tuple[Path, Callable[[Path], None]]


def bytes_writer(data: bytes) -> Callable[[Path], None]:
    def write(path: Path) -> None:
        from ..io import atomic_write_bytes

        atomic_write_bytes(path, data)

    return write


def figure_writer(fig, *, dpi: float = 100.0) -> Callable[[Path], None]:
    """Write a matplotlib figure in the format of the path's suffix (`PLOT_SUFFIXES`)."""

    def write(path: Path) -> None:
        from ..plots import figure_bytes

        bytes_writer(figure_bytes(fig, path.suffix, dpi=dpi))(path)

    return write


def write_outputs(outputs: Sequence[Output]) -> None:
    """Write every output, all or nothing (each atomically: temporary file, then rename; on
    a failure the ones already written are removed), then print their names."""
    written: list[Path] = []
    try:
        for path, write in outputs:
            try:
                write(path)
            except OSError as err:
                raise BadInput(f"{path}: cannot write: {err.strerror or err}") from None
            written.append(path)
    except BadInput:
        for path in written:
            path.unlink(missing_ok=True)
        raise
    for path in written:
        print(f"ddts: wrote {path}")


def csv_writer(columns: Sequence[str], rows: Sequence[Sequence[Any]]) -> Callable[[Path], None]:
    """A CSV table (header, then rows; floats written with repr: they read back exactly)."""
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([repr(float(x)) if isinstance(x, float) or hasattr(x, "dtype") else x
                    for x in r])  # fmt: skip
    return bytes_writer(buf.getvalue().encode())

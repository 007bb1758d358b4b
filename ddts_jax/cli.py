"""The `ddts` command line (also `python -m ddts_jax`).

Thin by design: it parses arguments, loads files with `ddts_jax.io`, calls the library and
turns errors into one-line messages and exit statuses:

- 0: success;
- 1: the simulation failed (solver failure, non-finite state, a leg left its stroke);
- 2: bad input (arguments, parameter or command files, output paths).

Each subcommand is one `Subcommand` entry: a function that adds its arguments and a function
that runs it (returning the exit status).  `simulate` lives here; the others live with their
subpackage (`ddts_jax/<package>/_cli.py` defines `SUBCOMMAND`) and are listed, by module name,
in `SUBCOMMAND_MODULES`.  Only implemented subcommands are registered.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import NamedTuple

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2

DEFAULT_T1 = 10.0  # s
DEFAULT_RATE = 1000.0  # Hz
PROGRESS_AFTER = 2.0  # s of simulated time; longer runs show a progress bar
PLOT_SUFFIXES = (".png",)


class BadInput(Exception):
    """Bad command-line input (exit status 2); the message is printed as one line."""


class _Parser(argparse.ArgumentParser):
    # argparse prints the usage and exits on a bad argument; turn that into one line.
    def error(self, message: str):
        raise BadInput(message)


class Subcommand(NamedTuple):
    name: str
    help: str
    description: str
    epilog: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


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


def check_output_path(path: Path, what: str, suffixes: Sequence[str]) -> None:
    """Raise `BadInput` unless `path` has a known suffix and a writable existing folder."""
    if path.suffix.lower() not in suffixes:
        got = f"suffix {path.suffix!r}" if path.suffix else "no suffix"
        raise BadInput(f"{what} {path}: unknown format ({got}; use one of {', '.join(suffixes)})")
    folder = path.parent
    if not folder.is_dir():
        raise BadInput(f"{what} {path}: folder {str(folder)!r} does not exist")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise BadInput(f"{what} {path}: folder {str(folder)!r} is not writable")
    if path.is_dir():
        raise BadInput(f"{what} {path}: is a directory")


# --- ddts simulate -----------------------------------------------------------------------

_SIMULATE_EPILOG = f"""\
defaults:
  --params   the embedded reference facility (ddts_jax/data/ddts_reference.toml)
  --command  the embedded sine command (ddts_jax/data/command_sine.toml)
  --t1       {DEFAULT_T1:g} s (the run starts at t = 0 from the closed-loop equilibrium of
             the command frozen at t = 0); runs longer than {PROGRESS_AFTER:g} s show a
             progress bar on stderr
  --rate     {DEFAULT_RATE:g} Hz (samples at t = 0, 1/rate, 2/rate, ... and t1)
  without --out or --plot the run is simulated and only a summary is printed

output file (--out), format chosen by the suffix:
  .csv            header line, then one line per sample; values written with repr, so
                  they read back to exactly the same doubles
  .parquet        one float64 column per channel (pyarrow)
  .h5, .hdf5      one 1-D float64 dataset per channel under the root group, plus a root
                  attribute 'columns' with the column order (h5py)
  columns, in order (SI units: s, m, rad, m/s, Pa):
    t, x_I, y_I, z_I, theta, psi, phi        time; table pose
    cmd_x_I ... cmd_phi                      commanded pose
    l_p_1 ... l_p_6, ldot_p_1 ... ldot_p_6   actuator lengths and rates
    l_c_1 ... l_c_6                          commanded actuator lengths
    p1_1 ... p1_6, p2_1 ... p2_6, dp_1 ... dp_6
                                             chamber pressures and dp = p1 - p2
  read it back with ddts_jax.io.read_results(path) -> (columns, data)

plot (--plot FILE.png): pose against command (mm, mrad), leg lengths l_p with their
  commands l_c (m), and differential pressures dp (MPa).

Files are written atomically (temporary file in the same folder, then renamed), and only
after a successful run: a failed run or bad input leaves no output file behind.

exit status:
  0  success
  1  the simulation failed (solver failure, non-finite state, or a leg left its stroke
     [l_0, l_0 + l_pm]); one line on stderr gives the reason and the time; no file written
  2  bad input (arguments, parameter or command file, output path); one line on stderr
"""


def _add_simulate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--params", metavar="FILE", type=Path, default=None,
        help="facility parameter file (TOML, format of ddts_reference.toml); "
             "default: the embedded reference facility",
    )  # fmt: skip
    parser.add_argument(
        "--command", metavar="FILE", type=Path, default=None,
        help="table command file (TOML, format of command_sine.toml); "
             "default: the embedded sine command",
    )  # fmt: skip
    parser.add_argument(
        "--t1", metavar="SECONDS", type=positive_float("seconds"), default=DEFAULT_T1,
        help=f"end time of the run, s (default {DEFAULT_T1:g})",
    )  # fmt: skip
    parser.add_argument(
        "--rate", metavar="HZ", type=positive_float("Hz"), default=DEFAULT_RATE,
        help=f"output sample rate, Hz (default {DEFAULT_RATE:g})",
    )  # fmt: skip
    parser.add_argument(
        "--out", metavar="FILE", type=Path, default=None,
        help="write the sampled channels to FILE: .csv, .parquet or .h5 (see below)",
    )  # fmt: skip
    parser.add_argument(
        "--plot", metavar="FILE.png", type=Path, default=None,
        help="save a summary figure as a PNG file",
    )  # fmt: skip


def _write(path: Path, write: Callable[[], None]) -> None:
    try:
        write()
    except OSError as err:
        raise BadInput(f"{path}: cannot write: {err.strerror or err}") from None


def _source_name(path: Path | None, default: str) -> str:
    return f"{default} (embedded)" if path is None else path.stem


def _run_simulate(args: argparse.Namespace) -> int:
    """`ddts simulate`: one run with `simulate(..., throw=False)`.

    Output paths are checked before the (slow) first compile.  A failed run (status != 0)
    writes no file at all, not even a truncated table up to the failure: a result file
    always holds a complete, successful run, so its existence means success.  The result
    and plot are written all or nothing.
    """
    from . import load_command, load_params, simulate
    from .io import RESULT_FORMATS, results_table, write_table
    from .io import atomic_write_bytes

    if args.out is not None:
        check_output_path(args.out, "output file", tuple(RESULT_FORMATS))
    if args.plot is not None:
        check_output_path(args.plot, "plot file", PLOT_SUFFIXES)

    params = load_params(args.params)  # InputError -> exit 2 (in main)
    command = load_command(args.command)

    sol = simulate(
        params, command, args.t1, rate=args.rate, throw=False, progress=args.t1 > PROGRESS_AFTER
    )
    n_steps = int(sol.stats["num_steps"])
    if int(sol.status) != 0:
        _fail(f"simulation failed: {sol.reason()} at t = {float(sol.t_end):.6g} s")
        return EXIT_FAILED

    columns, data = results_table(sol)
    png = None
    if args.plot is not None:
        from .plots import figure_png_bytes, plot_solution

        title = (
            f"DDTS simulation: facility {_source_name(args.params, 'ddts_reference')}, "
            f"command {_source_name(args.command, 'command_sine')}"
        )
        png = figure_png_bytes(plot_solution(sol, title=title))

    written: list[Path] = []
    try:
        if args.out is not None:
            _write(args.out, lambda: write_table(args.out, columns, data))
            written.append(args.out)
        if png is not None:
            _write(args.plot, lambda: atomic_write_bytes(args.plot, png))
            written.append(args.plot)
    except BadInput:
        for path in written:  # all or nothing: do not leave the first file behind
            path.unlink(missing_ok=True)
        raise

    print(
        f"ddts: simulated t = 0 .. {args.t1:g} s: {data.shape[0]} samples, "
        f"{n_steps} solver steps, status ok"
    )
    for path in written:
        print(f"ddts: wrote {path}")
    return EXIT_OK


# --- the table of subcommands ------------------------------------------------------------

SUBCOMMANDS: tuple[Subcommand, ...] = (
    Subcommand(
        name="simulate",
        help="simulate one run; write the channels (CSV/Parquet/HDF5) and a plot",
        description="Simulate the DDTS table under a motion command, from the closed-loop\n"
        "equilibrium at t = 0 to t1, sampled at a fixed rate.",
        epilog=_SIMULATE_EPILOG,
        add_arguments=_add_simulate_arguments,
        run=_run_simulate,
    ),
)

#: modules defining a `SUBCOMMAND` (one line each, added as each subcommand is implemented).
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "ddts_jax.analysis._cli_modes",
    "ddts_jax.analysis._cli_freqresp",
    "ddts_jax.analysis._cli_workspace",
    "ddts_jax.sweep._cli",
    "ddts_jax.identify._cli",
)


def all_subcommands() -> tuple[Subcommand, ...]:
    import importlib

    extra = tuple(importlib.import_module(m).SUBCOMMAND for m in SUBCOMMAND_MODULES)
    return SUBCOMMANDS + extra


_MAIN_EPILOG = """\
exit status: 0 success, 1 simulation failed, 2 bad input (one line on stderr, no traceback).
Run 'ddts SUBCOMMAND --help' for the options, defaults, units and file formats of each.
"""


def build_parser() -> argparse.ArgumentParser:
    """The `ddts` argument parser, one sub-parser per subcommand."""
    from . import __version__

    parser = _Parser(
        prog="ddts",
        description="Simulator of the 1974 NASA/Boeing DDTS hydraulic hexapod table "
        "(ddts_jax, JAX).",
        epilog=_MAIN_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"ddts (ddts_jax) {__version__}")
    sub = parser.add_subparsers(
        title="subcommands", dest="subcommand", metavar="SUBCOMMAND", required=True
    )
    for spec in all_subcommands():
        p = sub.add_parser(
            spec.name,
            help=spec.help,
            description=spec.description,
            epilog=spec.epilog,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        spec.add_arguments(p)
        p.set_defaults(_run=spec.run)
    return parser


def _fail(message: str) -> None:
    print(f"ddts: {' '.join(message.split())}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the `ddts` command with `argv` (default `sys.argv[1:]`); return the exit status."""
    from ._errors import InputError

    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        return args._run(args)
    except SystemExit as exit_:  # --help, --version
        return exit_.code if isinstance(exit_.code, int) else EXIT_OK
    except (BadInput, InputError) as err:
        _fail(f"error: {err}")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        _fail("interrupted")
        return 130


if __name__ == "__main__":
    sys.exit(main())

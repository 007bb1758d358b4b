"""The `ddts` command line (also `python -m ddts_jax`): a layer above the library.

Thin by design: it parses arguments, checks files, calls the library and turns errors into
one-line messages and exit statuses:

- 0: success;
- 1: the simulation failed (solver failure, non-finite state, a leg left its stroke);
- 2: bad input (arguments, parameter or command files, logs, output paths).

One module per verb (`ddts_jax/cli/<verb>.py` defines `SUBCOMMAND`), listed in `VERBS`;
`_common.py` holds what they share.  No library module imports this package.  Nothing here
imports JAX at import time: `ddts --help`, every verb's `--help` and every argument or file
error answer without it.

The `ddts` command (`console_main`, also `python -m ddts_jax`) is a process of ddts_jax's
own: after parsing its arguments, before JAX is imported, it sets in its own environment
(`_workers.own_process_environment`): `JAX_ENABLE_X64=1` (the model needs float64),
`EQX_ON_ERROR=nan` unless set (callback-free solves, so that the persistent cache keeps
them), `XLA_FLAGS` with the project's flags ahead of any the environment had (for
`ddts simulate`: single-kernel solver loops) and `TF_CPP_MIN_LOG_LEVEL=3` unless set; then
it turns on the persistent compilation cache (`_cache.py`).  Child processes inherit these.
`main(argv)` called from Python changes nothing of the caller's process but JAX's float64
mode (`jax.config`), which the model needs, and the cache, which a verb turns on.
"""

from __future__ import annotations

import importlib
import os
import sys
from collections.abc import Sequence

from ._common import EXIT_BAD_INPUT, EXIT_OK, BadInput, Parser, Subcommand, fail

#: the verb modules, in the order `ddts --help` lists them
VERBS: tuple[str, ...] = (
    "simulate",
    "sweep",
    "identify",
    "drive",
    "modes",
    "freqresp",
    "workspace",
    "params",
)

#: library argument names whose flag is not `--` + the name with `-` for `_`
FLAGS = {"keys": "--fit", "channel_map": "--map", "commands": "--command"}

_MAIN_EPILOG = """\
exit status: 0 success, 1 simulation failed, 2 bad input (one line on stderr, no traceback).
Run 'ddts SUBCOMMAND --help' for the options, defaults, units and file formats of each.
Compiled computations are kept in a persistent cache (README, "Time to first result"): set
DDTS_CACHE_DIR to move it, or to '' to turn it off.
"""


def all_subcommands() -> tuple[Subcommand, ...]:
    return tuple(importlib.import_module(f"{__name__}.{verb}").SUBCOMMAND for verb in VERBS)


def build_parser() -> Parser:
    """The `ddts` argument parser, one sub-parser per verb."""
    import argparse

    from .. import __version__

    parser = Parser(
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
        p.set_defaults(_run=spec.run, _spec=spec)
    return parser


def own_process_settings(single_kernel_loops: bool) -> None:
    """The `ddts` process's own environment (module docs), before it imports JAX."""
    from ..runtime import SINGLE_KERNEL_LOOPS, own_process_environment

    os.environ.update(own_process_environment(SINGLE_KERNEL_LOOPS if single_kernel_loops else ""))
    # XLA:CPU (jaxlib 0.10) logs two spurious error lines for every entry it loads from the
    # compilation cache ("Target machine feature +prefer-no-gather is not supported on the
    # host machine": a tuning flag, not a CPU feature); quiet XLA's C++ log unless the user
    # chose a level.  Real failures still raise Python exceptions.
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")




def main(argv: Sequence[str] | None = None, *, own_process: bool = False) -> int:
    """Run the `ddts` command with `argv` (default `sys.argv[1:]`); return the exit status.

    `own_process=True` (the `ddts` command itself, `console_main`): set this process's
    environment before JAX is imported (module docs).  From Python (the default) nothing of
    the caller's process changes but JAX's float64 mode and, in the verbs that use it, the
    compilation cache."""
    from .._errors import InputError

    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if own_process and "jax" not in sys.modules:
            own_process_settings(args._spec.loops_for(args))
        return args._run(args)  # (a verb turns on float64 when it starts the library)
    except SystemExit as exit_:  # --help, --version
        return exit_.code if isinstance(exit_.code, int) else EXIT_OK
    except InputError as err:  # library errors name Python arguments: show their flags
        fail(f"error: {err.cli_message(FLAGS)}")
        return EXIT_BAD_INPUT
    except BadInput as err:
        fail(f"error: {err}")
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        fail("interrupted")
        return 130


def console_main() -> None:
    """The `ddts` command (and `python -m ddts_jax`): `main` as a process of its own."""
    sys.exit(main(own_process=True))


if __name__ == "__main__":
    console_main()

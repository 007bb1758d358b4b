"""Helpers shared by the analysis subcommands (`ddts modes`, `freqresp`, `workspace`)."""

from __future__ import annotations

import argparse
import csv
import io
from pathlib import Path

import numpy as np

from ..cli import BadInput


def add_params_command(parser: argparse.ArgumentParser, command_help: str) -> None:
    parser.add_argument("--params", metavar="FILE", type=Path, default=None,
                        help="facility parameter file (TOML); default: the embedded reference "
                             "facility")  # fmt: skip
    parser.add_argument("--command", metavar="FILE", type=Path, default=None, help=command_help)


def load(args):
    from .. import load_command, load_params

    return load_params(args.params), load_command(args.command)


def csv_bytes(columns, rows) -> bytes:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([repr(float(x)) if isinstance(x, (float, np.floating)) else x for x in r])
    return buf.getvalue().encode()


def write_files(files: list[tuple[Path, bytes]]) -> None:
    """Write all files atomically, all or nothing; print their names."""
    from ..io import atomic_write_bytes

    written = []
    try:
        for path, data in files:
            try:
                atomic_write_bytes(path, data)
            except OSError as err:
                raise BadInput(f"{path}: cannot write: {err.strerror or err}") from None
            written.append(path)
    except BadInput:
        for p in written:
            p.unlink(missing_ok=True)
        raise
    for p in written:
        print(f"ddts: wrote {p}")


def png(fig) -> bytes:
    from ..plots import figure_png_bytes

    return figure_png_bytes(fig)

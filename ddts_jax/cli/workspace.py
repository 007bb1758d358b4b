"""`ddts workspace`: reachable poses and static actuator loads on 2-D grids of poses."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import numpy as np

from ._common import (
    EXIT_OK,
    PLOT_SUFFIXES,
    BadInput,
    Subcommand,
    add_params_command,
    check_output_path,
    check_params_command,
    csv_writer,
    figure_writer,
    load_params_command,
    say,
    write_outputs,
)

AXES = ("x_I", "y_I", "z_I", "theta", "psi", "phi")

#: default slices: (axes, offsets from the centre: (lo, hi, n) each)
DEFAULT_SLICES = (
    (("y_I", "z_I"), ((-0.8, 0.8, 41), (-0.8, 0.8, 41))),
    (("x_I", "y_I"), ((-0.6, 0.6, 41), (-0.8, 0.8, 41))),
    (("theta", "psi"), ((-0.5, 0.5, 41), (-0.5, 0.5, 41))),
)

EPILOG = """\
For a grid of poses: which are reachable with every leg inside its stroke [l_0, l_0 + l_pm],
the smallest stroke margin, and the static leg forces (A_1 + A_2) p1 and pressures p1 = -p2
that hold the table there against gravity.  A grid is a 2-D slice through the pose space
about the centre pose (the command file's pose at t = 0, default the embedded sine command's
centre): --grid AXIS=LO:HI:N twice (offsets from the centre, m or rad; N points each), e.g.
  ddts workspace --grid y_I=-0.8:0.8:41 --grid z_I=-0.8:0.8:41
Without --grid, three slices: (y_I, z_I), (x_I, y_I) and (theta, psi).

workspace.csv columns: x_I ... phi, reachable (1/0), margin (m), l_p_1..6 (m),
force_1..6 (N), p1_1..6, p2_1..6 (Pa); one row per pose of every slice.

exit status: 0 success; 2 bad input
"""

_GRID = re.compile(r"^(\w+)=([^:]+):([^:]+):(\d+)$")


def parse_grid(text: str):
    m = _GRID.match(text)
    if not m:
        raise BadInput(f"--grid {text!r}: expected AXIS=LO:HI:N, e.g. y_I=-0.5:0.5:41")
    axis, lo, hi, n = m.groups()
    if axis not in AXES:
        raise BadInput(f"--grid {text!r}: unknown axis {axis!r}; use one of {', '.join(AXES)}")
    try:
        lo, hi = float(lo), float(hi)
    except ValueError:
        raise BadInput(f"--grid {text!r}: LO and HI must be numbers") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
        raise BadInput(f"--grid {text!r}: need finite LO < HI")
    if not 2 <= int(n) <= 1000:
        raise BadInput(f"--grid {text!r}: N must be between 2 and 1000")
    return axis, (lo, hi, int(n))


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_command(
        p,
        command_help="command file: its pose at t = 0 is the centre of the slices "
        "(default: the embedded sine command)",
    )
    p.add_argument("--grid", metavar="AXIS=LO:HI:N", action="append", default=None,
                   help="one axis of a 2-D slice (give it twice); offsets from the centre "
                        "(default: three slices, see below)")
    p.add_argument("--out", metavar="FILE.csv", type=Path, default=None,
                   help="write the grid table (CSV; default: none)")  # fmt: skip
    p.add_argument("--plot", metavar="FILE", type=Path, default=None,
                   help="figure (.png, .pdf or .svg): reachable region and static pressures "
                        "per slice (default: none)")  # fmt: skip


def run(args: argparse.Namespace) -> int:
    if args.grid is None:
        slices = DEFAULT_SLICES
    else:
        if len(args.grid) != 2:
            raise BadInput(f"--grid: give exactly two axes for a 2-D slice, got {len(args.grid)}")
        (a1, r1), (a2, r2) = (parse_grid(g) for g in args.grid)
        if a1 == a2:
            raise BadInput(f"--grid: the two axes must differ, got {a1} twice")
        slices = (((a1, a2), (r1, r2)),)
    for path, what, suf in ((args.out, "output file", (".csv",)),
                            (args.plot, "plot file", PLOT_SUFFIXES)):  # fmt: skip
        if path is not None:
            check_output_path(path, what, suf)
    check_params_command(args)
    from ..analysis import Workspace, slice_poses, workspace

    params, command = load_params_command(args)
    center = np.asarray(command.pose(0.0))
    say("solving the static leg forces on the pose grids ...")
    results = []
    for axes, ranges in slices:
        ks = [AXES.index(a) for a in axes]
        absolute = [(center[k] + lo, center[k] + hi, n) for k, (lo, hi, n) in zip(ks, ranges)]
        poses, g1, g2 = slice_poses(center, axes, absolute)
        ws = workspace(params, poses)
        results.append((axes, g1, g2, ws))
        reach = ws.reachable
        pmax = np.abs(ws.p1[reach]).max() / 1e6 if reach.any() else float("nan")
        print(f"ddts: slice {axes[0]} x {axes[1]}: {reach.sum()} of {reach.size} poses "
              f"reachable; largest static |p1| there {pmax:.3f} MPa")  # fmt: skip
    files = []
    if args.out is not None:
        rows = np.concatenate([r[3].table() for r in results])
        files.append((args.out, csv_writer(Workspace.COLUMNS, rows.tolist())))
    if args.plot is not None:
        from ..analysis import plot_workspace

        files.append((args.plot, figure_writer(plot_workspace(results, params))))
    write_outputs(files)
    return EXIT_OK


SUBCOMMAND = Subcommand(
    name="workspace",
    help="reachable poses within the stroke limits and static leg forces on pose grids",
    description="Workspace of the DDTS table and the static actuator loads.",
    epilog=EPILOG,
    add_arguments=add_arguments,
    run=run,
)

"""`ddts simulate`: one run of the model; the channels to CSV/Parquet/HDF5 and a plot."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import (
    EXIT_FAILED,
    EXIT_OK,
    PLOT_SUFFIXES,
    BadInput,
    Subcommand,
    add_params_command,
    check_outputs,
    check_params_command,
    fail,
    figure_writer,
    positive_float,
    say,
    source_name,
    start_library,
    write_outputs,
)

DEFAULT_T1 = 10.0  # s
DEFAULT_RATE = 1000.0  # Hz
PROGRESS_AFTER = 2.0  # s of simulated time; longer runs show a progress bar
RESULT_SUFFIXES = (".csv", ".parquet", ".h5", ".hdf5")

_EPILOG = f"""\
defaults:
  --params   the embedded reference facility (ddts_jax/data/ddts_reference.toml)
  --command  the embedded sine command (ddts_jax/data/command_sine.toml)
  --t1       {DEFAULT_T1:g} s, or for a tabulated command (a drive written by 'ddts drive')
             the table's last time (the run starts at t = 0 from the closed-loop
             equilibrium of the command frozen at t = 0); runs longer than
             {PROGRESS_AFTER:g} s show a progress bar on stderr.  A --t1 past the end of a
             tabulated command warns: the command then holds its last pose
  --rate     {DEFAULT_RATE:g} Hz (samples at t = 0, 1/rate, 2/rate, ... and t1)
  without --out or --plot the run is simulated and only a summary is printed

compiled solver: the first run on a machine compiles it (seconds), later runs load it from
  the cache (README, "Time to first result"); another --t1, --rate or value in the parameter
  or command file reuses it, for every run of up to 4096 samples (4.095 s at 1 kHz), and
  one more compiled solver per doubling of the samples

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
                                             cap/rod-side pressures as deviations
                                             from the valve null pressure p_s/2 (so
                                             negative values are normal; absolute
                                             P = p_s/2 + p), and dp = p1 - p2
  with hydraulics.p_s (supply pressure, Pa) in the parameter file, a warning on stderr
  names the legs and times where an absolute pressure leaves [0, p_s]
  read it back with ddts_jax.io.read_results(path) -> (columns, data)

plot (--plot FILE.png, .pdf or .svg): pose against command (mm, mrad), leg lengths l_p with their
  commands l_c (m), and differential pressures dp (MPa).

Files are written atomically (temporary file in the same folder, then renamed).  Bad input
leaves no file behind; a failed run writes, with --out, the samples up to the failure, and
with --plot the plot of those samples, titled as a failed run (both said on stderr): a
file of an earlier run is never left beside them.

exit status:
  0  success
  1  the simulation failed (solver failure, non-finite state, or a leg left its stroke
     [l_0, l_0 + l_pm]); stderr gives the reason, the time and the leg(s); --out and
     --plot then hold the trajectory up to the failure
  2  bad input (arguments, parameter or command file, output path); one line on stderr
"""



def _add_arguments(parser: argparse.ArgumentParser) -> None:
    add_params_command(parser)
    parser.add_argument(
        "--t1", metavar="SECONDS", type=positive_float("seconds"), default=None,
        help=f"end time of the run, s (default {DEFAULT_T1:g}, or the last time of a "
             "tabulated command)",
    )  # fmt: skip
    parser.add_argument(
        "--rate", metavar="HZ", type=positive_float("Hz"), default=DEFAULT_RATE,
        help=f"output sample rate, Hz (default {DEFAULT_RATE:g})",
    )  # fmt: skip
    parser.add_argument(
        "--out", metavar="FILE", type=Path, default=None,
        help="write the sampled channels to FILE: .csv, .parquet or .h5 (see below); "
             "default: none",
    )  # fmt: skip
    parser.add_argument(
        "--plot", metavar="FILE", type=Path, default=None,
        help="save a summary figure (.png, .pdf or .svg); default: none",
    )  # fmt: skip


def _run(args: argparse.Namespace) -> int:
    """`ddts simulate`: one run with `simulate(..., throw=False)`.

    Output paths and input files are checked before JAX is imported.  A failed run
    (status != 0) exits 1 naming the reason, the time and, at the stroke limit, the legs;
    with `--out` it writes the samples up to the failure and says so (no plot).  The
    result and plot are written all or nothing.
    """
    check_outputs((args.out, "output file", RESULT_SUFFIXES),
                  (args.plot, "plot file", PLOT_SUFFIXES))  # fmt: skip
    check_params_command(args)
    start_library()


    from .. import Status, simulate
    from ..io import load_command, load_params, results_table, write_table

    params = load_params(args.params)
    command = load_command(args.command)
    args.t1 = _end_time(args.t1, command)
    say(f"simulating t = 0 .. {args.t1:g} s (the first run on a machine compiles the solver, "
        "later runs load it from the cache) ...")
    progress = args.t1 > PROGRESS_AFTER and sys.stderr.isatty()
    sol = simulate(params, command, args.t1, rate=args.rate, throw=False, progress=progress)
    n_steps = int(sol.stats["num_steps"])
    if int(sol.status) == Status.INVALID_PARAMS:  # no equilibrium: the facility file is at fault
        raise BadInput(f"{source_name(args.params, 'ddts_reference')}: {sol.reason()} (no "
                       "closed-loop equilibrium at t = 0 for this facility and command)")
    title = (
        f"DDTS simulation: facility {source_name(args.params, 'ddts_reference')}, "
        f"command {source_name(args.command, 'command_sine')}"
    )
    if int(sol.status) != Status.OK:
        return _failed(args, sol, params, title)
    if getattr(params.hydraulics, "p_s", None) is not None:
        from ..solving import format_pressure_excursions, pressure_excursions, supply_pressure

        p_s = supply_pressure(params)
        for line in format_pressure_excursions(pressure_excursions(sol, p_s), p_s):
            print(f"ddts: warning: {line}", file=sys.stderr)

    columns, data = results_table(sol)
    outputs = []
    if args.out is not None:
        outputs.append((args.out, lambda path: write_table(path, columns, data)))
    if args.plot is not None:
        from ..plots import plot_solution

        outputs.append((args.plot, figure_writer(plot_solution(sol, title=title))))
    write_outputs(outputs)
    print(
        f"ddts: simulated t = 0 .. {args.t1:g} s: {data.shape[0]} samples, "
        f"{n_steps} solver steps, status ok"
    )
    return EXIT_OK


def _end_time(t1: float | None, command) -> float:
    """`--t1`, or its default: the last time of a tabulated command, else DEFAULT_T1.  A
    `--t1` past a table's end warns (the command holds its last pose after it)."""
    from ..model import TableCommand

    if not isinstance(command, TableCommand):
        return DEFAULT_T1 if t1 is None else t1
    end = float(command.knots[-1])
    if t1 is None:
        return end
    if t1 > end * (1 + 1e-12):
        print(f"ddts: warning: --t1 {t1:g} s runs past the end of the tabulated command "
              f"({end:g} s): the command holds its last pose, at rest, after {end:g} s",
              file=sys.stderr)  # fmt: skip
    return t1


def _failed(args, sol, params, title: str) -> int:
    """Exit 1: the reason, the time and the legs; with --out / --plot, the samples up to the
    failure and their plot (so that no file of an earlier run is left beside them)."""
    import numpy as np

    from ..io import results_table, write_table
    from ..solving import format_stroke_failure, stroke_failure

    t_end = float(sol.t_end)
    legs = format_stroke_failure(stroke_failure(sol, params), at=t_end)
    fail(f"simulation failed: {sol.reason()} at t = {t_end:.6g} s"
         + (f": {legs}" if legs else ""))  # fmt: skip
    valid = np.asarray(sol.valid)
    if not valid.any():
        for path in (args.out, args.plot):
            if path is not None and path.exists():
                path.unlink()
                fail(f"removed {path} (an earlier run's file): nothing was simulated")
        return EXIT_FAILED
    columns, data = results_table(sol)
    reached = float(data[valid][-1, 0])
    outputs = []
    if args.out is not None:
        outputs.append((args.out, lambda path: write_table(path, columns, data[valid])))
    if args.plot is not None:
        from ..plots import plot_solution

        failed_title = f"FAILED at t = {t_end:.6g} s ({sol.reason()}): {title}"
        outputs.append((args.plot, figure_writer(plot_solution(sol, title=failed_title))))
    write_outputs(outputs)
    for path in (args.out, args.plot):
        if path is not None:
            fail(f"{path} holds the trajectory up to the failure (t = 0 .. {reached:.6g} s), "
                 "not a complete run")
    return EXIT_FAILED


SUBCOMMAND = Subcommand(
    name="simulate",
    help="simulate one run; write the channels (CSV/Parquet/HDF5) and a plot",
    description="Simulate the DDTS table under a motion command, from the closed-loop\n"
    "equilibrium at t = 0 to t1, sampled at a fixed rate.",
    epilog=_EPILOG,
    add_arguments=_add_arguments,
    run=_run,
    single_kernel_loops=True,
)

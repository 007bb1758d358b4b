"""`ddts freqresp`: command-to-table frequency response (linear, sine dwell, or both)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ._common import (
    EXIT_FAILED,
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
    positive_float,
    say,
    write_outputs,
)

AXES = ("x_I", "y_I", "z_I", "theta", "psi", "phi")

EPILOG = """\
Response of the table pose to a sine command of --amplitude (m, or rad for theta, psi, phi)
on one --axis, about the pose of the command file at t = 0 (default: the embedded sine
command's centre pose), at --n frequencies log-spaced from --fmin to --fmax.
  linear  the linearised transfer function C (jwI - A)^-1 (B0 + jw B1 - w^2 B2)
          (see ddts modes); independent of the amplitude
  dwell   one nonlinear simulation per frequency from the closed-loop equilibrium, all
          frequencies as one batch of the fixed-step engine (Tsit5, step 1/(20 fmax) or
          5.5 ms if smaller, for 1e-3 dB / 0.01 deg); after 1 s of settling the steady
          sinusoid at the command frequency is fitted (least squares) over the whole
          periods of a window of 4 periods of fmin (output: 20 samples per period of fmax)
  both    both, overlaid in the plot
The coulomb band makes the dwell amplitude-dependent (linear: viscous F_f/v_bw at rest);
--no-friction-band sets F_f = 0 for both.

bode.csv columns: method, frequency_hz, gain_db, phase_deg (commanded axis: table / command,
dB and degrees, unwrapped), then gain_db_<axis>, phase_deg_<axis> for the other five axes
(cross-coupling: that pose component / commanded amplitude).

Printed per method: the -3 dB bandwidth and the frequency of 90 degrees phase lag of the
commanded axis (nan where not reached between fmin and fmax).  linear: roots of the
linear transfer function, independent of --n (the plotted linear curve is drawn on a dense
grid too); dwell: interpolated between the two dwell frequencies around the crossing (the
line and the plot say so; the CSV holds the dwell frequencies only).

From logs (--from-log FILE, repeatable; --log is the same): the H1 estimate of the
commanded pose -> table pose (and, with l_p_1 ... l_p_6 in the logs, commanded leg length
l_c -> leg length l_p) responses, H1 = Syx Sxx^-1 over the excited command axes (Welch
averages by scipy.signal.csd, --window, --segment, --overlap; several logs averaged
together), with the multiple coherence of each output; beside the linear model at the mean
commanded pose of the first log (--params; --no-friction-band for F_f = 0).  Logs: the
'ddts simulate' output and every format 'ddts identify' reads (--map OLD=NEW renames
channels); they need the command columns cmd_x_I ... cmd_phi and the pose x_I ... phi.
Excite the axes with 'random' (uncorrelated axes) or one axis per log for the full matrix.
  --out frf.csv    long format: group (pose or legs), frequency_hz, output, input, re, im,
                   gain_db, phase_deg, coherence, model_gain_db, model_phase_deg
  --plot FILE      diagonal terms (pose), gain / phase / coherence, low coherence shaded
  --plot-legs FILE the same for the legs
Printed: per diagonal term, the largest gain and phase difference to the model where the
coherence exceeds --coherence (default 0.95).

exit status: 0 success; 1 a dwell simulation failed; 2 bad input
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_command(
        p,
        command_help="command file: its pose at t = 0 is the centre of the sine "
        "(default: the embedded sine command)",
    )
    p.add_argument("--axis", metavar="AXIS",
                   help="commanded axis: " + ", ".join(AXES) +
                        " (no default; required unless --from-log)")  # fmt: skip
    p.add_argument("--amplitude", metavar="A", type=positive_float("m or rad"),
                   help="sine amplitude, m (x_I, y_I, z_I) or rad (theta, psi, phi) (no "
                        "default; required unless --from-log)")  # fmt: skip
    p.add_argument("--fmin", metavar="HZ", type=positive_float("Hz"), default=0.5,
                   help="lowest frequency, Hz (default 0.5)")  # fmt: skip
    p.add_argument("--fmax", metavar="HZ", type=positive_float("Hz"), default=50.0,
                   help="highest frequency, Hz (default 50)")  # fmt: skip
    p.add_argument("--n", metavar="N", type=int, default=30,
                   help="number of frequencies, log-spaced (default 30)")  # fmt: skip
    p.add_argument("--method", choices=("linear", "dwell", "both"), default="linear",
                   help="linear (default), dwell or both")  # fmt: skip
    p.add_argument("--no-friction-band", action="store_true",
                   help="no coulomb friction (F_f = 0) in both methods")  # fmt: skip
    p.add_argument("--out", metavar="FILE.csv", type=Path, default=None,
                   help="write the response table (CSV; default: none)")
    p.add_argument("--plot", metavar="FILE", type=Path, default=None,
                   help="Bode plot (.png, .pdf or .svg; default: none)")
    g = p.add_argument_group("frequency response from logs (H1)")
    g.add_argument("--from-log", "--log", dest="from_log", metavar="LOG", type=Path,
                   action="append", default=None,
                   help="estimate from this log (repeat for several); --axis, --amplitude "
                        "and the sine options are then not used (default: none, a sine "
                        "response of the model)")  # fmt: skip
    g.add_argument("--window", default="hann", metavar="NAME",
                   help="Welch window (scipy.signal.get_window name; default hann)")
    g.add_argument("--segment", metavar="S", type=positive_float("s"), default=None,
                   help="Welch segment length, s (default: shortest log / 10); the "
                        "frequency resolution is 1/segment")  # fmt: skip
    g.add_argument("--overlap", metavar="FRAC", type=float, default=0.75,
                   help="segment overlap, fraction in [0, 1) (default 0.75)")
    g.add_argument("--skip", metavar="S", type=float, default=0.0,
                   help="seconds left out at each log's start (default 0)")
    g.add_argument("--coherence", metavar="C", type=float, default=0.95,
                   help="coherence threshold for the shading and the comparison (default 0.95)")
    g.add_argument("--map", metavar="OLD=NEW", action="append", default=None,
                   help="rename a log channel (repeatable; default: none)")
    g.add_argument("--plot-legs", metavar="FILE", type=Path, default=None,
                   help="leg FRF figure (.png, .pdf or .svg; default: none)")


def run(args: argparse.Namespace) -> int:
    if args.from_log:
        from ._freqresp_logs import run_from_logs

        return run_from_logs(args)
    for flag, value in (("--axis", args.axis), ("--amplitude", args.amplitude)):
        if value is None:
            raise BadInput(f"the following argument is required: {flag} (or --from-log LOG)")
    if args.axis not in AXES:
        raise BadInput(f"--axis: unknown axis {args.axis!r}; use one of {', '.join(AXES)}")
    if not args.fmin < args.fmax:
        raise BadInput(f"--fmin {args.fmin:g} Hz must be below --fmax {args.fmax:g} Hz")
    if args.n < 2:
        raise BadInput(f"--n: need at least 2 frequencies, got {args.n}")
    for path, what, suf in ((args.out, "output file", (".csv",)),
                            (args.plot, "plot file", PLOT_SUFFIXES)):  # fmt: skip
        if path is not None:
            check_output_path(path, what, suf)
    check_params_command(args)
    from ..analysis import bandwidth_text, frequency_response

    params, command = load_params_command(args)
    f = np.geomspace(args.fmin, args.fmax, args.n)
    methods = ("linear", "dwell") if args.method == "both" else (args.method,)
    bodes = []
    for m in methods:
        what = (f"solving {len(f)} sine dwells at once (one fixed-step batch)" if m == "dwell"
                else f"evaluating the linearised transfer function at {len(f)} frequencies")
        say(f"{m}: {what} ...")
        try:
            bodes.append(frequency_response(params, command, args.axis, args.amplitude, f,
                                            method=m,
                                            friction_band=not args.no_friction_band))  # fmt: skip
        except RuntimeError as err:
            print(f"ddts: {' '.join(str(err).split())}", file=sys.stderr)
            return EXIT_FAILED
        except ValueError as err:  # e.g. the centre pose outside the stroke
            raise BadInput(str(err)) from None
    for b in bodes:
        print(f"ddts: {bandwidth_text(b)}")
    files = []
    if args.out is not None:
        rows = [r for b in bodes for r in b.rows()]
        files.append((args.out, csv_writer(bodes[0].columns(), rows)))
    if args.plot is not None:
        from ..analysis import plot_bode

        unit = "rad" if args.axis in ("theta", "psi", "phi") else "m"
        t = f"Command {args.axis} (amplitude {args.amplitude:g} {unit}) -> table pose"
        files.append((args.plot, figure_writer(plot_bode(bodes, t))))
    write_outputs(files)
    return EXIT_OK


SUBCOMMAND = Subcommand(
    name="freqresp",
    help="frequency response of one commanded axis: linear model and/or sine dwell",
    description="Command-to-table frequency response (gain, phase, cross-coupling).",
    epilog=EPILOG,
    add_arguments=add_arguments,
    run=run,
    single_kernel_loops=True,  # forward dwells; the linear model has no solver loop
)



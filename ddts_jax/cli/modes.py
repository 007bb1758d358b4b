"""`ddts modes`: eigenvalues and modes of the linearised closed loop."""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from ._common import (
    EXIT_OK,
    PLOT_SUFFIXES,
    BadInput,
    Subcommand,
    add_params_command,
    bytes_writer,
    check_output_path,
    check_params_command,
    csv_writer,
    figure_writer,
    load_params_command,
    say,
    write_outputs,
)

EPILOG = """\
The Jacobian (jax.jacfwd, exact) of the full vector field at the closed-loop static
equilibrium of the command's pose at t0 (command frozen, zero rate), its eigenvalues, and one
row per oscillatory pair or real mode, sorted by natural frequency.  States that a
switched-off servo branch (omega_s < 1, beta < 1, omega_v < 1) or bending = false freezes are
left out.

modes.csv columns:
  frequency_hz     undamped natural frequency |lambda| / 2 pi, Hz
  damping_ratio    -Re lambda / |lambda|
  real, imag       the eigenvalue, 1/s (imag >= 0; the conjugate is not listed)
  ke_translation, ke_rotation, ke_bending
                   shares of the mode's kinetic energy (block-diagonal parts of
                   1/2 u^H M u, summing to 1)
  axis             the table pose component that moves most (kinetic-energy weighted)
  group            the state group with the largest participation:
                   r_I, euler, v_T, omega   table position, angles, velocity, body rates
                   q_e, qdot_e              actuator bending, its rate
                   p1, p2                   cap/rod-side pressure (deviation from the
                                            valve null pressure)
                   x_s, xdot_s              position-feedback filter output, rate
                   a0, a1                   pressure-feedback lag, high-pass outputs
                   e                        lead-lag compensator output
                   Q0, Qdot0                servo-valve no-load flow, its rate

Printed: the oscillatory modes below 60 Hz with units; * marks the table resonances
(mostly table kinetic energy, damping ratio below 0.7).  The plot draws those large,
coloured by axis and labelled; the other modes small and grey by state group.

--no-friction-band: the coulomb band |ldot| < v_bw acts at rest as a viscous damper
F_f / v_bw per leg (8e4 N s/m for the reference set) and damps the linear modes strongly;
this option linearises with F_f = 0 (what a motion above the band sees, minus the
constant friction force).

--export FILE.mat: A, B, C, D (proper state space, input = commanded pose, output = table
pose, states = deviations from the equilibrium), B0, B1, B2 (xdot = A x + B0 u + B1 u' +
B2 u''), x_eq, state_names, input_names, output_names.

--margins: the stability margins of each actuator's servo loop broken at the valve command
(the lead-lag output e_i that drives the valve), from the same exact linearisation, for two
loops per actuator: "alone" (the other five loops broken too) and "others_closed" (the
other five servos working): gain margin (factor and dB, at the phase crossover, Hz), phase
margin (deg, at the gain crossover, Hz) and delay margin (phase margin / crossover angular
frequency, s).  Crossings found by python-control's stability_margins on the exact loop
transfer on a dense grid, refined by root finding on it.  Needs the optional package
'control' (pip install 'ddts-jax[control]').
  --margins-out FILE.csv  the margins table (columns actuator, loop, gain_margin,
                          gain_margin_db, phase_crossover_hz, phase_margin_deg,
                          gain_crossover_hz, delay_margin_s)
  --margins-plot FILE     Bode plot of the loop transfers with the margins marked

exit status: 0 success; 2 bad input (files, arguments, a commanded pose outside the stroke,
'control' missing for --margins)
"""


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_command(
        p,
        command_help="command file; its pose at --t0 is the operating point (default: "
        "the embedded sine command, centre pose)",
    )
    p.add_argument("--t0", metavar="S", type=float, default=0.0,
                   help="time at which the command's pose is taken, s (default 0)")  # fmt: skip
    p.add_argument("--no-friction-band", action="store_true",
                   help="linearise without the coulomb friction band (F_f = 0)")  # fmt: skip
    p.add_argument("--out", metavar="FILE.csv", type=Path, default=None,
                   help="write the modes table (CSV; default: none)")
    p.add_argument("--plot", metavar="FILE", type=Path, default=None,
                   help="figure (.png, .pdf or .svg): eigenvalue map and damping against "
                        "frequency (default: none)")  # fmt: skip
    p.add_argument("--export", metavar="FILE.mat", type=Path, default=None,
                   help="write the linear model (MATLAB .mat; default: none)")  # fmt: skip
    p.add_argument("--margins", action="store_true",
                   help="print the gain, phase and delay margins of the servo loops broken "
                        "at the valve command (needs 'control')")  # fmt: skip
    p.add_argument("--margins-out", metavar="FILE.csv", type=Path, default=None,
                   help="write the margins table (CSV; implies --margins; default: none)")
    p.add_argument("--margins-plot", metavar="FILE", type=Path, default=None,
                   help="Bode plot of the loop transfers, margins marked (implies --margins; "
                        "default: none)")


def run(args: argparse.Namespace) -> int:
    if not math.isfinite(args.t0):
        raise BadInput(f"--t0: must be a finite number of seconds, got {args.t0}")
    for path, what, suf in ((args.out, "output file", (".csv",)),
                            (args.plot, "plot file", PLOT_SUFFIXES),
                            (args.export, "export file", (".mat",)),
                            (args.margins_out, "margins file", (".csv",)),
                            (args.margins_plot, "plot file", PLOT_SUFFIXES)):  # fmt: skip
        if path is not None:
            check_output_path(path, what, suf)
    margins = args.margins or args.margins_out is not None or args.margins_plot is not None
    if margins:
        try:
            import control  # noqa: F401
        except ImportError:
            raise BadInput("--margins needs the optional package 'control' (python-control): "
                           "pip install 'ddts-jax[control]'") from None
    check_params_command(args)
    from ..analysis import MODE_COLUMNS, commanded_stroke_violation, linearize, modes

    params, command = load_params_command(args)
    reason = commanded_stroke_violation(params, command, args.t0)
    if reason is not None:
        raise BadInput(f"commanded pose at t0 = {args.t0:g} s is outside the workspace: {reason}")
    say("linearising the closed loop at its equilibrium (jax.jacfwd; compiled once, then "
        "cached) ...")
    model = linearize(params, command, args.t0, friction_band=not args.no_friction_band)
    rows = modes(model)
    band = "no friction band" if args.no_friction_band else "friction band included"
    print(f"ddts: {model.A.shape[0]} states, {len(rows)} modes ({band})")
    from ..analysis import format_modes_table

    print(format_modes_table(rows, fmax=60.0))
    files = []
    if args.out is not None:
        files.append((args.out, csv_writer(MODE_COLUMNS, [list(m) for m in rows])))
    if args.plot is not None:
        from ..analysis import plot_modes

        files.append((args.plot, figure_writer(plot_modes(rows))))
    if args.export is not None:
        import io

        from scipy.io import savemat

        buf = io.BytesIO()
        savemat(buf, model.mat_dict())
        files.append((args.export, bytes_writer(buf.getvalue())))
    if margins:
        files += _margins(args, params, command)
    write_outputs(files)
    return EXIT_OK


def _margins(args, params, command) -> list:
    from ..analysis import MARGIN_COLUMNS, loop_margins

    say("loop margins: the six servo loops broken at the valve command ...")
    rows, loops = loop_margins(params, command, args.t0,
                               friction_band=not args.no_friction_band)  # fmt: skip
    print("ddts: servo loops broken at the valve command (alone: the other loops broken "
          "too; others_closed: the other five closed)")
    print(f"  {'act':>3} {'loop':<14} {'GM [-]':>8} {'GM [dB]':>8} {'at [Hz]':>8} "
          f"{'PM [deg]':>9} {'at [Hz]':>8} {'delay [ms]':>10}")
    for r in rows:
        print(f"  {r.actuator:>3} {r.loop:<14} {r.gain_margin:8.3f} {r.gain_margin_db:8.2f} "
              f"{r.phase_crossover_hz:8.3f} {r.phase_margin_deg:9.2f} "
              f"{r.gain_crossover_hz:8.3f} {1e3 * r.delay_margin_s:10.2f}")
    files = []
    if args.margins_out is not None:
        files.append((args.margins_out, csv_writer(MARGIN_COLUMNS, [list(r) for r in rows])))
    if args.margins_plot is not None:
        from ..analysis import plot_margins

        files.append((args.margins_plot, figure_writer(plot_margins(loops, rows))))
    return files


SUBCOMMAND = Subcommand(
    name="modes",
    help="linearise at the closed-loop equilibrium; eigenvalues and modes (CSV, plot, .mat)",
    description="Modes of the linearised DDTS closed loop at the equilibrium of a command pose.",
    epilog=EPILOG,
    add_arguments=add_arguments,
    run=run,
)

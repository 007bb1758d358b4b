"""`ddts drive`: drive iteration, the command that makes the table reproduce a target."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ._common import (
    EXIT_FAILED,
    EXIT_OK,
    PLOT_SUFFIXES,
    BadInput,
    Subcommand,
    add_params_command,
    bytes_writer,
    check_outputs,
    check_params_command,
    fail,
    figure_writer,
    non_negative_float,
    positive_float,
    say,
    source_name,
    start_library,
    write_outputs,
)

AXES = ("x_I", "y_I", "z_I", "theta", "psi", "phi")
METHODS = ("frf", "gauss-newton")
DEFAULTS = {"iterations": 10, "method": "frf", "knot_spacing": 0.01, "rate": 1000.0,
            "settle": 0.0, "stroke_margin": 0.0, "max_leg_velocity": 0.5,
            "max_pressure_deviation": 10.0, "max_command_acceleration": 10.0}  # fmt: skip

EPILOG = """\
The target is a pose history, a CSV file with the columns t, x_I, y_I, z_I, theta, psi,
phi (SI units, radians; t from 0, strictly increasing, any rate; the format of a 'table'
command).  The drive is a pose history in the same format on a uniform knot grid
(--knot-spacing), replayed by a C2 cubic spline: --out drive.csv writes it and drive.toml
beside it, a command file ([command] type = "table", file = "drive.csv") that replays it:
  ddts simulate --command drive.toml --t1 <end of the target>
reproduces the reported error.

Iteration 0 is the plain command (the target itself).  Each iteration simulates the drive
on the nonlinear model and corrects it:
  frf           d += K (r - y), K the regularised inverse of the closed loop linearised at
                the target's pose at t = 0 (Tikhonov 1e-3, tapered off between 15 and 25 Hz)
  gauss-newton  Levenberg-Marquardt on the nonlinear model, Jacobian by batched
                forward-mode autodiff in a subspace of FRF directions (per axis and 2 s
                window), started from the FRF method's first iterate; slower
The error is the target minus the table pose over t >= --settle (the table starts at rest:
a target already moving at t = 0 cannot be followed at first), on the iterated --axes,
sampled at --rate, always against the original target (also where the target was limited);
translations are reported in mm and rotations in mrad, apart.  The best iterate is kept.

Status: every simulation (the plain command, each candidate, each --robust facility) is read
through its status.  A candidate that fails (solver failure, max_steps reached, non-finite
state, ...) is rejected, named in the report's history with its status and time, retried
with half and a quarter of the step, then the iteration stops.  A plain command that fails
ends the verb: exit 1 naming status, time and leg (for a stroke failure); no drive written.

Limits (--stroke-margin, --max-...): the stroke [l_0 + margin, l_0 + l_pm - margin], |ldot_p|,
|dp - dp(0)| and the commanded leg acceleration |lddot_c|.  Guaranteed: the written drive
respects each of them, followed exactly (stroke, |ldot_c|, |lddot_c| of the drive) and as
simulated (stroke, |ldot_p|, |dp - dp(0)|, on every facility with --robust), sampled at
--rate; the one exception, a plain command that exceeds a limit even with the target limited,
is exit 1 with that limit named.  Enforcement is local in time:
  target     where the target exceeds a limit, its motion in a window about those times
             (tapered over 0.05 s, or half the span exceeded, each side) is scaled about the window's chord until it
             fits; outside the windows the target is unchanged.  The iteration aims at this
             limited target; the windows (limit, leg, time, share kept) are printed, in the
             report (target_limited) and shaded in the plot
  candidate  one that exceeds a limit is retried with its step halved, then zeroed, in
             windows about where it exceeds (both methods), then the iteration stops
Not guaranteed: that the limited target is the closest feasible motion (only the share kept
per window is searched: to 0.3 % for a limit of the target followed exactly, in 30 % steps for
one of its simulated response), or that the error inside a limited window is small.

--robust optimises over the 8 facilities with beta_e, K_c and F_f each 5 % low or high
(one vmapped batch; the update uses their mean error; frf only).  The report then gives
their peak errors; 'ddts_jax.drive.robustness' replays any drive on them.

report (--report FILE.json): peak and rms error before and after, per axis, after every
iteration, the limits and the largest value of each limited quantity, wall time.
plot (--plot FILE.png, .pdf or .svg): target and table pose, error before and after,
error per iteration, and the correction.

On a rig (see docs/drive.md, "Drive iteration on a rig"):
  --frf FILE  use a measured FRF (the CSV of 'ddts freqresp --from-log ... --out FILE')
              instead of the model's closed loop; it must cover 2 Hz .. 25 Hz (the taper's
              end) on every entry of the iterated axes (interpolated onto the drive's grid)
  --step      one update from what the rig recorded: --drive DRIVE_K.csv (the drive just
              played, as ddts drive writes it) and --response LOG (the rig's log of it: any
              format ddts identify reads, with the pose columns x_I ... phi on t = 0 .. the
              target's end) give --out DRIVE_K1.csv, d += K (r - y); it prints the error of
              the response given.  No simulation but the limit checks: the drive followed
              exactly (no simulation) and one simulation of the next drive on the model
              (--no-model-check skips it), whose error is printed as the model's prediction;
              a step over a limit is halved, then zeroed, about where it exceeds
  loop: play drive_k on the rig, record rig_k, ddts drive --step ... --out drive_k+1, repeat

exit status:
  0  success: the plain command ran, the target was not limited at t >= --settle, and no
     limit or failure stopped the iteration
  1  the plain command failed (status, time, leg; no drive written), or the target was
     limited where the error counts, or a limit or a failed candidate stopped the iteration
     (one line: what was returned and why); drive, report and plot are still written
  2  bad input (arguments, target, parameter file, output paths); nothing written
"""


def add_rig_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frf", metavar="FILE.csv", type=Path, default=None,
                   help="measured FRF (CSV of ddts freqresp --from-log --out) instead of the "
                        "model's (default: the model)")  # fmt: skip
    p.add_argument("--step", action="store_true",
                   help="one rig-loop update from --drive and --response (default: iterate "
                        "on the model)")  # fmt: skip
    p.add_argument("--drive", metavar="FILE.csv", type=Path, default=None,
                   help="with --step: the drive just played (CSV as ddts drive writes it); "
                        "default: none (needed with --step)")
    p.add_argument("--response", metavar="LOG", type=Path, default=None,
                   help="with --step: the response the rig recorded (a log, formats of ddts "
                        "identify); default: none (needed with --step)")  # fmt: skip
    p.add_argument("--no-model-check", action="store_true",
                   help="with --step: skip the simulation of the next drive on the model for "
                        "the response limits (default: check)")  # fmt: skip


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--target", metavar="FILE.csv", type=Path, required=True,
                   help="target pose history (CSV: t, x_I, y_I, z_I, theta, psi, phi)")  # fmt: skip
    add_params_command(p, command=False)
    p.add_argument("--axes", metavar="AXES", default=None,
                   help="comma-separated axes to iterate on, of " + ", ".join(AXES)
                        + " (default: all six)")  # fmt: skip
    p.add_argument("--out", metavar="FILE.csv", type=Path, required=True,
                   help="drive pose history (CSV); FILE.toml beside it replays it")
    p.add_argument("--report", metavar="FILE.json", type=Path, default=None,
                   help="JSON report (default: none)")
    p.add_argument("--plot", metavar="FILE.png", type=Path, default=None,
                   help="figure (.png, .pdf or .svg; default: none)")
    p.add_argument("--iterations", metavar="N", type=int, default=DEFAULTS["iterations"],
                   help=f"updates after the plain command (default {DEFAULTS['iterations']})")
    p.add_argument("--method", choices=METHODS, default=DEFAULTS["method"],
                   help=f"frf or gauss-newton (default {DEFAULTS['method']})")
    p.add_argument("--settle", metavar="SECONDS", type=non_negative_float("seconds"),
                   default=DEFAULTS["settle"],
                   help=f"error before this time not counted, s (default {DEFAULTS['settle']:g})")
    p.add_argument("--knot-spacing", metavar="SECONDS", type=positive_float("seconds"),
                   default=DEFAULTS["knot_spacing"],
                   help=f"drive knot spacing, s (default {DEFAULTS['knot_spacing']:g})")
    p.add_argument("--rate", metavar="HZ", type=positive_float("Hz"), default=DEFAULTS["rate"],
                   help=f"error evaluation rate, Hz (default {DEFAULTS['rate']:g})")
    p.add_argument("--robust", action="store_true",
                   help="optimise over 8 facilities with beta_e, K_c, F_f +-5 %% (frf only)")
    p.add_argument("--stroke-margin", metavar="M", type=non_negative_float("m"),
                   default=DEFAULTS["stroke_margin"],
                   help="clearance kept to both stroke ends, m "
                        f"(default {DEFAULTS['stroke_margin']:g})")
    p.add_argument("--max-leg-velocity", metavar="M/S", type=positive_float("m/s"),
                   default=DEFAULTS["max_leg_velocity"],
                   help=f"largest |ldot_p|, m/s (default {DEFAULTS['max_leg_velocity']:g})")
    p.add_argument("--max-pressure-deviation", metavar="MPA", type=positive_float("MPa"),
                   default=DEFAULTS["max_pressure_deviation"],
                   help="largest |dp - dp(0)| per leg, MPa "
                        f"(default {DEFAULTS['max_pressure_deviation']:g})")  # fmt: skip
    p.add_argument("--max-command-acceleration", metavar="M/S2", type=positive_float("m/s^2"),
                   default=DEFAULTS["max_command_acceleration"],
                   help="largest commanded leg acceleration |lddot_c|, m/s^2 "
                        f"(default {DEFAULTS['max_command_acceleration']:g})")  # fmt: skip
    add_rig_arguments(p)


def _axes(text: str | None):
    if text is None:
        return None
    names = [a.strip() for a in text.split(",") if a.strip()]
    for a in names:
        if a not in AXES:
            raise BadInput(f"--axes: unknown axis {a!r}; use {', '.join(AXES)}")
    if not names:
        raise BadInput("--axes: name at least one axis")
    return names


def run(args: argparse.Namespace) -> int:
    if args.out.suffix.lower() != ".csv":
        raise BadInput(f"output file {args.out}: must be a .csv file (FILE.toml is written "
                       "beside it)")  # fmt: skip
    check_outputs((args.out, "output file", (".csv",)),
                  (args.out.with_suffix(".toml"), "command file", (".toml",)),
                  (args.report, "report file", (".json",)),
                  (args.plot, "plot file", PLOT_SUFFIXES))  # fmt: skip
    if args.target.suffix.lower() != ".csv":
        raise BadInput(f"--target {args.target}: must be a CSV pose history (.csv)")
    if args.iterations < 0:
        raise BadInput(f"--iterations {args.iterations}: must be at least 0")
    if args.robust and args.method != "frf":
        raise BadInput("--robust: needs --method frf")
    axes = _axes(args.axes)
    check_params_command(args)
    if args.frf is not None and args.frf.suffix.lower() != ".csv":
        raise BadInput(f"--frf {args.frf}: must be the CSV of ddts freqresp --from-log --out")
    if args.frf is not None and not args.frf.is_file():
        raise BadInput(f"--frf {args.frf}: file not found")
    if args.step:
        return _run_step(args, axes)
    for flag in ("drive", "response"):
        if getattr(args, flag) is not None:
            raise BadInput(f"--{flag}: only with --step")
    start_library()

    import tomli_w

    from ..drive import DriveLimits, format_errors, iterate
    from ..io import command_to_dict, load_params, read_pose_table
    from ..model import TableCommand

    t, poses = read_pose_table(args.target)  # InputError naming the file: exit 2
    if abs(float(t[0])) > 1e-12:
        raise BadInput(f"--target {args.target}: t starts at {float(t[0]):g} s, must start at 0")
    params = load_params(args.params)
    target = TableCommand.from_samples(t, poses)
    limits = DriveLimits(stroke_margin=args.stroke_margin, leg_velocity=args.max_leg_velocity,
                         pressure_deviation=args.max_pressure_deviation * 1e6,
                         command_acceleration=args.max_command_acceleration)  # fmt: skip

    def progress(rec):
        head = f"iteration {rec['iteration']} ({rec['method']})"
        if rec["failures"]:
            say(f"{head}: failed: {rec['status']}"
                + ("" if rec["accepted"] else " (rejected)"))  # fmt: skip
            return
        line = (f"{head}: {format_errors(rec)}; {format_errors(rec, 'rms')} "
                "(against the target)")  # fmt: skip
        if rec["step_limited"] and rec["accepted"]:
            line += " (step reduced locally at a limit)"
        if not rec["accepted"]:
            line += " (rejected" + (f": {rec['violations'][0]}" if rec["violations"] else "") + ")"
        say(line)

    if args.frf is not None:  # its band checked before any compile (exit 2)
        _check_frf(args.frf, float(t[-1]), args.knot_spacing, axes)
    say(f"drive iteration on {args.target} (t = 0 .. {float(t[-1]):g} s), compiling ...")
    res = iterate(params, target, float(t[-1]), method=args.method, frf=args.frf,
                  iterations=args.iterations, axes=axes, knot_spacing=args.knot_spacing,
                  rate=args.rate, settle=args.settle, limits=limits, robust=args.robust,
                  progress=progress)  # fmt: skip

    if res.limited:
        say("target limited where it exceeds a limit: " + "; ".join(
            f"t = {w['t_start']:.3g} .. {w['t_stop']:.3g} s ({w['limit']}, leg {w['leg']})"
            for w in res.limited))  # fmt: skip
    outputs = []
    if res.failure is None:  # a drive to write
        csv_name = args.out.name
        lines = ["t," + ",".join(AXES)]
        lines += [",".join(repr(float(x)) for x in (ti, *row))
                  for ti, row in zip(res.t_knots, res.values, strict=True)]  # fmt: skip
        toml_text = ("# DDTS drive written by ddts drive (replay: ddts simulate --command "
                     f"{args.out.with_suffix('.toml').name} --t1 {float(t[-1]):g}).\n\n")
        toml_text += tomli_w.dumps(command_to_dict(res.drive, csv_name))
        outputs += [(args.out, bytes_writer(("\n".join(lines) + "\n").encode())),
                    (args.out.with_suffix(".toml"), bytes_writer(toml_text.encode()))]  # fmt: skip
    if args.report is not None:
        rep = res.report() | {"target": str(args.target),
                              "params": source_name(args.params, "ddts_reference")}
        outputs.append((args.report, bytes_writer(json.dumps(rep, indent=2).encode())))
    if args.plot is not None:
        from ..drive import plot_drive

        outputs.append((args.plot, figure_writer(plot_drive(res))))
    write_outputs(outputs)
    if res.failure is not None:  # no drive: an earlier run's must not pass for this one's
        for path in (args.out, args.out.with_suffix(".toml")):
            if path.exists():
                path.unlink()
                fail(f"removed {path} (an earlier run's drive): no drive was computed")
    if not res.ok:
        fail(res.message())
        return EXIT_FAILED
    print(f"ddts: {res.message()}")
    return EXIT_OK


def _check_frf(path, t1: float, knot_spacing: float, axes) -> None:
    from ..drive import axes_indices, frequencies, knot_grid, measured_frf

    tk = knot_grid(t1, knot_spacing)
    measured_frf(path, frequencies(tk.size, tk[1] - tk[0]), axes_indices(axes), 25.0)


def _limits(args):
    from ..drive import DriveLimits

    return DriveLimits(stroke_margin=args.stroke_margin, leg_velocity=args.max_leg_velocity,
                       pressure_deviation=args.max_pressure_deviation * 1e6,
                       command_acceleration=args.max_command_acceleration)  # fmt: skip


def _drive_csv(res) -> bytes:
    lines = ["t," + ",".join(AXES)]
    lines += [",".join(repr(float(x)) for x in (ti, *row))
              for ti, row in zip(res.t_knots, res.values, strict=True)]  # fmt: skip
    return ("\n".join(lines) + "\n").encode()


def _run_step(args, axes) -> int:
    """--step: one rig-loop update (drive._rig.step)."""
    for flag in ("drive", "response"):
        if getattr(args, flag) is None:
            raise BadInput(f"--step: needs --{flag}")
    if args.drive.suffix.lower() != ".csv":
        raise BadInput(f"--drive {args.drive}: must be a drive CSV (.csv) as ddts drive writes")
    if args.plot is not None:
        raise BadInput("--plot: not available with --step (the report has the errors)")
    if args.robust or args.method != "frf":
        raise BadInput("--step: the FRF update only (no --robust, --method frf)")
    start_library()

    import tomli_w

    from ..drive import step
    from ..io import command_to_dict, load_params, read_pose_table
    from ..model import TableCommand

    t, poses = read_pose_table(args.target)  # InputError naming the file: exit 2
    if abs(float(t[0])) > 1e-12:
        raise BadInput(f"--target {args.target}: t starts at {float(t[0]):g} s, must start at 0")
    tk, values = read_pose_table(args.drive)
    params = load_params(args.params)
    target = TableCommand.from_samples(t, poses)
    res = step(params, target, (tk, values), args.response, frf=args.frf, axes=axes,
               settle=args.settle, limits=_limits(args), check_model=not args.no_model_check,
               names={"drive": f"--drive {args.drive}",
                      "response": f"--response {args.response}"})  # fmt: skip
    outputs = []
    if res.ok:
        t1 = float(t[-1])
        toml_text = ("# DDTS drive written by ddts drive --step (replay: ddts simulate --command "
                     f"{args.out.with_suffix('.toml').name} --t1 {t1:g}).\n\n")
        toml_text += tomli_w.dumps(command_to_dict(res.drive, args.out.name))
        outputs += [(args.out, bytes_writer(_drive_csv(res))),
                    (args.out.with_suffix(".toml"), bytes_writer(toml_text.encode()))]  # fmt: skip
    if args.report is not None:
        rep = res.report() | {"target": str(args.target), "drive": str(args.drive),
                              "response": str(args.response),
                              "params": source_name(args.params, "ddts_reference")}
        outputs.append((args.report, bytes_writer(json.dumps(rep, indent=2).encode())))
    write_outputs(outputs)
    if not res.ok:
        fail(res.message())
        return EXIT_FAILED
    print(f"ddts: {res.message()}; next drive {args.out}")
    return EXIT_OK


SUBCOMMAND = Subcommand(
    name="drive",
    help="drive iteration: the command that makes the table reproduce a target motion",
    description="Find the command (drive) under which the simulated table reproduces a\n"
    "target pose history: FRF or Gauss-Newton iteration on the nonlinear model.",
    epilog=EPILOG,
    add_arguments=add_arguments,
    run=run,
)

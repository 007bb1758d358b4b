"""`ddts identify`: fit facility parameters to recorded test logs."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

from ._common import (
    EXIT_FAILED,
    EXIT_OK,
    PLOT_SUFFIXES,
    BadInput,
    Subcommand,
    bytes_writer,
    check_keys,
    check_outputs,
    check_params_command,
    fail,
    figure_writer,
    finite_float,
    positive_float,
    say,
    start_library,
    write_outputs,
)

_EPILOG = """\
logs (--log, repeatable: several tests of one facility are fitted jointly):
  .csv .parquet .h5/.hdf5   the layout of 'ddts simulate --out' (any subset of its columns)
  .mat                      MATLAB v5, one vector variable per channel
  .mf4/.mdf, .tdms          ASAM MDF4 / NI TDMS (pip install 'ddts-jax[logs]')
  channels: t (s) and any of x_I y_I z_I theta psi phi, l_p_1..6, ldot_p_1..6, p1_1..6,
  p2_1..6, dp_1..6 (SI units: m, rad, m/s, Pa); the command as cmd_x_I ... cmd_phi
  (replayed through a C2 spline) or a command file with --command; other columns are
  ignored; rename channels with --map NAME_IN_FILE=ddts_name.
  The log is resampled onto a uniform grid at its median rate; samples that are NaN, or
  inside gaps longer than --max-gap, get weight 0 in the loss.

fit (--fit KEY[,KEY]): dotted scalar keys of the parameter file, e.g.
  hydraulics.beta_e,hydraulics.K_c,friction.B_p,friction.F_f,servo.K_g,table.m_T
  Positive keys are fitted in log space; --bounds KEY=LO:HI keeps a key inside (LO, HI).
  Loss: sum over channels of ((simulated - measured) / sigma)^2, sigma per channel
  estimated from the data's second differences or given with --sigma l_p=1e-5,dp=5e3.
  Each simulation starts from the closed-loop equilibrium of the command at the log's
  first time stamp.

outputs:
  --out FILE.toml      the --params file (default: the embedded reference facility) with
                       only the fitted values replaced: comments and layout kept
  --report FILE.json   per key: initial, estimate, std_error, ci95_low, ci95_high;
                       correlation, rms_residual per channel before/after, iterations,
                       converged, wall_s, warnings
  --plot FILE.png      measured against simulated (initial and fitted), loss history
  a progress line per iteration on stderr; a summary on stdout

exit status:
  0  fitted and converged (a warning says when poorly identified); with
     --accept-unconverged also a fit that did not converge
  1  no fit: the simulation of a log failed at the initial parameters (the line names
     the log, the status, the time and, at the stroke limit, the legs; nothing written);
     or the fit did not converge within --max-iter (the summary is printed and --report
     and --plot are written for diagnosis, --out is not; --accept-unconverged writes it
     and exits 0).  A trial step whose simulation fails is rejected by the optimiser and
     counted in the summary and the report (rejected_steps).
  2  bad input: arguments, parameter/command file, or a bad log (no t, time not
     increasing, missing channel, no command information, all-NaN channel, wrong units)
"""


def _add_arguments(parser: argparse.ArgumentParser) -> None:
    a = parser.add_argument
    a("--log", metavar="FILE", type=Path, action="append", required=True,
      help="recorded test log (repeat for a joint fit of several logs)")
    a("--params", metavar="INIT.toml", type=Path, default=None,
      help="initial facility parameter file; default the embedded reference facility")
    a("--command", metavar="FILE", type=Path, action="append", default=None,
      help="command file (TOML) replacing the logs' cmd_* columns: once for all logs, or "
           "once per --log in order (default: the cmd_* columns of each log)")
    a("--fit", metavar="KEY[,KEY]", required=True, help="parameter keys to fit")
    a("--channels", metavar="CH[,CH]", default=None,
      help="channel groups or columns to fit (l_p, ldot_p, p1, p2, dp, pose, or e.g. dp_3); "
           "default those of l_p, dp, pose in the log")
    a("--sigma", metavar="CH=VALUE[,...]", default=None,
      help="noise level per channel group or column (SI units); default estimated")
    a("--bounds", metavar="KEY=LO:HI", action="append", default=None,
      help="keep a fitted key inside (LO, HI) (repeatable; default: unbounded, positive "
           "keys kept positive by the log-space fit)")
    a("--map", metavar="OLD=NEW", action="append", default=None,
      help="rename log channels, e.g. --map time=t,LVDT1=l_p_1 (repeatable; default: no renaming)")
    a("--optimizer", choices=("lm", "adam"), default="lm",
      help="lm: Levenberg-Marquardt (optimistix, default); adam: optax Adam")
    a("--max-iter", metavar="N", type=int, default=50, help="iteration budget (default 50)")
    a("--starts", metavar="N", type=int, default=1,
      help="initial guesses solved together (vmap); default 1")
    a("--learning-rate", metavar="LR", type=positive_float("1/step"), default=0.02,
      help="adam: initial step in log space (default 0.02, cosine schedule)")
    a("--skip", metavar="SECONDS", type=float, default=0.0,
      help="leave the first SECONDS of each log out of the loss (default 0)")
    a("--rate", metavar="HZ", type=positive_float("Hz"), default=None,
      help="grid rate; default the median sample rate of each log")
    a("--max-gap", metavar="SECONDS", type=positive_float("seconds"), default=None,
      help="longest gap bridged by interpolation; default 1.5 sample periods")
    a("--accept-unconverged", action="store_true",
      help="exit 0 and write --out even when the fit did not converge within --max-iter "
           "(default: exit 1, no --out)")
    a("--out", metavar="FILE.toml", type=Path, default=None,
                   help="write the fitted parameters: the input file with only the fitted values "
      "changed (default: none)")
    a("--report", metavar="FILE.json", type=Path, default=None,
                   help="write the JSON report (default: none)")
    a("--plot", metavar="FILE", type=Path, default=None,
      help="save the fit figure (.png, .pdf or .svg; default: none)")  # fmt: skip


def _pairs(text: str | None, what: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for part in (text or "").split(","):
        if not part.strip():
            continue
        k, sep, v = part.partition("=")
        if not sep or not k.strip() or not v.strip():
            raise BadInput(f"{what} {part!r}: expected NAME=VALUE")
        out[k.strip()] = v.strip()
    return out


def _run(args: argparse.Namespace) -> int:
    check_outputs((args.out, "parameter file", (".toml",)),
                  (args.report, "report file", (".json",)),
                  (args.plot, "plot file", PLOT_SUFFIXES))  # fmt: skip
    if args.max_iter < 1:
        raise BadInput(f"--max-iter {args.max_iter}: must be at least 1")
    if args.starts < 1:
        raise BadInput(f"--starts {args.starts}: must be at least 1")
    keys = [k.strip() for k in args.fit.split(",") if k.strip()]
    channels = [c.strip() for c in args.channels.split(",") if c.strip()] if args.channels else None
    sigma = {k: finite_float(v, f"--sigma {k}") for k, v in _pairs(args.sigma, "--sigma").items()}
    bounds = {}
    for item in args.bounds or ():
        key, sep, rng = item.partition("=")
        lo, sep2, hi = rng.partition(":")
        if not sep or not sep2:
            raise BadInput(f"--bounds {item!r}: expected KEY=LO:HI")
        what = f"--bounds {key}"
        bounds[key.strip()] = (finite_float(lo, what), finite_float(hi, what))
    check_keys(keys, "--fit")
    check_params_command(args)
    start_library()
    from ..identify import identify, load_log, parse_channel_map
    from ..io import load_command, load_params

    mapping = parse_channel_map(args.map)
    params = load_params(args.params)
    commands = [None] * len(args.log)
    if args.command:
        if len(args.command) not in (1, len(args.log)):
            raise BadInput(f"--command given {len(args.command)} times for {len(args.log)} "
                           "logs: give it once, or once per --log")  # fmt: skip
        loaded = [load_command(c) for c in args.command]
        commands = loaded * len(args.log) if len(loaded) == 1 else loaded
    logs = [
        load_log(path, channel_map=mapping, rate=args.rate, max_gap=args.max_gap,
                 need_command=commands[i] is None, channels=channels)
        for i, path in enumerate(args.log)
    ]  # fmt: skip

    def progress(it: int, loss: float, text: str) -> None:
        print(f"ddts identify: iteration {it}: loss {loss:.6e}, {text}", file=sys.stderr,
              flush=True)  # fmt: skip

    say(f"fitting {len(keys)} key(s) to {len(logs)} log(s): the first iteration compiles the "
        "residuals and their Jacobian (cached for later runs) ...")
    from ..identify import FitError

    try:
        result = identify(
            logs, params, keys, channels=channels, sigma=sigma or None, bounds=bounds or None,
            commands=commands, optimizer=args.optimizer, max_iter=args.max_iter,
            starts=args.starts, learning_rate=args.learning_rate, skip=args.skip,
            progress=progress,
        )  # fmt: skip
    except FitError as err:  # no accepted point: nothing to report, nothing written
        fail(f"{err}; no fit")
        return EXIT_FAILED
    finite = all(math.isfinite(float(v)) for v in result.estimate)
    usable = finite and (result.converged or args.accept_unconverged)

    outputs = []
    if args.out is not None and usable:
        from ..identify import fitted_values, write_fitted_toml

        # the input file (or the embedded reference) with only the fitted values replaced
        outputs.append((args.out, lambda path: write_fitted_toml(args.params, path,
                                                                 fitted_values(result))))
    if args.report is not None:
        text = json.dumps(result.report(), indent=2, allow_nan=True) + "\n"
        outputs.append((args.report, bytes_writer(text.encode())))
    if args.plot is not None:
        from ..identify import build_problem, plot_fit

        problem, _ = build_problem(logs, params, keys, channels=channels, sigma=sigma or None,
                                   bounds=bounds or None, commands=commands,
                                   skip=args.skip)  # fmt: skip
        fig = plot_fit(problem, result, title=f"ddts identify: {args.log[0]}")
        outputs.append((args.plot, figure_writer(fig)))

    from ..identify import format_report

    print(format_report(result, warnings=False))
    for w in result.warnings:
        print(f"ddts identify: warning: {w}", file=sys.stderr)
    write_outputs(outputs)
    if not usable:
        why = ("a fitted value is not finite" if not finite else
               f"not converged after {result.iterations} iterations ({result.stopped})")
        kept = "" if args.out is None else f"; {args.out} not written"
        hint = "" if not finite else "; raise --max-iter, or pass --accept-unconverged"
        fail(f"no usable fit: {why}{kept}{hint}")
        return EXIT_FAILED
    return EXIT_OK


SUBCOMMAND = Subcommand(
    name="identify",
    help="fit facility parameters to recorded test logs (error bars, plot)",
    description="Fit chosen facility parameters so that the simulation reproduces recorded\n"
    "test logs: weighted least squares with Levenberg-Marquardt (Jacobians by forward-mode\n"
    "autodiff through the solve) or Adam, with standard errors and 95% intervals.",
    epilog=_EPILOG,
    add_arguments=_add_arguments,
    run=_run,
    # not single-kernel loops: Adam's gradient is reverse mode (wrong under them with jaxlib
    # 0.10.1), and with Levenberg-Marquardt the six-key fit of benchmarks/latency.py stopped
    # on a plateau under them (benchmarks/verb_loops_ab.py's first run; `_workers.py`)
)

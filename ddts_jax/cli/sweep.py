"""`ddts sweep`: Monte-Carlo parameter sweeps (`ddts_jax.sweep`)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ._common import (
    EXIT_OK,
    PLOT_SUFFIXES,
    BadInput,
    Subcommand,
    add_params_command,
    check_keys,
    check_outputs,
    check_params_command,
    fail,
    figure_writer,
    load_params_command,
    non_negative_float,
    positive_float,
    positive_int,
    say,
    write_outputs,
)


def _vary(text: str) -> tuple[str, str]:
    key, sep, dist = text.partition("=")
    if not sep or not key.strip() or not dist.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=DIST (e.g. hydraulics.beta_e="
                                         f"uniform:5e8:9e8), got {text!r}")  # fmt: skip
    return key.strip(), dist.strip()


def _rtol(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"must lie between 0 and 1, got {text!r}")
    return value


_EPILOG = """\
distributions (--vary KEY=DIST, KEY a scalar dotted key of the parameter file):
  uniform:LO:HI            LO < HI
  normal:MEAN:SD           SD > 0
  lognormal:MEDIAN:SIGMA   SIGMA of the natural log; MEDIAN, SIGMA > 0
  truncnormal:MEAN:SD:LO:HI
  grid:V1,V2,...           grids of several keys form their product; every grid point is
                           combined with every draw: N = n x grid size (sample i is draw
                           i // G at grid point i % G); with grids only --n defaults to 1
  samplers: random (numpy PCG64), lhs, sobol (scipy.stats.qmc, scrambled), all seeded

solvers: by default every sample has its own adaptive Tsit5 step (--rtol, --max-steps), or
  with --shared-step each chunk shares one (simulate_batch).  --accuracy METRES takes fixed
  Tsit5 steps (fixed_step_batch) instead: the largest step of the table measured for the
  reference facility and the default sine command (benchmarks/matched_accuracy.json) whose
  leg-length error stays within METRES; the metrics and histories are taken at the same
  --rate times (Tsit5's dense output).  Each step's embedded error estimate is checked:
  a sample whose estimate exceeds METRES (the step went unstable or is too large for it)
  or whose state turns non-finite is redone with the adaptive solver (rtol 1e-6), never
  reported as a stroke failure; its row says solver = adaptive.  A different --accuracy
  is a different sweep.

results (--out FILE.parquet), one row per sample:
  sample, one column per varied key, max_leg_error, rms_leg_error (|l_p - l_c| over the
  six legs, t >= --settle), max_pose_error_<x_I..phi> (t >= --settle), max_abs_dp,
  min_stroke_margin, max_bending, n_steps, t_end, status ('ok' or the failure), with
  --accuracy solver (fixed / adaptive / none) and error_estimate (m), and with
  --gradients d_rms_leg_error/d_<key> (forward-mode autodiff), with --margins
  min_gain_margin, min_phase_margin (smallest over the six valve loops, both loop kinds;
  factor, deg) and the same per loop: _alone, _others_closed (docs/sweep.md).  Metrics
  are sampled at --rate and are NaN for failed samples.
  Chunks are written to <out>.parts/ as they finish: rerunning an interrupted sweep with the
  same command resumes it and ends with the same file as an uninterrupted run.  A
  different sweep against an existing output is refused.

time histories (--histories FILE.h5 --history-rate HZ): dataset 'histories' (sample x time
  x channel), 't', 'sample', attribute 'channels'.  --rate must be a multiple of HZ.

exit status: 0 success (failed samples are data, reported in their rows), 2 bad input
  ('control' missing for --margins)
"""


def _add_arguments(p: argparse.ArgumentParser) -> None:
    add_params_command(p)
    p.add_argument("--t1", metavar="S", type=positive_float("seconds"), required=True,
                   help="horizon of every simulation, s")
    p.add_argument("--vary", metavar="KEY=DIST", type=_vary, action="append", required=True,
                   help="a varied key and its distribution (repeat for several; see below; "
                        "'ddts params' lists the keys)")
    p.add_argument("--n", metavar="N", type=positive_int("--n"), default=None,
                   help="draws from the non-grid distributions (default 1 when every key is "
                        "a grid; otherwise required)")
    p.add_argument("--sampler", choices=("random", "lhs", "sobol"), default="random",
                   help="how the non-grid distributions are drawn: random (numpy PCG64), lhs "
                        "(Latin hypercube) or sobol (scrambled Sobol'; n a power of 2 is "
                        "balanced); default random")
    p.add_argument("--seed", metavar="S", type=int, default=0,
                   help="seed of the sampler: the same seed gives the same samples "
                        "(default 0)")
    p.add_argument("--settle", metavar="S", type=non_negative_float("seconds"), default=None,
                   help="ignore t < S in the tracking-error metrics, s (default 1, or t1/2 "
                        "for runs shorter than 2 s)")
    p.add_argument("--rate", metavar="HZ", type=positive_float("Hz"), default=1000.0,
                   help="sample rate of the metrics, Hz (default 1000)")
    p.add_argument("--chunk", metavar="C", type=positive_int("--chunk"), default=None,
                   help="samples per vmapped batch (default 32; with --accuracy 128)")
    p.add_argument("--accuracy", metavar="METRES", type=positive_float("metres"),
                   default=None,
                   help="solve with fixed Tsit5 steps (fixed_step_batch, several times the "
                        "throughput, benchmarks/sweep_results.json) of the largest step "
                        "that keeps the leg lengths within METRES, from the step table "
                        "measured on the reference facility and the default sine command "
                        "(benchmarks/matched_accuracy.json); a sample whose embedded "
                        "error estimate exceeds METRES is redone with the adaptive solver "
                        "(column solver); metrics at the same --rate times; not with "
                        "--shared-step, --rtol, --max-steps (default: the adaptive solver, "
                        "--rtol)")
    p.add_argument("--rtol", metavar="R", type=_rtol,
                   default=None,
                   help="relative (and absolute) tolerance of the adaptive solver "
                        "(default 1e-6)")
    p.add_argument("--shared-step", action="store_true",
                   help="solve each chunk as one system with a shared step size "
                        "(simulate_batch): faster (benchmarks/sweep_results.json); values "
                        "then depend on the chunk within the tolerance; not with --gradients "
                        "(default: off, one adaptive step per sample)")
    p.add_argument("--max-steps", metavar="K", type=positive_int("--max-steps"), default=None,
                   help="adaptive solver step budget per sample (default 1500 t1 + 500)")
    p.add_argument("--gradients", action="store_true",
                   help="add d(rms_leg_error)/d(key) per sample (forward-mode autodiff)")
    p.add_argument("--margins", action="store_true",
                   help="add the loop-margin metrics min_gain_margin, min_phase_margin (and "
                        "per loop: _alone, _others_closed): the smallest over the six valve "
                        "loops at each sample's equilibrium, as ddts modes --margins; host "
                        "side, one linearisation per sample; needs the optional package "
                        "'control' (default: off)")
    p.add_argument("--out", metavar="FILE.parquet", type=Path, required=True,
                   help="results, one row per sample (required; see below); an interrupted "
                        "sweep rerun with the same command resumes into it")
    p.add_argument("--histories", metavar="FILE.h5", type=Path, default=None,
                   help="also keep time histories in this HDF5 file (default: none; needs "
                        "--history-rate)")
    p.add_argument("--history-rate", metavar="HZ", type=positive_float("Hz"), default=None,
                   help="sample rate of the histories, Hz; must divide --rate (default: none)")
    p.add_argument("--history-channels", metavar="LIST", default="pose,l_p,dp",
                   help="comma-separated: pose, cmd_pose, l_p, ldot_p, l_c, p1, p2, dp "
                        "(default pose,l_p,dp)")
    p.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local: this machine, --workers processes pinned one per core; dask: "
                        "a Dask LocalCluster or --scheduler (default local)")
    p.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="an existing Dask scheduler (default: start a LocalCluster)")
    p.add_argument("--workers", metavar="K", type=positive_int("--workers"), default=1,
                   help="worker processes (local: spawned, one per core; dask: LocalCluster "
                        "workers); default 1")
    p.add_argument("--plot", metavar="FILE", type=Path, default=None,
                   help="figure (.png, .pdf or .svg): metric distributions and their "
                        "scatter against each varied key (default: none)")
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (there is none anyway when stderr is not a terminal)")


def _check_accuracy(args: argparse.Namespace) -> None:
    """`--accuracy` against the step table and the adaptive-only flags (no JAX needed)."""
    from ..solving import step_for_accuracy

    for flag, given in (("--shared-step", args.shared_step), ("--rtol", args.rtol is not None),
                        ("--max-steps", args.max_steps is not None)):  # fmt: skip
        if given:
            raise BadInput(f"--accuracy with {flag}: {flag} belongs to the adaptive solver; "
                           "--accuracy takes fixed steps from the measured step table "
                           "(drop one of them)")  # fmt: skip
    try:
        step_for_accuracy(args.accuracy)
    except ValueError as err:
        raise BadInput(f"--accuracy {args.accuracy:g}: {err}, measured for the reference "
                       "facility and sine command in benchmarks/matched_accuracy.json; ask "
                       "for a larger accuracy or leave --accuracy out (adaptive solver, "
                       "--rtol)") from None  # fmt: skip


def _run(args: argparse.Namespace) -> int:
    check_outputs((args.out, "output file", (".parquet",)),
                  (args.plot, "plot file", PLOT_SUFFIXES),
                  (args.histories, "histories file", (".h5", ".hdf5")))  # fmt: skip
    if args.scheduler is not None and args.engine != "dask":
        raise BadInput("--scheduler needs --engine dask")
    if args.accuracy is not None:
        _check_accuracy(args)
    if args.margins:
        try:
            import control  # noqa: F401
        except ImportError:
            raise BadInput("--margins needs the optional package 'control' (python-control): "
                           "pip install 'ddts-jax[control]'") from None
    vary: dict[str, str] = {}
    for key, dist in args.vary:
        if key in vary:
            raise BadInput(f"--vary {key}: given twice")
        vary[key] = dist
    check_keys(vary, "--vary")
    check_params_command(args)
    from ..sweep import PartStore, SweepSpec, run_sweep, summary

    params, command = load_params_command(args)
    spec = SweepSpec(
        params, command, args.t1, vary, n=args.n, sampler=args.sampler, seed=args.seed,
        settle=min(1.0, args.t1 / 2) if args.settle is None else args.settle,
        rate=args.rate, chunk=args.chunk, shared_step=args.shared_step, max_steps=args.max_steps,
        rtol=args.rtol, gradients=args.gradients, history_rate=args.history_rate,
        history_channels=tuple(c.strip() for c in args.history_channels.split(",") if c.strip()),
        accuracy=args.accuracy, margins=args.margins,
    )  # fmt: skip
    solver = (f"fixed Tsit5 steps of {spec.fixed_step * 1e3:g} ms (accuracy {spec.accuracy:g} m)"
              if spec.accuracy is not None else f"adaptive Tsit5, rtol {spec.rtol:g}")
    print(f"ddts sweep: {spec.n_samples} samples in {spec.n_chunks} chunks of {spec.chunk}, "
          f"t1 = {spec.t1:g} s, {solver}, engine {args.engine} ({args.workers} worker(s))",
          flush=True)  # fmt: skip
    store = PartStore(spec, args.out, args.histories)
    store.check()  # a different sweep in --out is refused here, naming what differs
    if store.finished:
        say(f"{args.out} already holds this sweep: nothing to compute")
    elif store.done():
        say(f"resuming: {store.done()} of {spec.n_chunks} chunks already done in {store.dir}")
    # Ctrl-C is noted by the handler and acted on when the next chunk is stored: a
    # KeyboardInterrupt raised at an arbitrary point can land in a garbage-collector callback
    # of JAX, where Python prints it and drops it.  A second Ctrl-C stops at once.
    pressed: list[int] = []

    def on_sigint(signum, frame):
        if pressed:
            raise KeyboardInterrupt
        pressed.append(signum)

    def on_chunk(index):
        if pressed:
            raise KeyboardInterrupt

    import signal
    import threading

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, on_sigint) if main_thread else None
    try:
        table = run_sweep(
            spec, args.out, histories=args.histories, engine=args.engine, workers=args.workers,
            scheduler=args.scheduler, progress=not args.no_progress and sys.stderr.isatty(),
            on_chunk=on_chunk,
        )  # fmt: skip
    except KeyboardInterrupt:
        fail(f"sweep: interrupted; {store.done()} of {spec.n_chunks} chunks are kept in "
             f"{store.dir}; rerun the same command to resume")  # fmt: skip
        return 130
    finally:
        if main_thread:
            signal.signal(signal.SIGINT, previous)
    print(summary(table, spec))
    print(f"ddts: wrote {args.out}")
    if args.histories is not None:
        print(f"ddts: wrote {args.histories}")
    if args.plot is not None:
        from ..sweep import plot_sweep

        write_outputs([(args.plot, figure_writer(plot_sweep(table, spec.keys), dpi=80))])
    return EXIT_OK


SUBCOMMAND = Subcommand(
    name="sweep",
    help="Monte-Carlo parameter sweep: vmapped chunks, Parquet rows, resumable, local or Dask",
    description="Run many simulations of one facility with varied parameters and record\n"
    "tracking metrics per sample (docs/sweep.md).",
    epilog=_EPILOG,
    add_arguments=_add_arguments,
    run=_run,
)

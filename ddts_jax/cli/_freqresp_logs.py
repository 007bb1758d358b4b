"""`ddts freqresp --from-log`: H1 frequency responses from logs, beside the linear model."""

from __future__ import annotations

import argparse

import numpy as np

from ._common import (
    EXIT_OK,
    PLOT_SUFFIXES,
    BadInput,
    check_outputs,
    check_params_command,
    csv_writer,
    figure_writer,
    say,
    start_library,
    write_outputs,
)


def run_from_logs(args: argparse.Namespace) -> int:
    check_outputs((args.out, "output file", (".csv",)), (args.plot, "plot file", PLOT_SUFFIXES),
                  (args.plot_legs, "plot file", PLOT_SUFFIXES))  # fmt: skip
    if not 0 <= args.overlap < 1:
        raise BadInput(f"--overlap {args.overlap:g}: must be in [0, 1)")
    if not 0 < args.coherence < 1:
        raise BadInput(f"--coherence {args.coherence:g}: must be in (0, 1)")
    if not (np.isfinite(args.skip) and args.skip >= 0):
        raise BadInput(f"--skip {args.skip:g}: must be a non-negative number of seconds")
    try:
        from scipy.signal import get_window

        get_window(args.window, 16)
    except (ValueError, TypeError) as err:
        raise BadInput(f"--window {args.window}: {err}") from None
    check_params_command(args)
    start_library()
    from ..analysis import (
        centre_pose,
        compare_with_model,
        frf_from_logs,
        frf_rows,
        model_frf,
        select_excited,
        without_friction_band,
    )
    from ..identify import parse_channel_map
    from ..io import load_params

    params = load_params(args.params)
    if args.no_friction_band:
        params = without_friction_band(params)
    cmap = parse_channel_map(args.map)
    say(f"estimating H1 from {len(args.from_log)} log(s) (scipy.signal.csd, {args.window}) ...")
    est = frf_from_logs(args.from_log, params, window=args.window, segment=args.segment,
                        overlap=args.overlap, skip=args.skip, channel_map=cmap)  # fmt: skip
    pose = centre_pose(args.from_log, cmap)
    say("the linear model at the mean commanded pose of the first log ...")
    try:
        G = {g: model_frf(params, pose, e.frequency_hz[1:], g) for g, e in est.items()}
    except ValueError as err:  # the centre pose outside the stroke
        raise BadInput(str(err)) from None
    files, rows = [], []
    for g, e in est.items():
        Gm = select_excited(np.concatenate([G[g][:1] * np.nan, G[g]]), e)  # no model at 0 Hz
        print(f"ddts: {g}: {len(e.inputs)} excited input(s) ({', '.join(e.inputs)}), "
              f"{e.n_averages} segments of {e.segment_s:.4g} s averaged, resolution "
              f"{1 / e.segment_s:.4g} Hz")  # fmt: skip
        for out, inp, dg, dp, n in compare_with_model(e, Gm, args.coherence):
            print(f"ddts:   {out} / {inp}: coherence > {args.coherence:g} at {n} frequencies; "
                  f"largest difference to the model {dg:.3g} dB, {dp:.3g} deg")  # fmt: skip
        rows += frf_rows(e, Gm)
    if args.out is not None:
        from ..analysis import FRF_COLUMNS

        files.append((args.out, csv_writer(FRF_COLUMNS, rows)))
    for g, path in (("pose", args.plot), ("legs", args.plot_legs)):
        if path is None:
            continue
        if g not in est:
            raise BadInput(f"--plot-legs {path}: the logs have no leg lengths l_p_1 ... l_p_6")
        from ..analysis import dense_grid, plot_frf

        e = est[g]
        fd = dense_grid(max(e.frequency_hz[1], 0.1), e.frequency_hz.max())
        Gd = select_excited(model_frf(params, pose, fd, g), e)
        title = ("Commanded pose -> table pose" if g == "pose"
                 else "Commanded leg length -> leg length")  # fmt: skip
        band = "F_f = 0" if args.no_friction_band else "coulomb band linearised"
        fig = plot_frf(e, [(fd, Gd, f"linear model ({band})")], threshold=args.coherence,
                       title=title)  # fmt: skip
        files.append((path, figure_writer(fig)))
    write_outputs(files)
    return EXIT_OK

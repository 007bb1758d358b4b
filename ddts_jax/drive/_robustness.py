"""`robustness`: how much of a drive's improvement survives on facilities that are not the
one it was computed on."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..model._commands import POSE_NAMES, AbstractCommand, TableCommand
from ..model._params import Params
from ..solving._simulate import sample_times, simulate
from ._grid import sample_command, table_command
from ._iterate import axes_indices, peak_error
from ._limits import solution_failure
from ._robust import ROBUST_KEYS, ROBUST_REL, batch_solutions, perturbed_facilities


def robustness(
    params: Params,
    target: AbstractCommand,
    drive: TableCommand,
    t1: float | None = None,
    *,
    keys: Sequence[str] = ROBUST_KEYS,
    rel: float = ROBUST_REL,
    settle: float = 0.0,
    axes: Sequence[str] | None = None,
    rate: float = 1000.0,
    rtol: float = 1e-6,
) -> dict:
    """Replay `drive` and the plain command (the target on the drive's knots) on the
    corners of `perturbed_facilities(params, keys, rel)` and on `params` itself.

    **Returns:** a dict (plain values): `keys`, `rel`, `factors` (per facility, the factor
    on each key), `peak_error_plain`, `peak_error_drive`, `improvement` (per facility),
    `nominal` (the same three for `params`), `min_improvement`, `kept` (per facility,
    log(improvement) / log(nominal improvement): the fraction of the improvement, in
    decades, that survives), `min_kept`, and the status of every run (`status_plain`,
    `status_drive` per facility, `status_nominal`: "ok" or the failure with its time; a
    failed run's peak error is infinite).
    """
    ax = axes_indices(axes)
    tk = np.asarray(drive.knots)
    t1 = float(tk[-1]) if t1 is None else float(t1)
    tf = sample_times(0.0, t1, rate)
    r_f = sample_command(target, tf)
    plain = table_command(tk, sample_command(target, tk), target.external)
    batch, factors = perturbed_facilities(params, keys, rel)
    out = {"keys": list(keys), "rel": float(rel), "factors": factors.tolist()}
    peaks, status = {}, {}
    for name, cmd in (("plain", plain), ("drive", drive)):
        sols = batch_solutions(batch, cmd, t1, rate, rtol)
        peaks[name] = [peak_error(r_f - s.pose, tf, settle, ax) for s in sols]
        fails = [solution_failure(params, s, facility=i) for i, s in enumerate(sols)]
        status[name] = [f.message() if f is not None else "ok" for f in fails]
        nom = simulate(params, cmd, t1, rate=rate, rtol=rtol, throw=False)
        peaks[f"nominal_{name}"] = peak_error(r_f - np.asarray(nom.pose), tf, settle, ax)
        f = solution_failure(params, nom)
        status[f"nominal_{name}"] = f.message() if f is not None else "ok"
    imp = [a / b for a, b in zip(peaks["plain"], peaks["drive"], strict=True)]
    nominal_imp = peaks["nominal_plain"] / peaks["nominal_drive"]
    kept = [float(np.log(i) / np.log(nominal_imp)) for i in imp]
    out |= {
        "axes": [POSE_NAMES[j] for j in ax],
        "peak_error_plain": peaks["plain"],
        "peak_error_drive": peaks["drive"],
        "improvement": imp,
        "nominal": {"peak_error_plain": peaks["nominal_plain"],
                    "peak_error_drive": peaks["nominal_drive"], "improvement": nominal_imp},
        "min_improvement": float(min(imp)),
        "kept": kept,
        "min_kept": float(min(kept)),
        "status_plain": status["plain"],
        "status_drive": status["drive"],
        "status_nominal": {"plain": status["nominal_plain"], "drive": status["nominal_drive"]},
    }  # fmt: skip
    return out

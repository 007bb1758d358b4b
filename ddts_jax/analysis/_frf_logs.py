"""Frequency responses estimated from recorded logs (H1, Welch averaging), and the linear
model's response to hold them against.

The H1 estimator with several inputs (Bendat & Piersol, Random Data, ch. 7):
    Sxx = E[X X^H] (nu x nu),  Syx = E[Y X^H] (ny x nu),  H1 = Syx Sxx^-1,
and the multiple coherence of output i, gamma_i^2 = (H1 Sxx H1^H)_ii / Syy_ii, the share of
its power that the inputs explain linearly (with one input: the ordinary coherence).  The
spectral densities are Welch averages (`scipy.signal.csd`; window, segment length and overlap
as given); several logs are averaged together (each weighted by its number of segments), so
the full matrix follows from several logs each exciting other axes, or from one log whose
axes are excited by uncorrelated signals (`random` or `multisine` with random phases).

Inputs are the logged command: the commanded pose (`cmd_x_I` ... `cmd_phi`), and for the
legs the commanded lengths l_c (the inverse kinematics of the commanded pose, eq 20).
Outputs: the table pose and, when logged, the leg lengths l_p.  Logs are read with
`identify.load_log` (any format `ddts identify` reads; `ddts simulate` output included).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .._errors import InputError
from ..model._commands import POSE_NAMES

LEG_OUT = tuple(f"l_p_{i}" for i in range(1, 7))
LEG_IN = tuple(f"l_c_{i}" for i in range(1, 7))
POSE_IN = tuple(f"cmd_{n}" for n in POSE_NAMES)
#: an input counts as excited when its variance is above this share of the largest one's
EXCITED_SHARE = 1e-8
#: a frequency counts as excited when every excited input's density there is above
#: `BAND_SHARE` of that input's largest density and above `EDGE_SHARE` of its largest
#: density within `EDGE_BINS` bins (elsewhere H1 is NaN and the coherence 0): the second
#: rule drops the bins just outside a band edge, which the window's leakage fills with a
#: little input and output power whose ratio is not the response at that frequency
BAND_SHARE = 1e-6
EDGE_SHARE = 0.05
EDGE_BINS = 4


class FRFEstimate(NamedTuple):
    """H1 estimate of outputs / inputs: `H[f, i, j]` = output i per input j (complex),
    `coherence[f, i]` the multiple coherence of output i (0 where not excited)."""

    group: str  # "pose" (commanded pose -> pose) or "legs" (l_c -> l_p)
    frequency_hz: np.ndarray
    H: np.ndarray
    coherence: np.ndarray
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    n_averages: int  # Welch segments averaged (overlapping: not independent)
    segment_s: float
    window: str
    sources: tuple[str, ...]

    def diagonal(self) -> list[tuple[int, int]]:
        """(output index, input index) of each excited input's own output (x_I <- cmd_x_I,
        l_p_3 <- l_c_3)."""
        out = []
        for j, name in enumerate(self.inputs):
            own = name[4:] if name.startswith("cmd_") else "l_p_" + name[4:]
            out.append((self.outputs.index(own), j))
        return out


def spectral_matrices(x: np.ndarray, y: np.ndarray, fs: float, *, window="hann",
                      nperseg: int, noverlap: int | None = None, detrend="constant"):  # fmt: skip
    """Welch estimates (f, Sxx (nf, nu, nu), Syx (nf, ny, nu), Syy (nf, ny)) of inputs
    x (n, nu) and outputs y (n, ny), by `scipy.signal.csd` (which returns E[conj(A) B]
    for csd(a, b): Sxx[:, j, k] = csd(x_k, x_j), Syx[:, i, k] = csd(x_k, y_i))."""
    from scipy.signal import csd

    kw = dict(fs=fs, window=window, nperseg=nperseg, noverlap=noverlap, detrend=detrend,
              axis=0)  # fmt: skip
    nu, ny = x.shape[1], y.shape[1]
    f, _ = csd(x[:, 0], x[:, 0], **kw)
    Sxx = np.zeros((f.size, nu, nu), dtype=complex)
    Syx = np.zeros((f.size, ny, nu), dtype=complex)
    for k in range(nu):
        _, Sxx[:, :, k] = csd(x[:, [k]], x, **kw)
        _, Syx[:, :, k] = csd(x[:, [k]], y, **kw)
    _, Syy = csd(y, y, **kw)
    return f, Sxx, Syx, Syy.real


def h1(Sxx, Syx, Syy, band: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(H1 (nf, ny, nu), multiple coherence (nf, ny)) from the spectral matrices; NaN and 0
    outside `band` (nf bool)."""
    nf, ny, nu = Syx.shape
    H = np.full((nf, ny, nu), np.nan, dtype=complex)
    coh = np.zeros((nf, ny))
    for i in np.flatnonzero(band):
        Hi = np.linalg.solve(Sxx[i].T, Syx[i].T).T  # Syx Sxx^-1
        H[i] = Hi
        explained = np.real(np.einsum("ij,jk,ik->i", Hi, Sxx[i], Hi.conj()))
        with np.errstate(invalid="ignore", divide="ignore"):
            coh[i] = np.clip(np.where(Syy[i] > 0, explained / Syy[i], 0.0), 0.0, 1.0)
    return H, coh


def excited_band(pxx: np.ndarray) -> np.ndarray:
    """(nf,) bool: the frequencies where every input of `pxx` (nf, nu) is excited (see
    `BAND_SHARE`, `EDGE_SHARE`)."""
    from scipy.ndimage import maximum_filter1d

    local = maximum_filter1d(pxx, size=2 * EDGE_BINS + 1, axis=0, mode="nearest")
    ok = (pxx > BAND_SHARE * pxx.max(axis=0)) & (pxx >= EDGE_SHARE * local)
    return np.all(ok, axis=1)


def _load(paths, channel_map, rate):
    from ..identify._logs import load_log

    logs = []
    for path in paths:
        log = load_log(path, channel_map=channel_map, rate=rate, need_command=False)
        if log.command is None:
            raise InputError(f"{path}: no command columns (cmd_x_I ... cmd_phi): the "
                             "frequency response needs the command that drove the test")
        missing = [n for n in POSE_NAMES if n not in log.channels]
        if missing:
            raise InputError(f"{path}: no column {missing[0]!r}: the frequency response "
                             "needs the table pose (x_I ... phi)")  # fmt: skip
        if logs and log.rate != logs[0].rate:
            raise InputError(f"{path}: sample rate {log.rate:g} Hz, the first log has "
                             f"{logs[0].rate:g} Hz")  # fmt: skip
        rate = log.rate
        logs.append(log)
    return logs


def _signals(log, params, skip: float):
    """(commanded pose (n, 6), pose (n, 6), l_c (n, 6) or None, l_p (n, 6) or None) of a
    log after `skip` seconds, gaps bridged by interpolation."""
    import jax
    import jax.numpy as jnp

    from ..model._kinematics import actuator_lengths

    t = log.t
    sel = t >= log.t0 + skip
    cmd = np.asarray(jax.vmap(log.command.pose)(jnp.asarray(t[sel])))

    def col(name):
        v, m = log.channels[name], log.masks[name]
        return np.interp(t, t[m], v[m])[sel]

    pose = np.stack([col(n) for n in POSE_NAMES], axis=1)
    if params is None or not all(n in log.channels for n in LEG_OUT):
        return cmd, pose, None, None
    l_c = np.asarray(jax.vmap(lambda p: actuator_lengths(params, p))(jnp.asarray(cmd)))
    l_p = np.stack([col(n) for n in LEG_OUT], axis=1)
    return cmd, pose, l_c, l_p


def frf_from_logs(
    paths: str | os.PathLike | Sequence[str | os.PathLike],
    params=None,
    *,
    window: str = "hann",
    segment: float | None = None,
    overlap: float = 0.75,
    skip: float = 0.0,
    channel_map: dict[str, str] | None = None,
) -> dict[str, FRFEstimate]:
    """H1 frequency responses and coherences from one or more logs.

    **Arguments:**
    - `paths`: log files (formats of `identify.load_log`), with the commanded pose
      (`cmd_x_I` ... `cmd_phi`) and the table pose; all at one sample rate.
    - `params`: the facility, for the leg responses (l_c from the commanded pose by the
      inverse kinematics); None, or logs without `l_p_1` ... `l_p_6`: pose only.
    - `window`: a `scipy.signal.get_window` name; `segment`: Welch segment length, s
      (default: the shortest log / 10, so about 37 segments at 75 % `overlap`); the
      frequency resolution is 1 / segment.  `skip`: seconds left out at each log's start.
    - `channel_map`: renames of log channels (`{name in the file: ddts name}`).

    **Returns:** `{"pose": FRFEstimate, "legs": FRFEstimate}` ("legs" when the logs have
    the leg lengths and excite the six leg commands independently).
    Only excited inputs (variance above `EXCITED_SHARE` of the largest) are kept; with
    several, their signals must not be fully correlated (else `InputError`).
    """
    if isinstance(paths, (str, os.PathLike)):
        paths = [paths]
    if not paths:
        raise InputError(argument="paths", value=[], what="need at least one log")
    logs = _load([str(p) for p in paths], channel_map, None)
    fs = logs[0].rate
    data = [_signals(log, params, skip) for log in logs]
    shortest = min(d[0].shape[0] for d in data)
    nperseg = int(round((segment if segment is not None else shortest / fs / 10) * fs))
    if nperseg < 8:
        raise InputError(argument="segment", value=segment,
                         what=f"{nperseg} samples at {fs:g} Hz; need at least 8")
    if nperseg > shortest:
        raise InputError(argument="segment", value=segment,
                         what=f"longer than the shortest log ({shortest / fs:g} s after skip)")
    if not 0 <= overlap < 1:
        raise InputError(argument="overlap", value=overlap, what="must be in [0, 1)")
    noverlap = int(round(overlap * nperseg))
    groups = {"pose": (0, 1, POSE_IN, POSE_NAMES)}
    if all(d[2] is not None for d in data):
        groups["legs"] = (2, 3, LEG_IN, LEG_OUT)
    out = {}
    for group, (ix, iy, in_names, out_names) in groups.items():
        var = sum(np.var(d[ix], axis=0) for d in data)
        excited = np.flatnonzero(var > EXCITED_SHARE * var.max()) if var.max() > 0 else []
        if len(excited) == 0:
            raise InputError(f"{paths[0]}: the command does not move: nothing to estimate")
        acc, n_avg = None, 0
        for d in data:
            x, y = d[ix][:, excited], d[iy]
            n_seg = 1 + (x.shape[0] - nperseg) // (nperseg - noverlap)
            f, *mats = spectral_matrices(x, y, fs, window=window, nperseg=nperseg,
                                         noverlap=noverlap)  # fmt: skip
            acc = [m * n_seg for m in mats] if acc is None else \
                [a + m * n_seg for a, m in zip(acc, mats)]
            n_avg += n_seg
        Sxx, Syx, Syy = (a / n_avg for a in acc)
        pxx = np.real(np.einsum("fjj->fj", Sxx))
        band = excited_band(pxx)
        cond = np.array([np.linalg.cond(S) if b else 0.0 for S, b in zip(Sxx, band)])
        if np.any(band) and np.median(cond[band]) > 1e10:
            if group == "legs":  # a pose excitation of fewer than six axes: no leg FRFs
                continue
            raise InputError(f"{paths[0]}: the excited inputs "
                             f"{', '.join(in_names[j] for j in excited)} are correlated; "
                             "excite them with uncorrelated signals (random, or multisine "
                             "with random phases) or in separate logs")  # fmt: skip
        H, coh = h1(Sxx, Syx, Syy, band)
        out[group] = FRFEstimate(group, f, H, coh, tuple(in_names[j] for j in excited),
                                 tuple(out_names), n_avg, nperseg / fs, str(window),
                                 tuple(str(p) for p in paths))  # fmt: skip
    return out


def centre_pose(paths, channel_map=None) -> np.ndarray:
    """The mean commanded pose of the first log (the operating point of the test)."""
    log = _load([str(paths[0] if not isinstance(paths, (str, os.PathLike)) else paths)],
                channel_map, None)[0]
    import jax
    import jax.numpy as jnp

    return np.asarray(jax.vmap(log.command.pose)(jnp.asarray(log.t))).mean(axis=0)


def model_frf(params, pose, frequency_hz, group: str = "pose", *, friction_band: bool = True
              ) -> np.ndarray:  # fmt: skip
    """The linear model's response (nf, 6, 6) at the static equilibrium of `pose`:
    commanded pose -> pose (`LinearModel.transfer`), or for `group="legs"` commanded leg
    lengths -> leg lengths, J G J^-1 with J = d l / d pose (eq 20) at `pose`."""
    import jax
    import jax.numpy as jnp

    from ..model._commands import ExternalLoad, StaticCommand
    from ..model._kinematics import actuator_lengths
    from ._linearize import linearize

    pose = jnp.asarray(pose, dtype=jnp.float64)
    model = linearize(params, StaticCommand(x0=pose, external=ExternalLoad.none()),
                      friction_band=friction_band)  # fmt: skip
    G = model.transfer(np.asarray(frequency_hz, dtype=float))
    if group == "pose":
        return G
    J = np.asarray(jax.jacfwd(lambda p: actuator_lengths(params, p))(pose))
    return J @ G @ np.linalg.inv(J)


def select_excited(G: np.ndarray, est: FRFEstimate) -> np.ndarray:
    """The model's (nf, ny, nu) entries for the estimate's outputs and excited inputs."""
    names_in = POSE_IN if est.group == "pose" else LEG_IN
    cols = [names_in.index(n) for n in est.inputs]
    return G[:, :, cols]


def compare_with_model(est: FRFEstimate, G: np.ndarray, threshold: float = 0.95):
    """Per diagonal term: (output, input, max |gain difference| dB, max |phase difference|
    deg, number of frequencies) where the coherence exceeds `threshold`; `G` the model at
    `est.frequency_hz` for the estimate's inputs (`select`)."""
    rows = []
    for i, j in est.diagonal():
        ok = est.coherence[:, i] > threshold
        r = est.H[ok, i, j] / G[ok, i, j]
        dg = float(np.abs(20 * np.log10(np.abs(r))).max()) if ok.any() else float("nan")
        dp = float(np.abs(np.degrees(np.angle(r))).max()) if ok.any() else float("nan")
        rows.append((est.outputs[i], est.inputs[j], dg, dp, int(ok.sum())))
    return rows


FRF_COLUMNS = ("group", "frequency_hz", "output", "input", "re", "im", "gain_db",
               "phase_deg", "coherence", "model_gain_db", "model_phase_deg")  # fmt: skip


def frf_rows(est: FRFEstimate, G: np.ndarray | None = None) -> list[list]:
    """Long-format rows (`FRF_COLUMNS`) of every output / excited input pair."""
    rows = []
    for i, out in enumerate(est.outputs):
        for j, inp in enumerate(est.inputs):
            h = est.H[:, i, j]
            with np.errstate(divide="ignore", invalid="ignore"):
                g, p = 20 * np.log10(np.abs(h)), np.degrees(np.angle(h))
                gm = 20 * np.log10(np.abs(G[:, i, j])) if G is not None else None
                pm = np.degrees(np.angle(G[:, i, j])) if G is not None else None
            for k, f in enumerate(est.frequency_hz):
                rows.append([est.group, float(f), out, inp, float(h[k].real), float(h[k].imag),
                             float(g[k]), float(p[k]), float(est.coherence[k, i]),
                             float(gm[k]) if gm is not None else float("nan"),
                             float(pm[k]) if pm is not None else float("nan")])  # fmt: skip
    return rows


def read_frf(path: str | os.PathLike, group: str = "pose") -> tuple[np.ndarray, np.ndarray]:
    """Read an FRF table written by `ddts freqresp --from-log --out` (`FRF_COLUMNS`):
    (frequency_hz (nf,), H (nf, 6, 6) complex, output per input in `POSE_NAMES` order, NaN
    where an entry is not in the file or not estimated).  `InputError` naming the file for a
    malformed table."""
    import csv

    source = str(path)
    outs = POSE_NAMES if group == "pose" else LEG_OUT
    ins = POSE_IN if group == "pose" else LEG_IN
    try:
        with open(path, encoding="utf-8", newline="") as fh:
            rows = list(csv.DictReader(fh))
    except FileNotFoundError:
        raise InputError(f"{source}: file not found") from None
    except (UnicodeDecodeError, csv.Error) as err:
        raise InputError(f"{source}: malformed FRF table: {err}") from None
    need = ("group", "frequency_hz", "output", "input", "re", "im")
    if not rows or any(c not in rows[0] for c in need):
        raise InputError(f"{source}: not an FRF table: need the columns {', '.join(need)} "
                         "(ddts freqresp --from-log ... --out FILE.csv)")  # fmt: skip
    entries = {}
    for k, r in enumerate(rows, start=2):
        if r["group"] != group:
            continue
        if r["output"] not in outs or r["input"] not in ins:
            raise InputError(f"{source}: line {k}: output {r['output']!r} / input "
                             f"{r['input']!r}: not a {group} FRF entry")  # fmt: skip
        try:
            f, re, im = float(r["frequency_hz"]), float(r["re"]), float(r["im"])
        except (TypeError, ValueError):
            raise InputError(f"{source}: line {k}: frequency_hz, re, im must be numbers, got "
                             f"{r['frequency_hz']!r}, {r['re']!r}, {r['im']!r}") from None
        entries[(f, outs.index(r["output"]), ins.index(r["input"]))] = complex(re, im)
    if not entries:
        raise InputError(f"{source}: no {group!r} rows in the FRF table")
    freqs = np.unique([key[0] for key in entries])
    H = np.full((freqs.size, 6, 6), np.nan, dtype=complex)
    for (f, i, j), h in entries.items():
        H[np.searchsorted(freqs, f), i, j] = h
    return freqs, H

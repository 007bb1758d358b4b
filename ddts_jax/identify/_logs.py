"""Recorded test logs: reading, channel mapping, checks, resampling and masking (host side).

A log is a table of time-stamped channels: `t` (s) plus any of the `ddts simulate` output
columns (`x_I` ... `phi`, `l_p_i`, `ldot_p_i`, `p1_i`, `p2_i`, `dp_i`, SI units) and the
command that drove the test as `cmd_x_I` ... `cmd_phi` columns.  Other columns are ignored.
`load_log` reads one (format by suffix), checks it, and resamples it onto a uniform grid
t0 + k/rate: each channel is interpolated linearly between its valid samples, and a grid point
is *masked* (weight 0 in the loss) when the channel is NaN there or when the valid samples
around it are further apart than `max_gap` (a dropout, not jitter).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .._errors import InputError, one_line
from ..model._commands import POSE_NAMES, AbstractCommand, TableCommand
from ..model._schema import did_you_mean

#: measurable channel groups: name -> the log columns of the group.
CHANNEL_GROUPS: dict[str, tuple[str, ...]] = {
    "pose": tuple(POSE_NAMES),
    "l_p": tuple(f"l_p_{i}" for i in range(1, 7)),
    "ldot_p": tuple(f"ldot_p_{i}" for i in range(1, 7)),
    "p1": tuple(f"p1_{i}" for i in range(1, 7)),
    "p2": tuple(f"p2_{i}" for i in range(1, 7)),
    "dp": tuple(f"dp_{i}" for i in range(1, 7)),
}
COMMAND_COLUMNS: tuple[str, ...] = tuple(f"cmd_{n}" for n in POSE_NAMES)
#: the default channels to fit (those of them that the log has).
DEFAULT_CHANNELS = ("l_p", "dp", "pose")

LOG_SUFFIXES: dict[str, str] = {
    ".csv": "csv",
    ".parquet": "parquet",
    ".h5": "hdf5",
    ".hdf5": "hdf5",
    ".mat": "mat",
    ".mf4": "mdf",
    ".mdf": "mdf",
    ".tdms": "tdms",
}

#: default largest spacing of valid samples bridged by interpolation, in sample periods.
DEFAULT_MAX_GAP = 1.5


def column_group(column: str) -> str | None:
    """The channel group of a log column (`"dp_3"` -> `"dp"`), or None."""
    for group, cols in CHANNEL_GROUPS.items():
        if column in cols:
            return group
    return None


def channel_names() -> list[str]:
    """Every name `channels=` / `--channels` accepts: the groups, then their columns."""
    return [*CHANNEL_GROUPS, *(c for cols in CHANNEL_GROUPS.values() for c in cols)]


def check_channel(name: str) -> None:
    """`InputError` with the closest valid name for a name that is neither a channel group
    nor a column (e.g. `lp`: did you mean 'l_p'?)."""
    if name in CHANNEL_GROUPS or column_group(name) is not None:
        return
    raise InputError(argument="channels", value=name,
                     what=f"unknown channel (groups: {', '.join(CHANNEL_GROUPS)}, or a column "
                          f"such as l_p_3){did_you_mean(name, channel_names())}")  # fmt: skip


@dataclasses.dataclass(frozen=True)
class Log:
    """A log resampled onto the uniform grid `t = t0 + arange(n) / rate`.

    `channels[name]` holds the resampled values (NaN where masked) and `masks[name]` is True
    where a sample is valid.  `command` is the tabulated command from the `cmd_*` columns
    (None when the log has none).  `source` names the file.
    """

    source: str
    t0: float
    rate: float
    n: int
    channels: dict[str, np.ndarray]
    masks: dict[str, np.ndarray]
    command: AbstractCommand | None

    @property
    def t(self) -> np.ndarray:
        return self.t0 + np.arange(self.n) / self.rate

    @property
    def t1(self) -> float:
        return self.t0 + (self.n - 1) / self.rate


# --- reading -------------------------------------------------------------------------------


def read_log_table(path: str | os.PathLike) -> tuple[tuple[str, ...], list[np.ndarray]]:
    """Read a log file as (column names, 1-D float64 arrays); the suffix picks the reader.

    Raises `InputError` naming the file for an unknown suffix, a missing or malformed file,
    or a missing optional reader (with the extra to install).  A CSV value that is not a
    number is reported with the file's line number and the column name.
    """
    return _read_log_table(path)[:2]


def _read_log_table(path):
    """(columns, arrays, where): `where(i)` says where data row i is in the file (`line 57`
    for CSV, `sample 56` otherwise), for messages."""
    source = str(path)
    suffix = Path(path).suffix.lower()
    fmt = LOG_SUFFIXES.get(suffix)
    if fmt is None:
        got = f"suffix {suffix!r}" if suffix else "no suffix"
        raise InputError(f"{source}: unknown log format ({got}; use one of "
                         f"{', '.join(LOG_SUFFIXES)})")  # fmt: skip
    if not Path(path).exists():
        raise InputError(f"{source}: file not found")
    if not Path(path).is_file():
        raise InputError(f"{source}: not a file")
    try:
        if fmt in ("csv", "parquet", "hdf5"):
            from ..io._results import read_table_lines

            columns, data, lines = read_table_lines(path, what="log")
            return (tuple(columns), [data[:, i] for i in range(data.shape[1])],
                    _where(lines))  # fmt: skip
        if fmt == "mat":
            return (*_read_mat(path), _where(None))
        if fmt == "mdf":
            return (*_read_mdf(path), _where(None))
        return (*_read_tdms(path), _where(None))
    except InputError:
        raise
    except PermissionError:
        raise InputError(f"{source}: permission denied") from None
    except Exception as err:  # the readers' own errors: one line
        raise InputError(f"{source}: malformed {fmt} log: {one_line(err)}") from None


def _where(lines):
    if lines is None:
        return lambda i: f"sample {i + 1}"
    return lambda i: f"line {int(lines[i])}"


def _read_mat(path) -> tuple[tuple[str, ...], list[np.ndarray]]:
    from scipy.io import loadmat

    raw = loadmat(path, squeeze_me=True)
    columns, arrays = [], []
    for name, value in raw.items():
        if name.startswith("__"):
            continue
        arr = np.asarray(value)
        if arr.dtype.kind not in "fiub" or arr.ndim > 1:
            continue  # structs, strings, matrices: not channels
        columns.append(name)
        arrays.append(np.atleast_1d(arr).astype(np.float64))
    return tuple(columns), arrays


def _missing_extra(path, package: str) -> InputError:
    return InputError(f"{path}: reading this format needs the optional package {package!r}: "
                      "pip install 'ddts-jax[logs]'")  # fmt: skip


def _read_mdf(path) -> tuple[tuple[str, ...], list[np.ndarray]]:
    try:
        from asammdf import MDF
    except ImportError:
        raise _missing_extra(path, "asammdf") from None
    columns, arrays = [], []
    with MDF(str(path)) as mdf:
        names = [n for n in mdf.channels_db if not n.startswith("$")]
        signals = {}
        for name in names:
            sig = mdf.get(name)
            signals[name] = sig
        # One time base for the whole log: the master of the first channel; others are
        # interpolated onto it only when their time stamps differ.
        master = None
        for name, sig in signals.items():
            if np.asarray(sig.samples).dtype.kind not in "fiub":
                continue
            if master is None:
                master = np.asarray(sig.timestamps, dtype=np.float64)
            ts = np.asarray(sig.timestamps, dtype=np.float64)
            vals = np.asarray(sig.samples, dtype=np.float64)
            if ts.shape != master.shape or not np.array_equal(ts, master):
                vals = np.interp(master, ts, vals, left=np.nan, right=np.nan)
            if name == "t":
                continue
            columns.append(name)
            arrays.append(vals)
    if master is None:
        raise InputError(f"{path}: no numeric channels")
    return ("t", *columns), [master, *arrays]


def _read_tdms(path) -> tuple[tuple[str, ...], list[np.ndarray]]:
    try:
        from nptdms import TdmsFile
    except ImportError:
        raise _missing_extra(path, "npTDMS") from None
    columns, arrays = [], []
    tdms = TdmsFile.read(str(path))
    for group in tdms.groups():
        for channel in group.channels():
            data = np.asarray(channel[:])
            if data.dtype.kind not in "fiub":
                continue
            columns.append(channel.name)
            arrays.append(data.astype(np.float64))
    if "t" not in columns and arrays:
        # no explicit time channel: use the waveform timing of the first channel, if any
        first = next(iter(tdms.groups()[0].channels()))
        try:
            t = np.asarray(first.time_track(), dtype=np.float64)
        except Exception:
            t = None
        if t is not None and t.size == arrays[0].size:
            columns.insert(0, "t")
            arrays.insert(0, t)
    return tuple(columns), arrays


# --- checks and resampling ---------------------------------------------------------------


def parse_channel_map(items) -> dict[str, str]:
    """`["old=new", ...]` (or `"old=new,old2=new2"`) -> `{old: new}`; raises `InputError`."""
    out: dict[str, str] = {}
    for item in items or ():
        for part in str(item).split(","):
            if not part.strip():
                continue
            old, sep, new = part.partition("=")
            if not sep or not old.strip() or not new.strip():
                raise InputError(argument="channel_map", value=part,
                                 what="expected OLD=NEW (a log channel and its name)")
            out[old.strip()] = new.strip()
    return out


def load_log(
    path: str | os.PathLike,
    *,
    channel_map: Mapping[str, str] | None = None,
    rate: float | None = None,
    max_gap: float | None = None,
    need_command: bool = True,
    channels: tuple[str, ...] | None = None,
) -> Log:
    """Read, check and resample one log.

    **Arguments:**
    - `path`: `.csv`, `.parquet`, `.h5`/`.hdf5`, `.mat` (MATLAB v5, one variable per
      channel), `.mf4`/`.mdf` (ASAM MDF, needs `asammdf`) or `.tdms` (NI TDMS, needs
      `npTDMS`).
    - `channel_map`: `{name in the file: ddts name}` for logs whose channels are named
      otherwise (e.g. `{"time": "t", "LVDT1": "l_p_1"}`).
    - `rate`: grid rate, Hz; default the median sample rate of the log.
    - `max_gap`: the largest spacing of valid samples that is bridged by interpolation, s;
      default 1.5 median sample periods (so one lost sample is masked, jitter is not).
    - `need_command`: raise when the log has no `cmd_*` columns (pass False when the
      command comes from a file).
    - `channels`: channel groups or columns that must be present (e.g. `("l_p", "dp")`).

    **Returns:** a `Log`.  Raises `InputError` (file, channel, value) for a bad log: no `t`,
    time not increasing, too few samples, a requested channel missing, no command
    information, an all-NaN channel, values whose magnitude suggests wrong units.
    """
    source = str(path)
    names, arrays, where = _read_log_table(path)
    mapping = dict(channel_map or {})
    for old in mapping:
        if old not in names:
            raise InputError(argument="channel_map", value=f"{old}={mapping[old]}",
                             what=f"{source} has no channel {old!r}"
                                  f"{did_you_mean(old, names)}")
    names = tuple(mapping.get(n, n) for n in names)
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})[0]
        raise InputError(f"{source}: channel {dup!r} appears more than once (after renaming)")
    table = dict(zip(names, arrays))
    if "t" not in table:
        raise InputError(f"{source}: no time channel 't' (rename one to t, e.g. the command "
                         "line's --map NAME=t)")
    t = table["t"]
    sizes = {a.size for a in arrays}
    if len(sizes) != 1:
        raise InputError(f"{source}: channels have different lengths {sorted(sizes)}")
    if t.size < 4:
        raise InputError(f"{source}: t: {t.size} samples; a log needs at least 4")
    if not np.all(np.isfinite(t)):
        i = int(np.flatnonzero(~np.isfinite(t))[0])
        raise InputError(f"{source}: {where(i)}, column t: {t[i]}: time must be finite")
    dt = np.diff(t)
    if np.any(dt < 0):
        i = int(np.flatnonzero(dt < 0)[0]) + 1
        raise InputError(f"{source}: {where(i)}, column t: {float(t[i])!r} after "
                         f"{float(t[i - 1])!r} ({where(i - 1)}): time is not "
                         "increasing")  # fmt: skip
    # exact duplicate time stamps: merge them (mean of their valid values)
    t_u, first, counts = np.unique(t, return_index=True, return_counts=True)
    if t_u.size < 4:
        raise InputError(f"{source}: t: only {t_u.size} distinct sample times; need at least 4")
    relevant = [n for n in names if n != "t" and (column_group(n) or n in COMMAND_COLUMNS)]
    merged: dict[str, np.ndarray] = {}
    for name in relevant:
        col = table[name]
        if np.any(counts > 1):
            with np.errstate(invalid="ignore"):
                sums = np.add.reduceat(np.where(np.isfinite(col), col, 0.0), first)
                nums = np.add.reduceat(np.isfinite(col).astype(float), first)
                col = np.where(nums > 0, sums / np.maximum(nums, 1), np.nan)
        merged[name] = col
    t = t_u

    for name, col in merged.items():
        if not np.any(np.isfinite(col)):
            raise InputError(f"{source}: channel {name}: all values are NaN or missing")
        _check_units(source, name, col)

    # the uniform grid
    dts = np.diff(t)
    period = float(np.median(dts))
    if rate is None:
        # mean spacing of consecutive samples outside gaps (jitter averages out)
        rate = 1.0 / float(np.mean(dts[dts <= DEFAULT_MAX_GAP * period]))
        if abs(rate - round(rate)) < 1e-3 * rate:  # recorded at a whole number of Hz
            rate = float(round(rate))
    n = int(np.floor((t[-1] - t[0]) * rate * (1 + 1e-12))) + 1
    if n < 4:
        raise InputError(f"{source}: t: spans {t[-1] - t[0]:g} s, under 4 samples at {rate:g} Hz")
    grid = t[0] + np.arange(n) / rate
    gap = DEFAULT_MAX_GAP * period if max_gap is None else float(max_gap)

    chans, masks = {}, {}
    for name, col in merged.items():
        values, mask = _resample(t, col, grid, gap)
        chans[name], masks[name] = values, mask

    for want in channels or ():
        check_channel(want)
        cols = CHANNEL_GROUPS.get(want, (want,))
        missing = [c for c in cols if c not in chans]
        if missing:
            raise InputError(f"{source}: requested channel {want!r} missing: no column "
                             f"{missing[0]!r}")  # fmt: skip

    present = [c for c in COMMAND_COLUMNS if c in chans]
    command = None
    if present and len(present) < len(COMMAND_COLUMNS):
        missing = [c for c in COMMAND_COLUMNS if c not in chans]
        raise InputError(f"{source}: command columns incomplete: no {missing[0]!r} "
                         f"(need all of {', '.join(COMMAND_COLUMNS)})")  # fmt: skip
    if present:
        poses = []
        for c in COMMAND_COLUMNS:
            values, mask = chans.pop(c), masks.pop(c)
            poses.append(np.interp(grid, grid[mask], values[mask]))  # bridge any gap
        command = TableCommand.from_samples(grid, np.stack(poses, axis=1))
    elif need_command:
        raise InputError(f"{source}: no command information: the log has no cmd_x_I ... "
                         "cmd_phi columns; give the command with --command FILE")
    return Log(source=source, t0=float(grid[0]), rate=float(rate), n=n, channels=chans,
               masks=masks, command=command)  # fmt: skip


def _resample(t, col, grid, gap) -> tuple[np.ndarray, np.ndarray]:
    ok = np.isfinite(col)
    tv, xv = t[ok], col[ok]
    values = np.interp(grid, tv, xv)
    # bracketing valid samples of each grid point
    b = np.clip(np.searchsorted(tv, grid, side="left"), 0, tv.size - 1)
    exact = np.abs(tv[b] - grid) <= 1e-9 * max(gap, 1e-300)
    a = np.clip(b - 1, 0, tv.size - 1)
    inside = (grid >= tv[0]) & (grid <= tv[-1])
    bridged = (tv[b] - tv[a]) <= gap
    mask = inside & (exact | bridged)
    # grid points that coincide (to rounding) with a valid sample take it exactly
    values = np.where(exact, xv[b], values)
    values = np.where(mask, values, np.nan)
    return values, mask


def _check_units(source: str, name: str, col: np.ndarray) -> None:
    """Magnitude checks that catch logs in the wrong units (mm, MPa, bar, degrees)."""
    x = col[np.isfinite(col)]
    group = column_group(name)
    base = name[4:] if name.startswith("cmd_") else name
    peak = float(np.max(np.abs(x)))
    if group == "l_p":
        med = float(np.median(x))
        if not 0.5 <= med <= 10.0:
            raise InputError(f"{source}: channel {name} = {med:.6g} (median): leg lengths "
                             "outside [0.5, 10] m; wrong units (mm?)")  # fmt: skip
    elif group in ("p1", "p2", "dp"):
        if 0 < peak < 1e3:
            raise InputError(f"{source}: channel {name}: largest |value| {peak:.6g}: pressures "
                             "look like MPa or bar; expected Pa")  # fmt: skip
        if peak > 1e9:
            raise InputError(f"{source}: channel {name}: largest |value| {peak:.6g} Pa is "
                             "implausible (over 1 GPa); wrong units?")  # fmt: skip
    elif group == "ldot_p" and peak > 20.0:
        raise InputError(f"{source}: channel {name}: largest |value| {peak:.6g} m/s: leg "
                         "rates over 20 m/s; wrong units (mm/s?)")  # fmt: skip
    elif base in ("x_I", "y_I", "z_I") and peak > 10.0:
        raise InputError(f"{source}: channel {name}: largest |value| {peak:.6g} m: table "
                         "position over 10 m; wrong units (mm?)")  # fmt: skip
    elif base in ("theta", "psi", "phi") and peak > np.pi:
        raise InputError(f"{source}: channel {name}: largest |value| {peak:.6g} rad: angle "
                         "over pi; wrong units (degrees?)")  # fmt: skip


def estimate_sigma(values: np.ndarray, mask: np.ndarray) -> float:
    """Noise level of a uniformly sampled channel from its second differences.

    For white noise of standard deviation s on a smooth signal, x[k+1] - 2 x[k] + x[k-1] has
    standard deviation sqrt(6) s (the signal's curvature contributes ~ xddot / rate^2).  The
    estimate is robust: 1.4826 * MAD / sqrt(6).  Returns 0 when there are too few samples.
    """
    ok = mask[2:] & mask[1:-1] & mask[:-2]
    x = np.where(mask, values, 0.0)
    d2 = (x[2:] - 2 * x[1:-1] + x[:-2])[ok]
    if d2.size < 3:
        return 0.0
    return float(1.4826 * np.median(np.abs(d2 - np.median(d2))) / np.sqrt(6.0))

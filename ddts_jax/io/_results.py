"""Result files: a `Solution` as a table of channels, in CSV, Parquet or HDF5 (host side).

One layout for all three formats: 49 float64 columns, in this order (SI units, radians):

| columns                                   | meaning                                         |
|-------------------------------------------|-------------------------------------------------|
| `t`                                       | time, s                                         |
| `x_I`, `y_I`, `z_I`, `theta`, `psi`, `phi` | table pose (c.g. position, m; Euler angles, rad) |
| `cmd_x_I` ... `cmd_phi`                   | commanded pose, same units                      |
| `l_p_1` ... `l_p_6`                       | actuator lengths, m (eqs 111-114)               |
| `ldot_p_1` ... `ldot_p_6`                 | actuator rates, m/s                             |
| `l_c_1` ... `l_c_6`                       | commanded actuator lengths, m (eq 20)           |
| `p1_1` ... `p1_6`, `p2_1` ... `p2_6`      | cap- and rod-side pressures, Pa: deviations from |
|                                           | the valve null pressure p_s/2 (absolute          |
|                                           | P = p_s/2 + p; negative values are normal)       |
| `dp_1` ... `dp_6`                         | differential pressure p1 - p2, Pa               |

Formats, chosen by the file suffix (`RESULT_FORMATS`):

- `.csv`: a header line of column names, then one line per sample; every value is written
  with `repr` (the shortest decimal string that reads back to the same double), so a CSV
  round-trips exactly.  NaN and infinities are written `nan`, `inf`, `-inf`.
- `.parquet`: one float64 column per channel, in order (pyarrow).
- `.h5` / `.hdf5`: one 1-D float64 dataset per channel under the root group, and a root
  attribute `columns` holding the column order (HDF5 itself does not keep member order).

Every write is atomic: the file is written under a temporary name in the destination folder
and renamed over the destination, so a reader never sees a partial file and a failed write
leaves nothing behind.
"""

from __future__ import annotations

import io
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .._errors import InputError, one_line
from ..model._commands import POSE_NAMES
from ._atomic import atomic_write, atomic_write_bytes

#: column names of a result table, in order.
RESULT_COLUMNS: tuple[str, ...] = (
    "t",
    *POSE_NAMES,
    *(f"cmd_{n}" for n in POSE_NAMES),
    *(f"{channel}_{leg}" for channel in ("l_p", "ldot_p", "l_c", "p1", "p2", "dp")
      for leg in range(1, 7)),  # fmt: skip
)

#: file suffixes `save_results` and `read_results` understand, and the format of each.
RESULT_FORMATS: dict[str, str] = {
    ".csv": "csv",
    ".parquet": "parquet",
    ".h5": "hdf5",
    ".hdf5": "hdf5",
}


def result_format(path: str | os.PathLike) -> str:
    """The format (`"csv"`, `"parquet"` or `"hdf5"`) of a result file, from its suffix.

    Raises `InputError` for any other suffix.
    """
    suffix = Path(path).suffix.lower()
    try:
        return RESULT_FORMATS[suffix]
    except KeyError:
        choices = ", ".join(RESULT_FORMATS)
        got = f"suffix {suffix!r}" if suffix else "no suffix"
        raise InputError(f"{path}: unknown result format ({got}; use one of {choices})") from None


def results_table(solution) -> tuple[tuple[str, ...], np.ndarray]:
    """The channels of an unbatched `Solution` as `(RESULT_COLUMNS, data)`.

    `data` is a float64 array of shape `(len(solution.t), 49)`, columns in `RESULT_COLUMNS`
    order.
    """
    t = np.asarray(solution.t, dtype=np.float64)
    if t.ndim != 1:
        raise ValueError(f"results_table needs an unbatched Solution, got t of shape {t.shape}")
    blocks = [t[:, None]]
    for name in ("pose", "cmd_pose", "l_p", "ldot_p", "l_c", "p1", "p2", "dp"):
        block = np.asarray(getattr(solution, name), dtype=np.float64)
        if block.shape != (t.size, 6):
            raise ValueError(f"Solution.{name} has shape {block.shape}, expected {(t.size, 6)}")
        blocks.append(block)
    data = np.concatenate(blocks, axis=1)
    assert data.shape[1] == len(RESULT_COLUMNS)
    return RESULT_COLUMNS, data


def save_results(solution, path: str | os.PathLike) -> None:
    """Write an unbatched `Solution` as a result file; the suffix picks the format.

    See the module docstring for the columns and formats.  The write is atomic.  Raises
    `InputError` for an unknown suffix, and `OSError` if the file cannot be written.
    """
    columns, data = results_table(solution)
    write_table(path, columns, data)


def write_table(path: str | os.PathLike, columns: Sequence[str], data: np.ndarray) -> None:
    """Write a table of float64 columns (`data` of shape `(rows, len(columns))`) atomically."""
    fmt = result_format(path)
    columns = tuple(str(c) for c in columns)
    data = np.asarray(data, dtype=np.float64)
    if data.ndim != 2 or data.shape[1] != len(columns):
        raise ValueError(f"data of shape {data.shape} does not match {len(columns)} columns")
    if len(set(columns)) != len(columns):
        raise ValueError("column names must be unique")
    if fmt == "csv":
        atomic_write_bytes(path, _csv_bytes(columns, data))
    elif fmt == "parquet":
        atomic_write(path, lambda tmp: _write_parquet(tmp, columns, data))
    else:
        atomic_write(path, lambda tmp: _write_hdf5(tmp, columns, data))


def read_results(
    path: str | os.PathLike, *, what: str = "result file"
) -> tuple[tuple[str, ...], np.ndarray]:
    """Read a result file (any format of `save_results`) as `(columns, data)`.

    `columns` is the tuple of column names in file order and `data` a float64 array of shape
    `(rows, len(columns))`.  Raises `InputError` naming the file for a missing, unreadable
    or malformed file; for a CSV value that is not a number, the message names the file's
    line number and the column (e.g. `line 101, column dp_3 (46 of 49): 'abc' is not a
    number`).  `what` names the file in messages (`"result file"`, `"log"`).
    """
    columns, data, _ = read_table_lines(path, what=what)
    return columns, data


def read_table_lines(path: str | os.PathLike, *, what: str = "result file"):
    """`read_results` plus, for CSV, the file line number of each data row (an int array;
    None for Parquet and HDF5, which have no lines): for messages about a row."""
    fmt = result_format(path)
    source = str(path)
    if not Path(path).is_file():
        raise InputError(f"{source}: file not found" if not Path(path).exists()
                         else f"{source}: not a file")  # fmt: skip
    try:
        if fmt == "csv":
            return _read_csv(path, what)
        if fmt == "parquet":
            return (*_read_parquet(path), None)
        return (*_read_hdf5(path), None)
    except InputError:
        raise
    except PermissionError:
        raise InputError(f"{source}: permission denied") from None
    except Exception as err:  # the readers' own errors (pyarrow, h5py, numpy): one line
        raise InputError(f"{source}: malformed {fmt} {what}: {one_line(err)}") from None


# --- writers -----------------------------------------------------------------------------


def _csv_bytes(columns: tuple[str, ...], data: np.ndarray) -> bytes:
    lines = [",".join(columns)]
    lines += [",".join(map(repr, row)) for row in data.tolist()]
    return ("\n".join(lines) + "\n").encode()


def _write_parquet(tmp: str, columns: tuple[str, ...], data: np.ndarray) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({c: pa.array(data[:, i], type=pa.float64()) for i, c in enumerate(columns)})
    pq.write_table(table, tmp)


def _write_hdf5(tmp: str, columns: tuple[str, ...], data: np.ndarray) -> None:
    import h5py

    with h5py.File(tmp, "w") as fh:
        for i, c in enumerate(columns):
            fh.create_dataset(c, data=np.ascontiguousarray(data[:, i]), dtype="f8")
        fh.attrs["columns"] = np.array(columns, dtype=h5py.string_dtype())


# --- readers -----------------------------------------------------------------------------


def _read_csv(path, what: str = "result file"):
    """Header line, then rows of numbers.  Blank lines are skipped; every error names the
    file line (1-based, the header is line 1) and, for a bad value, the column."""
    with open(path, encoding="utf-8") as fh:
        text = fh.read()
    lines = text.splitlines()
    if not lines or not lines[0].strip():
        raise InputError(f"{path}: empty file (expected a header line of column names)")
    columns = tuple(h.strip() for h in lines[0].split(","))
    numbers = [i for i in range(1, len(lines)) if lines[i].strip()]
    body = "\n".join(lines[i] for i in numbers)
    line_no = np.asarray(numbers, dtype=np.int64) + 1
    if not numbers:
        return columns, np.zeros((0, len(columns))), line_no
    try:
        data = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=np.float64)
        if data.shape[1] == len(columns):
            return columns, data, line_no
    except ValueError:
        pass
    # find the first bad line or value, to say where it is
    for i in numbers:
        cells = lines[i].split(",")
        if len(cells) != len(columns):
            raise InputError(f"{path}: line {i + 1} has {len(cells)} values, the header (line 1) "
                             f"names {len(columns)} columns; is this a {what}?")  # fmt: skip
        for j, cell in enumerate(cells):
            try:
                float(cell)
            except ValueError:
                raise InputError(f"{path}: line {i + 1}, column {columns[j]} ({j + 1} of "
                                 f"{len(columns)}): {cell.strip()!r} is not a number "
                                 f"(malformed csv {what})") from None  # fmt: skip
    raise InputError(f"{path}: malformed csv {what}")  # pragma: no cover (loadtxt disagreed)


def _read_parquet(path) -> tuple[tuple[str, ...], np.ndarray]:
    import pyarrow.parquet as pq

    table = pq.read_table(path)
    columns = tuple(table.column_names)
    cols = [table.column(c).to_numpy().astype(np.float64, copy=False) for c in columns]
    data = np.stack(cols, axis=1) if cols else np.zeros((0, 0))
    return columns, data


def _read_hdf5(path) -> tuple[tuple[str, ...], np.ndarray]:
    import h5py

    with h5py.File(path, "r") as fh:
        if "columns" not in fh.attrs:
            raise InputError(f"{path}: missing root attribute 'columns' (the column order)")
        columns = tuple(c.decode() if isinstance(c, bytes) else str(c) for c in fh.attrs["columns"])
        cols = []
        for c in columns:
            if c not in fh or not isinstance(fh[c], h5py.Dataset) or fh[c].ndim != 1:
                raise InputError(f"{path}: column {c!r} is not a 1-D dataset")
            cols.append(np.asarray(fh[c][...], dtype=np.float64))
    if len({col.size for col in cols}) > 1:
        raise InputError(f"{path}: columns have different lengths")
    data = np.stack(cols, axis=1) if cols else np.zeros((0, 0))
    return columns, data

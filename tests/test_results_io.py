"""Result files (`ddts_jax.io` save_results / write_table / read_results): exact round trips,
column order, atomic writes and one-line errors."""

import os
import stat
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

import ddts_jax
from ddts_jax.io import (
    RESULT_COLUMNS,
    read_results,
    result_format,
    results_table,
    save_results,
    write_table,
)

SUFFIXES = (".csv", ".parquet", ".h5")

# Written out by hand (not from the module) so that a change of order is caught.
LEGS = range(1, 7)
EXPECTED_COLUMNS = (
    ["t", "x_I", "y_I", "z_I", "theta", "psi", "phi"]
    + ["cmd_x_I", "cmd_y_I", "cmd_z_I", "cmd_theta", "cmd_psi", "cmd_phi"]
    + [f"l_p_{i}" for i in LEGS]
    + [f"ldot_p_{i}" for i in LEGS]
    + [f"l_c_{i}" for i in LEGS]
    + [f"p1_{i}" for i in LEGS]
    + [f"p2_{i}" for i in LEGS]
    + [f"dp_{i}" for i in LEGS]
)


@pytest.fixture(scope="module")
def sol(params, command):
    # t1 = 0.2 s at 1000 Hz: the same compiled solve as tests/test_cli.py.
    return ddts_jax.simulate(params, command, 0.2, rate=1000.0, throw=False)


def _awkward_table(rows: int = 37) -> np.ndarray:
    """Doubles that a careless writer rounds: 0.1, 1/3, pi, subnormals, extremes, -0.0,
    NaN, infinities, and random values over many decades."""
    rng = np.random.default_rng(0)
    data = rng.standard_normal((rows, len(EXPECTED_COLUMNS))) * 10.0 ** rng.integers(
        -12, 12, (rows, len(EXPECTED_COLUMNS))
    )
    special = [0.1, 1 / 3, np.pi, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308,
               -0.0, np.nan, np.inf, -np.inf, 1e6 + 1e-9, 2.4000000000000004]  # fmt: skip
    data[0, : len(special)] = special
    return data


def _bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float64).view(np.uint64)


def test_result_columns_order():
    assert list(RESULT_COLUMNS) == EXPECTED_COLUMNS
    assert len(RESULT_COLUMNS) == 49


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_table_round_trips_bit_for_bit(tmp_path, suffix):
    data = _awkward_table()
    path = tmp_path / f"r{suffix}"
    write_table(path, EXPECTED_COLUMNS, data)
    columns, back = read_results(path)
    assert list(columns) == EXPECTED_COLUMNS
    assert back.dtype == np.float64 and back.shape == data.shape
    # Bit patterns, so -0.0 vs 0.0 and the NaN are checked too.
    np.testing.assert_array_equal(_bits(back), _bits(data))
    assert sorted(os.listdir(tmp_path)) == [path.name]  # no temporary file left


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_solution_round_trip_matches_fields(tmp_path, sol, suffix):
    path = tmp_path / f"sol{suffix}"
    save_results(sol, path)
    columns, data = read_results(path)
    assert list(columns) == EXPECTED_COLUMNS
    assert data.shape == (201, 49)
    col = {name: data[:, i] for i, name in enumerate(columns)}
    np.testing.assert_array_equal(col["t"], np.asarray(sol.t))
    for k, name in enumerate(ddts_jax.POSE_NAMES):
        np.testing.assert_array_equal(col[name], np.asarray(sol.pose)[:, k])
        np.testing.assert_array_equal(col[f"cmd_{name}"], np.asarray(sol.cmd_pose)[:, k])
    for field in ("l_p", "ldot_p", "l_c", "p1", "p2", "dp"):
        for leg in LEGS:
            np.testing.assert_array_equal(
                col[f"{field}_{leg}"], np.asarray(getattr(sol, field))[:, leg - 1]
            )


def test_csv_layout(tmp_path):
    data = np.array([[0.1, 1 / 3], [np.nan, -np.inf]])
    path = tmp_path / "two.csv"
    write_table(path, ["a", "b"], data)
    assert path.read_text() == "a,b\n0.1,0.3333333333333333\nnan,-inf\n"


def test_hdf5_layout(tmp_path, sol):
    path = tmp_path / "sol.h5"
    save_results(sol, path)
    with h5py.File(path, "r") as fh:
        assert [str(c) for c in fh.attrs["columns"]] == EXPECTED_COLUMNS
        assert sorted(fh.keys()) == sorted(EXPECTED_COLUMNS)
        assert fh["dp_3"].dtype == np.float64 and fh["dp_3"].shape == (201,)


def test_parquet_layout(tmp_path, sol):
    path = tmp_path / "sol.parquet"
    save_results(sol, path)
    table = pq.read_table(path)
    assert table.column_names == EXPECTED_COLUMNS
    assert all(str(f.type) == "double" for f in table.schema)


def test_results_table_shape(sol):
    columns, data = results_table(sol)
    assert list(columns) == EXPECTED_COLUMNS
    assert data.shape == (201, 49) and data.dtype == np.float64
    np.testing.assert_array_equal(data[:, -6:], np.asarray(sol.dp))
    # dp is p1 - p2 as computed inside the compiled solve (XLA may contract the unscaling
    # multiply and the subtraction into an FMA), so it agrees with a host-side p1 - p2 to
    # rounding only: a few ulp of ~1 MPa.
    np.testing.assert_allclose(data[:, -6:], data[:, -18:-12] - data[:, -12:-6], rtol=0, atol=1e-8)


def test_format_from_suffix():
    assert result_format("a.csv") == "csv"
    assert result_format("a.CSV") == "csv"
    assert result_format("dir/a.parquet") == "parquet"
    assert result_format("a.h5") == "hdf5"
    for bad in ("a.txt", "a", "a.csv.gz"):
        with pytest.raises(ddts_jax.InputError, match="unknown result format"):
            result_format(bad)


def test_unknown_suffix_writes_nothing(tmp_path):
    with pytest.raises(ddts_jax.InputError):
        write_table(tmp_path / "x.txt", ["a"], np.zeros((2, 1)))
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_failed_write_leaves_nothing(tmp_path, suffix):
    # The destination is a directory: the final rename fails after the data was written.
    target = tmp_path / f"busy{suffix}"
    target.mkdir()
    with pytest.raises(OSError):
        write_table(target, ["a"], np.zeros((3, 1)))
    assert os.listdir(tmp_path) == [target.name]
    assert os.listdir(target) == []


@pytest.mark.parametrize("suffix", SUFFIXES)
def test_overwrite_is_complete(tmp_path, suffix):
    path = tmp_path / f"r{suffix}"
    write_table(path, ["a", "b"], np.ones((50, 2)))
    write_table(path, ["c"], np.arange(3.0)[:, None])
    columns, data = read_results(path)
    assert columns == ("c",)
    np.testing.assert_array_equal(data[:, 0], [0.0, 1.0, 2.0])


def test_written_file_mode_follows_umask(tmp_path):
    old = os.umask(0o022)
    try:
        path = tmp_path / "r.csv"
        write_table(path, ["a"], np.zeros((1, 1)))
    finally:
        os.umask(old)
    assert stat.S_IMODE(path.stat().st_mode) == 0o644


def test_write_rejects_mismatched_shape(tmp_path):
    with pytest.raises(ValueError, match="does not match"):
        write_table(tmp_path / "x.csv", ["a", "b"], np.zeros((3, 3)))
    with pytest.raises(ValueError, match="unique"):
        write_table(tmp_path / "x.csv", ["a", "a"], np.zeros((3, 2)))
    assert os.listdir(tmp_path) == []


@pytest.mark.parametrize(
    "name, content",
    [
        ("missing.csv", None),
        ("ragged.csv", "a,b\n1,2\n3\n"),
        ("words.csv", "a,b\n1,x\n"),
        ("garbage.parquet", "not parquet"),
        ("garbage.h5", "not hdf5"),
    ],
)
def test_read_bad_files_raise_one_line_input_error(tmp_path, name, content):
    path = tmp_path / name
    if content is not None:
        path.write_text(content)
    with pytest.raises(ddts_jax.InputError) as info:
        read_results(path)
    message = str(info.value)
    assert message.startswith(str(path)) and "\n" not in message


def test_read_hdf5_without_columns_attribute(tmp_path):
    path = tmp_path / "plain.h5"
    with h5py.File(path, "w") as fh:
        fh["t"] = np.zeros(3)
    with pytest.raises(ddts_jax.InputError, match="columns"):
        read_results(path)


def test_read_empty_csv_table(tmp_path):
    path = tmp_path / "empty.csv"
    write_table(path, ["a", "b"], np.zeros((0, 2)))
    columns, data = read_results(path)
    assert columns == ("a", "b") and data.shape == (0, 2)


def test_read_accepts_path_strings(tmp_path):
    path = tmp_path / "r.parquet"
    write_table(str(path), ["a"], np.ones((2, 1)))
    columns, data = read_results(str(path))
    assert columns == ("a",) and Path(path).is_file() and data.shape == (2, 1)

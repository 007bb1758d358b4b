"""Logs: formats, channel mapping, resampling and masking, noise estimate, every bad log."""

import numpy as np
import pytest

from ddts_jax import InputError
from ddts_jax.cli import main
from ddts_jax.identify import estimate_sigma, load_log
from ddts_jax.identify._logs import COMMAND_COLUMNS
from ddts_jax.io import write_table

POSE0 = np.array([-2.69, 0.0, 0.0, 0.0, 0.0, 0.0])


def columns_and_data(t, *, l_p=None, dp=None):
    """A rig-like log: t, cmd_*, l_p_1..6, dp_1..6 with smooth analytic signals."""
    cmd = POSE0 + 0.01 * np.sin(2 * np.pi * 0.5 * t)[:, None] * np.ones(6)
    l_p = 2.8 + 0.01 * np.sin(3 * t)[:, None] + 0.001 * np.arange(6) if l_p is None else l_p
    dp = 4e5 * np.cos(2 * t)[:, None] + 1e4 * np.arange(6) if dp is None else dp
    cols = ("t", *COMMAND_COLUMNS, *(f"l_p_{i}" for i in range(1, 7)),
            *(f"dp_{i}" for i in range(1, 7)))  # fmt: skip
    return cols, np.column_stack([t, cmd, l_p, dp])


def write(path, cols, data):
    if str(path).endswith(".mat"):
        from scipy.io import savemat

        savemat(path, {c: data[:, i] for i, c in enumerate(cols)})
    else:
        write_table(path, cols, data)
    return path


@pytest.mark.parametrize("suffix", [".csv", ".parquet", ".h5", ".mat"])
def test_formats_read_alike(tmp_path, suffix):
    t = np.arange(101) / 100.0
    cols, data = columns_and_data(t)
    log = load_log(write(tmp_path / f"log{suffix}", cols, data), channels=("l_p", "dp"))
    assert log.rate == 100.0 and log.n == 101 and log.t0 == 0.0
    np.testing.assert_array_equal(log.channels["l_p_3"], data[:, 7 + 2])
    assert all(m.all() for m in log.masks.values())
    # the command columns became a tabulated command through the samples
    np.testing.assert_allclose(np.asarray(log.command.pose(0.37)), data[37, 1:7], atol=1e-14)


def test_tdms_and_mdf_logs(tmp_path):
    nptdms = pytest.importorskip("nptdms")
    t = np.arange(50) / 100.0
    cols, data = columns_and_data(t)
    path = tmp_path / "log.tdms"
    with nptdms.TdmsWriter(str(path)) as w:
        w.write_segment([nptdms.ChannelObject("rig", c, data[:, i]) for i, c in enumerate(cols)])
    log = load_log(path)
    np.testing.assert_array_equal(log.channels["dp_2"], data[:, 14])
    asammdf = pytest.importorskip("asammdf")
    mdf = asammdf.MDF(version="4.10")
    mdf.append([asammdf.Signal(data[:, i], t, name=c) for i, c in enumerate(cols) if c != "t"])
    mdf.save(tmp_path / "log.mf4", overwrite=True)
    log = load_log(tmp_path / "log.mf4")
    np.testing.assert_array_equal(log.channels["l_p_6"], data[:, 12])
    assert log.n == 50


def test_missing_reader_names_the_extra(tmp_path, monkeypatch):
    import builtins

    real = builtins.__import__

    def fake(name, *a, **k):
        if name in ("asammdf", "nptdms"):
            raise ImportError(name)
        return real(name, *a, **k)

    monkeypatch.setattr(builtins, "__import__", fake)
    for name in ("log.mf4", "log.tdms"):
        (tmp_path / name).write_bytes(b"\0" * 16)
        with pytest.raises(InputError, match=r"ddts-jax\[logs\]"):
            load_log(tmp_path / name)


def test_channel_map(tmp_path):
    t = np.arange(20) / 100.0
    cols, data = columns_and_data(t)
    cols = ("time", *cols[1:7], "LVDT1", *cols[8:])
    log = load_log(write(tmp_path / "log.csv", cols, data), channel_map={"time": "t",
                                                                         "LVDT1": "l_p_1"})
    np.testing.assert_array_equal(log.channels["l_p_1"], data[:, 7])
    with pytest.raises(InputError, match="no channel 'nope'"):
        load_log(tmp_path / "log.csv", channel_map={"nope": "t"})


def test_resampling_jitter_gaps_nan_duplicates(tmp_path):
    """Jittered stamps are interpolated (linear signal: exactly), a NaN sample and a gap
    are masked, a duplicated stamp is merged."""
    rng = np.random.default_rng(1)
    base = np.arange(201) / 200.0
    t = base + rng.uniform(-0.2, 0.2, base.size) / 200.0
    t[0], t[-1] = 0.0, 1.0
    lin = 2.5 + 0.1 * t
    cols, data = columns_and_data(t, l_p=np.repeat(lin[:, None], 6, axis=1))
    data[50, 7] = np.nan  # one dropout on l_p_1
    keep = np.ones(t.size, bool)
    keep[120:126] = False  # a 30 ms gap in every channel
    data = data[keep]
    data = np.insert(data, 10, data[10], axis=0)  # a duplicated row
    log = load_log(write(tmp_path / "log.csv", cols, data))
    assert log.rate == pytest.approx(200.0, rel=1e-3) and log.t0 == 0.0
    grid = log.t
    m = log.masks["l_p_1"]
    near_nan = np.abs(grid - t[50]) < 1.0 / 200
    assert not m[near_nan].any()
    in_gap = (grid > t[119]) & (grid < t[126])
    assert not m[in_gap].any() and not log.masks["dp_3"][in_gap].any()
    assert log.masks["l_p_2"][near_nan].all()  # other legs keep that sample
    ok = m & ~in_gap
    assert ok.sum() > 180
    np.testing.assert_allclose(log.channels["l_p_1"][ok], 2.5 + 0.1 * grid[ok], atol=1e-12)
    assert np.isnan(log.channels["l_p_1"][~m]).all()


def test_estimate_sigma():
    rng = np.random.default_rng(0)
    t = np.arange(5000) / 1000.0
    x = 2.8 + 0.05 * np.sin(2 * np.pi * 0.5 * t) + 1e-5 * rng.standard_normal(t.size)
    mask = np.ones(t.size, bool)
    mask[::97] = False
    assert estimate_sigma(np.where(mask, x, np.nan), mask) == pytest.approx(1e-5, rel=0.05)


def _bad(tmp_path, mutate, name="bad.csv"):
    t = np.arange(40) / 100.0
    cols, data = columns_and_data(t)
    cols, data = mutate(list(cols), data.copy())
    return write(tmp_path / name, tuple(cols), data)


def _drop(name):
    def mutate(cols, data):
        i = cols.index(name)
        return cols[:i] + cols[i + 1:], np.delete(data, i, axis=1)

    return mutate


def _set(name, f):
    def mutate(cols, data):
        data[:, cols.index(name)] = f(data[:, cols.index(name)])
        return cols, data

    return mutate


@pytest.mark.parametrize(
    "mutate, kwargs, match",
    [
        (_drop("t"), {}, "no time channel 't'"),
        (_set("t", lambda t: t[::-1].copy()), {},
         r"line 3, column t: 0.38 after 0.39 \(line 2\): time is not increasing"),
        (_set("t", lambda t: np.where(np.arange(t.size) == 5, np.nan, t)), {},
         "line 7, column t: nan: time must be finite"),
        (_drop("dp_4"), {"channels": ("dp",)}, "requested channel 'dp' missing: no column 'dp_4'"),
        (_drop("cmd_psi"), {}, "command columns incomplete: no 'cmd_psi'"),
        (lambda c, d: (c[:1] + c[7:], np.delete(d, range(1, 7), axis=1)), {},
         "no command information"),
        (_set("dp_2", lambda x: x * np.nan), {}, "channel dp_2: all values are NaN"),
        (_set("l_p_5", lambda x: x * 1e3), {}, r"channel l_p_5 = 280.*\[0.5, 10\] m"),
        (_set("dp_1", lambda x: x * 1e-6), {}, "channel dp_1.*MPa or bar"),
        (_set("cmd_theta", lambda x: x + 20.0), {}, "channel cmd_theta.*degrees"),
        (lambda c, d: (c, d[:3]), {}, "t: 3 samples"),
    ],
)
def test_bad_logs(tmp_path, mutate, kwargs, match):
    path = _bad(tmp_path, mutate)
    with pytest.raises(InputError, match=match) as info:
        load_log(path, **kwargs)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


def test_bad_files(tmp_path):
    with pytest.raises(InputError, match="unknown log format"):
        load_log(tmp_path / "log.xlsx")
    with pytest.raises(InputError, match="file not found"):
        load_log(tmp_path / "none.csv")
    (tmp_path / "junk.parquet").write_bytes(b"not parquet")
    with pytest.raises(InputError, match="malformed"):
        load_log(tmp_path / "junk.parquet")


def test_cli_bad_log_exits_2_with_one_line(tmp_path, capsys):
    path = _bad(tmp_path, _set("dp_1", lambda x: x * 1e-5))
    rc = main(["identify", "--log", str(path), "--fit", "hydraulics.beta_e"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and "dp_1" in err and str(path) in err
    good = _bad(tmp_path, lambda c, d: (c, d), name="ok.csv")
    rc = main(["identify", "--log", str(good), "--fit", "hydraulics.nope"])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown parameter key" in err and err.count("\n") == 1


def test_bad_value_names_the_file_line_and_the_column(tmp_path):
    """A value that is not a number: the file's line (the header is line 1) and the column
    name, and the file is called a log (not a "result file")."""
    path = _bad(tmp_path, lambda c, d: (c, d))
    lines = path.read_text().splitlines()
    row = 21  # 1-based file line of the damaged row (data row 20)
    cells = lines[row - 1].split(",")
    j = lines[0].split(",").index("dp_3")
    cells[j] = "1.2.3"
    lines[row - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as info:
        load_log(path)
    n = len(lines[0].split(","))
    assert str(info.value) == (f"{path}: line {row}, column dp_3 ({j + 1} of {n}): '1.2.3' is "
                               "not a number (malformed csv log)")  # fmt: skip
    lines[row - 1] = ",".join(cells[:-1])
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=f"line {row} has {n - 1} values, the header "
                                         f"\\(line 1\\) names {n} columns; is this a log"):
        load_log(path)

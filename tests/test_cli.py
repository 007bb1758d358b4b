"""The `ddts` command line: outputs, exit statuses, one-line errors, nothing left behind.

Runs are short (t1 = 0.2 s at the default 1000 Hz) and go through `main([...])` in-process,
so every run reuses one compiled solve; one test runs the installed console script.
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import ddts_jax
from ddts_jax.cli import main
from ddts_jax.io import read_results

REFERENCE_TOML = Path(ddts_jax.__file__).parent / "data" / "ddts_reference.toml"
SINE_TOML = Path(ddts_jax.__file__).parent / "data" / "command_sine.toml"
T1 = "0.2"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"

LEGS = range(1, 7)
EXPECTED_COLUMNS = (
    ["t", "x_I", "y_I", "z_I", "theta", "psi", "phi"]
    + ["cmd_x_I", "cmd_y_I", "cmd_z_I", "cmd_theta", "cmd_psi", "cmd_phi"]
    + [f"{name}_{i}" for name in ("l_p", "ldot_p", "l_c", "p1", "p2", "dp") for i in LEGS]
)


@pytest.fixture(scope="module")
def direct(params, command):
    """The run the CLI's defaults describe, through the library directly."""
    return ddts_jax.simulate(params, command, float(T1), rate=1000.0, throw=False)


def _stderr_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    # progress lines ("ddts: simulating ... ...") are not the message
    lines = [x for x in err.splitlines() if not x.endswith("...")]
    assert len(lines) == 1, err
    return lines[0]


def _edit(text: str, key: str, value: str) -> str:
    new, n = re.subn(rf"(?m)^{key}\s*=\s*[^#\n]*", f"{key} = {value} ", text)
    assert n == 1, key
    return new


@pytest.fixture
def failing_command(tmp_path) -> Path:
    """The embedded sine command with a 1 m heave at 10 rad/s: the legs reach the retracted
    end of their stroke (l_0 = 2.2 m) at about t = 0.09 s.  Same command kind as the
    default, so the compiled solve is reused."""
    text = _edit(SINE_TOML.read_text(), "delta_x_I", "1.0")
    text = _edit(text, "omega_c", "10.0")
    path = tmp_path / "command_too_far.toml"
    path.write_text(text)
    return path


# --- success ------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".csv", ".parquet", ".h5"])
def test_output_matches_direct_simulation(tmp_path, capsys, direct, suffix):
    out = tmp_path / f"run{suffix}"
    assert main(["simulate", "--t1", T1, "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    columns, data = read_results(out)
    assert list(columns) == EXPECTED_COLUMNS
    assert data.dtype == np.float64 and data.shape == (201, 49)
    expected = np.concatenate(
        [np.asarray(direct.t)[:, None]]
        + [np.asarray(getattr(direct, f)) for f in
           ("pose", "cmd_pose", "l_p", "ldot_p", "l_c", "p1", "p2", "dp")],  # fmt: skip
        axis=1,
    )
    assert np.all(np.isfinite(expected))
    np.testing.assert_array_equal(data, expected)  # full double precision, every format
    assert sorted(os.listdir(tmp_path)) == [out.name]


def test_plot_is_a_png(tmp_path, capsys):
    plot = tmp_path / "run.png"
    assert main(["simulate", "--t1", T1, "--plot", str(plot)]) == 0
    data = plot.read_bytes()
    assert data.startswith(PNG_MAGIC)
    import matplotlib.image

    image = matplotlib.image.imread(plot)
    assert image.ndim == 3 and image.shape[0] > 400 and image.shape[1] > 400
    assert np.ptp(image[..., :3]) > 0.5  # not a blank canvas
    assert sorted(os.listdir(tmp_path)) == ["run.png"]


def test_explicit_files_and_both_outputs(tmp_path, capsys):
    out, plot = tmp_path / "r.csv", tmp_path / "r.png"
    argv = ["simulate", "--params", str(REFERENCE_TOML), "--command", str(SINE_TOML),
            "--t1", T1, "--out", str(out), "--plot", str(plot)]  # fmt: skip
    assert main(argv) == 0
    assert out.is_file() and plot.read_bytes().startswith(PNG_MAGIC)
    assert sorted(os.listdir(tmp_path)) == ["r.csv", "r.png"]


def test_progress_bar_only_for_long_runs(monkeypatch, tmp_path, direct):
    calls = []

    def fake_simulate(params, command, t1, **kwargs):
        calls.append((t1, kwargs))
        return direct

    monkeypatch.setattr(ddts_jax, "simulate", fake_simulate)
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True, raising=False)  # a terminal
    assert main(["simulate", "--t1", "2"]) == 0
    assert main(["simulate", "--t1", "2.5", "--rate", "200"]) == 0
    assert main(["simulate"]) == 0
    monkeypatch.setattr(sys.stderr, "isatty", lambda: False, raising=False)  # a log file
    assert main(["simulate"]) == 0
    (t_a, kw_a), (t_b, kw_b), (t_c, kw_c), (t_d, kw_d) = calls
    assert (t_a, kw_a["progress"], kw_a["throw"], kw_a["rate"]) == (2.0, False, False, 1000.0)
    assert (t_b, kw_b["progress"], kw_b["rate"]) == (2.5, True, 200.0)
    assert (t_c, kw_c["progress"], kw_c["rate"]) == (10.0, True, 1000.0)  # the defaults
    assert (t_d, kw_d["progress"]) == (10.0, False)  # no bar when stderr is not a terminal


# --- exit 1: the simulation fails -----------------------------------------------------------


def test_failing_simulation_exits_1_and_writes_the_trajectory_up_to_it(
    tmp_path, capsys, failing_command
):
    out, plot = tmp_path / "r.csv", tmp_path / "r.png"
    plot.write_bytes(b"an earlier run's plot")  # must not be left beside the fresh data
    argv = ["simulate", "--command", str(failing_command), "--t1", T1,
            "--out", str(out), "--plot", str(plot)]  # fmt: skip
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"{out} holds the trajectory up to the failure" in err, err
    assert f"{plot} holds the trajectory up to the failure" in err, err
    assert plot.read_bytes().startswith(PNG_MAGIC)  # the plot of what was computed
    line = next(x for x in err.splitlines() if "simulation failed" in x)
    assert re.fullmatch(
        r"ddts: simulation failed: stroke limit exceeded at t = [0-9.e+-]+ s: leg [1-6] "
        r"reached the (lower|upper) end of its stroke .*", line
    ), line
    t_fail = float(line.split("at t = ")[1].split(" s")[0])
    assert 0.0 < t_fail <= float(T1)
    assert line.count("at t = ") == 1, line  # the failure time once, not again per leg
    assert sorted(os.listdir(tmp_path)) == sorted([failing_command.name, "r.csv", "r.png"])
    columns, data = read_results(out)
    assert np.all(np.isfinite(data)) and data[-1, 0] <= t_fail < data[-1, 0] + 1e-3 + 1e-12


def test_failure_time_is_the_event_time(tmp_path, capsys, failing_command):
    assert main(["simulate", "--command", str(failing_command), "--t1", T1]) == 1
    line = _stderr_line(capsys)
    t_fail = float(line.split("at t = ")[1].split(" s")[0])
    assert 0.05 < t_fail < 0.15


# --- exit 2: bad input --------------------------------------------------------------------


@pytest.mark.parametrize(
    "args, expect",
    [
        (["--t1", "0"], "--t1"),
        (["--t1", "-1"], "--t1"),
        (["--t1", "nan"], "--t1"),
        (["--t1", "inf"], "--t1"),
        (["--t1", "ten"], "--t1"),
        (["--rate", "-1"], "--rate"),
        (["--rate", "0"], "--rate"),
        (["--out", "{tmp}/x.txt"], "x.txt"),
        (["--out", "{tmp}/noext"], "noext"),
        (["--plot", "{tmp}/x.jpg"], "x.jpg"),
        (["--out", "{tmp}/missing/x.csv"], "does not exist"),
        (["--plot", "{tmp}/missing/x.png"], "does not exist"),
        (["--out", "{tmp}/same.png", "--plot", "{tmp}/same.png"], "unknown format"),
        (["--params", "{tmp}/nope.toml"], "nope.toml: file not found"),
        (["--command", "{tmp}/nope.toml"], "nope.toml: file not found"),
        (["--bogus"], "unrecognized arguments: --bogus"),
    ],
)
def test_bad_arguments_exit_2(tmp_path, capsys, args, expect):
    argv = ["simulate", "--t1", T1] + [a.replace("{tmp}", str(tmp_path)) for a in args]
    assert main(argv) == 2
    line = _stderr_line(capsys)
    assert line.startswith("ddts: error: ") and expect in line, line
    assert os.listdir(tmp_path) == []


def test_output_is_a_directory_exit_2(tmp_path, capsys):
    (tmp_path / "d.csv").mkdir()
    assert main(["simulate", "--t1", T1, "--out", str(tmp_path / "d.csv")]) == 2
    assert "is a directory" in _stderr_line(capsys)
    assert os.listdir(tmp_path / "d.csv") == []


def test_unwritable_folder_exit_2(tmp_path, capsys):
    """An output folder that cannot take the file.  A read-only folder does not do it for
    root (who may write anywhere), so the folder is a regular file: no user can create
    `a_file/x.csv` (ENOTDIR), whatever their permissions."""
    folder = tmp_path / "a_file"
    folder.write_text("not a folder")
    assert main(["simulate", "--t1", T1, "--out", str(folder / "x.csv")]) == 2
    line = _stderr_line(capsys)
    assert str(folder) in line, line
    assert re.search(r"not writable|does not exist|not a (folder|directory)", line), line
    assert os.listdir(tmp_path) == ["a_file"] and folder.read_text() == "not a folder"


def test_no_subcommand_exit_2(capsys):
    assert main([]) == 2
    assert _stderr_line(capsys).startswith("ddts: error: ")


def test_unknown_subcommand_exit_2(capsys):
    for name in ("bogus", "simulat", "fit"):
        assert main([name]) == 2
        assert "invalid choice" in _stderr_line(capsys)


def test_implemented_subcommands_are_registered(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    for name in ("simulate", "sweep", "identify", "modes", "freqresp", "workspace"):
        assert name in text


def test_unknown_parameter_key_exit_2(tmp_path, capsys):
    bad = tmp_path / "facility.toml"
    bad.write_text(REFERENCE_TOML.read_text().replace("[servo]\n", "[servo]\nK_zz = 1.0\n", 1))
    out = tmp_path / "r.csv"
    assert main(["simulate", "--params", str(bad), "--t1", T1, "--out", str(out)]) == 2
    line = _stderr_line(capsys)
    assert line == f"ddts: error: {bad}: servo.K_zz = 1.0: unknown key"
    assert sorted(os.listdir(tmp_path)) == ["facility.toml"]


def test_bad_parameter_value_exit_2(tmp_path, capsys):
    bad = tmp_path / "facility.toml"
    bad.write_text(_edit(REFERENCE_TOML.read_text(), "m_T", "-5.0"))
    assert main(["simulate", "--params", str(bad), "--t1", T1]) == 2
    line = _stderr_line(capsys)
    assert str(bad) in line and "table.m_T" in line and "-5.0" in line


def test_malformed_command_file_exit_2(tmp_path, capsys):
    bad = tmp_path / "cmd.toml"
    bad.write_text("[command\ntype = 'sine'\n")
    assert main(["simulate", "--command", str(bad), "--t1", T1]) == 2
    line = _stderr_line(capsys)
    assert str(bad) in line and "malformed TOML" in line


def test_failed_second_write_removes_the_first(tmp_path, capsys, monkeypatch):
    # The result file is written, then the plot write fails: neither may remain.
    import ddts_jax.io

    def refuse(path, data):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(ddts_jax.io, "atomic_write_bytes", refuse)
    out, plot = tmp_path / "r.h5", tmp_path / "r.png"
    assert main(["simulate", "--t1", T1, "--out", str(out), "--plot", str(plot)]) == 2
    line = _stderr_line(capsys)
    assert line == f"ddts: error: {plot}: cannot write: Permission denied"
    assert os.listdir(tmp_path) == []


# --- help and version ---------------------------------------------------------------------


def test_help_and_version(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    assert "simulate" in text and "exit status" in text
    assert main(["simulate", "--help"]) == 0
    text = capsys.readouterr().out
    for needle in ("--params", "--command", "--t1", "--rate", "--out", "--plot", ".csv",
                   ".parquet", ".h5", "10 s", "1000 Hz", "exit status", "cmd_x_I", "dp_1"):
        assert needle in text, needle
    assert main(["--version"]) == 0
    assert ddts_jax.__version__ in capsys.readouterr().out


def test_installed_console_script(tmp_path):
    exe = shutil.which("ddts", path=str(Path(sys.executable).parent))
    assert exe is not None, "the ddts console script is not installed next to python"
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    done = subprocess.run([exe, "--help"], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 0 and "simulate" in done.stdout
    done = subprocess.run([sys.executable, "-m", "ddts_jax", "--version"],
                          capture_output=True, text=True, env=env, timeout=120)  # fmt: skip
    assert done.returncode == 0 and ddts_jax.__version__ in done.stdout
    out = tmp_path / "r.csv"
    done = subprocess.run(
        [exe, "simulate", "--t1", "0.05", "--rate", "100", "--out", str(out)],
        capture_output=True, text=True, env=env, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    columns, data = read_results(out)
    assert list(columns) == EXPECTED_COLUMNS and data.shape == (6, 49)
    np.testing.assert_allclose(data[:, 0], [0.0, 0.01, 0.02, 0.03, 0.04, 0.05], rtol=0, atol=1e-15)
    done = subprocess.run([exe, "simulate", "--rate", "-1"], capture_output=True, text=True,
                          env=env, timeout=120)  # fmt: skip
    assert done.returncode == 2 and done.stderr.count("\n") == 1 and "Traceback" not in done.stderr

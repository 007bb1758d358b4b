"""`ddts modes`, `ddts freqresp`, `ddts workspace`: files, columns, one-line bad input."""

from __future__ import annotations

import csv
import re
from pathlib import Path

import numpy as np
import pytest

import ddts_jax
from ddts_jax.cli import main

SINE_TOML = Path(ddts_jax.__file__).parent / "data" / "command_sine.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _rows(path):
    with open(path) as fh:
        r = list(csv.reader(fh))
    return r[0], r[1:]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_modes_cli_files(tmp_path, capsys):
    out, plot, mat = tmp_path / "modes.csv", tmp_path / "m.png", tmp_path / "lin.mat"
    assert main(["modes", "--out", str(out), "--plot", str(plot), "--export", str(mat)]) == 0
    header, rows = _rows(out)
    assert header == ["frequency_hz", "damping_ratio", "real", "imag", "ke_translation",
                      "ke_rotation", "ke_bending", "axis", "group"]  # fmt: skip
    f = np.array([float(r[0]) for r in rows])
    assert np.all(np.diff(f) >= 0) and len(rows) == 48
    assert any(abs(x - 23.55) < 0.05 and r[7] == "x_I" for x, r in zip(f, rows))
    assert plot.read_bytes()[:8] == PNG_MAGIC
    from scipy.io import loadmat

    assert set("ABCD") <= set(loadmat(mat))


def test_freqresp_cli_linear(tmp_path):
    out, plot = tmp_path / "bode.csv", tmp_path / "b.png"
    argv = ["freqresp", "--axis", "y_I", "--amplitude", "0.001", "--fmin", "1", "--fmax", "40",
            "--n", "12", "--out", str(out), "--plot", str(plot)]  # fmt: skip
    assert main(argv) == 0
    header, rows = _rows(out)
    others = ["x_I", "z_I", "theta", "psi", "phi"]
    assert header == ["method", "frequency_hz", "gain_db", "phase_deg"] + [
        c for a in others for c in (f"gain_db_{a}", f"phase_deg_{a}")]
    assert len(rows) == 12 and {r[0] for r in rows} == {"linear"}
    assert abs(float(rows[0][2])) < 1.0  # ~0 dB at 1 Hz
    assert plot.read_bytes()[:8] == PNG_MAGIC


def test_workspace_cli(tmp_path, capsys):
    out, plot = tmp_path / "ws.csv", tmp_path / "ws.png"
    argv = ["workspace", "--grid", "y_I=-1:1:9", "--grid", "z_I=-1:1:7", "--out", str(out),
            "--plot", str(plot)]  # fmt: skip
    assert main(argv) == 0
    header, rows = _rows(out)
    assert header[:8] == ["x_I", "y_I", "z_I", "theta", "psi", "phi", "reachable", "margin"]
    assert len(header) == 8 + 24 and len(rows) == 63
    reach = np.array([float(r[6]) for r in rows])
    assert 0 < reach.sum() < 63  # +-1 m reaches past the stroke ends
    assert plot.read_bytes()[:8] == PNG_MAGIC


@pytest.mark.parametrize(
    "argv, pattern",
    [
        (["freqresp", "--axis", "roll", "--amplitude", "0.01"], "unknown axis 'roll'"),
        (["freqresp", "--axis", "x_I", "--amplitude", "0.01", "--fmin", "5", "--fmax", "5"],
         "must be below"),
        (["freqresp", "--axis", "x_I", "--amplitude", "-1"], "positive"),
        (["workspace", "--grid", "y_I=1:-1:5", "--grid", "z_I=-1:1:5"], "LO < HI"),
        (["workspace", "--grid", "q=0:1:5", "--grid", "z_I=-1:1:5"], "unknown axis"),
        (["modes", "--out", "x.txt"], "unknown format"),
    ],
)
def test_bad_input_one_line_exit_2(argv, pattern, capsys):
    assert main(argv) == 2
    assert re.search(pattern, _one_line(capsys))


def test_modes_pose_outside_workspace(tmp_path, capsys):
    text = re.sub(r"(?m)^x_I0\s*=\s*[^#\n]*", "x_I0 = -4.5 ", SINE_TOML.read_text())
    cmd = tmp_path / "far.toml"
    cmd.write_text(text)
    out = tmp_path / "m.csv"
    assert main(["modes", "--command", str(cmd), "--out", str(out)]) == 2
    assert "outside the workspace" in _one_line(capsys)
    assert not out.exists()

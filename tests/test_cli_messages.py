"""Messages that must not mislead (issue 19): a tabulated command used past its end, the
default end time of such a command, suggestions for unknown key filters."""

from __future__ import annotations

import numpy as np
import pytest

from ddts_jax.cli import main
from ddts_jax.io import read_results


@pytest.fixture()
def table_command(tmp_path):
    """A 0.3 s tabulated sway (pose history CSV and its command file)."""
    t = np.linspace(0.0, 0.3, 31)
    pose = np.zeros((t.size, 6))
    pose[:, 0] = -2.69  # x_I: mid-stroke (the embedded sine command's centre)
    pose[:, 1] = 2e-3 * np.sin(2 * np.pi * 2.0 * t)
    csv = tmp_path / "pose.csv"
    header = "t,x_I,y_I,z_I,theta,psi,phi"
    np.savetxt(csv, np.column_stack([t, pose]), delimiter=",", header=header, comments="")
    toml = tmp_path / "table.toml"
    toml.write_text('[command]\ntype = "table"\nfile = "pose.csv"\n')
    return toml


def test_a_tabulated_command_sets_the_default_end_time(tmp_path, capsys, table_command):
    out = tmp_path / "r.csv"
    assert main(["simulate", "--command", str(table_command), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "warning" not in err, err
    _, data = read_results(out)
    assert data[-1, 0] == pytest.approx(0.3)  # the table's end, not the 10 s default


def test_a_tabulated_command_used_past_its_end_warns(capsys, table_command):
    assert main(["simulate", "--command", str(table_command), "--t1", "0.4"]) == 0
    err = capsys.readouterr().err
    warning = [x for x in err.splitlines() if "warning" in x]
    assert len(warning) == 1 and "past the end of the tabulated command (0.3 s)" in warning[0]


@pytest.mark.parametrize("typo, hint", [("bta_e", "beta_e"), ("hydraulcs", "hydraulics")])
def test_params_filter_suggests_a_close_key(capsys, typo, hint):
    assert main(["params", typo]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"(did you mean {hint!r}?)"), err


def test_freqresp_title_gives_the_amplitude_with_its_unit(tmp_path, monkeypatch):
    from ddts_jax.analysis import _plots

    titles = []
    real = _plots.plot_bode
    monkeypatch.setattr(_plots, "plot_bode", lambda b, t="": titles.append(t) or real(b, t))
    for axis, unit in (("y_I", "m"), ("phi", "rad")):
        argv = ["freqresp", "--axis", axis, "--amplitude", "0.001", "--fmin", "1", "--fmax",
                "10", "--n", "4", "--method", "linear", "--plot", str(tmp_path / "b.png")]
        assert main(argv) == 0
        assert f"(amplitude 0.001 {unit})" in titles[-1], titles

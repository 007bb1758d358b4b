"""Loop margins of the servo loops broken at the valve command (issue 23 item 3)."""

import numpy as np
import pytest

import ddts_jax
from ddts_jax.analysis._margins import margins_of, valve_loops

control = pytest.importorskip("control")


@pytest.fixture(scope="module")
def loops(params, command):
    return valve_loops(params, command)


def _rows(vl, group):
    names = vl.model.state_names
    return [names.index(n) for n in names if n.rsplit("_", 1)[0] == group]


def test_the_valve_command_enters_only_through_the_valve(loops):
    """b, c split A exactly: the opened matrix has no path from the lead-lag output (or the
    states it is made of) into the valve state of the opened actuator."""
    vl = loops
    names = vl.model.state_names
    for i in range(6):
        Ao = vl.open_matrix(i, "others_closed")
        row = names.index(f"Qdot0_{i + 1}")
        keep = {names.index(f"Qdot0_{i + 1}"), names.index(f"Q0_{i + 1}")}
        other = [k for k in range(Ao.shape[0]) if k not in keep]
        assert np.abs(Ao[row, other]).max() < 1e-9 * np.abs(Ao[row]).max()
        assert np.abs(vl.model.A[row, names.index(f"e_{i + 1}")]) > 0  # closed: it does
    assert np.array_equal(vl.closed_matrix(2, "alone", 0.0), vl.open_matrix(2, "alone"))


def test_valve_off_splits_at_the_flow(params, command):
    p = ddts_jax.set_value(params, "servo.omega_v", 0.0)
    vl = valve_loops(p, command)
    names = vl.model.state_names
    Ao = vl.open_matrix(0, "others_closed")
    for chamber in ("p1_1", "p2_1"):
        r = names.index(chamber)
        for src in ("e_1", "x_s_1", "xdot_s_1", "a1_1"):
            assert abs(Ao[r, names.index(src)]) < 1e-9 * np.abs(vl.model.A[r]).max(), src
    m = margins_of(vl, 0, "others_closed")
    if np.isfinite(m.gain_margin):
        lam = np.linalg.eigvals(vl.closed_matrix(0, "others_closed", m.gain_margin))
        assert np.min(np.abs(lam.real) / np.abs(lam)) < 0.01
    else:  # no phase crossover: stable for any gain increase (checked at 100x)
        assert np.linalg.eigvals(vl.closed_matrix(0, "others_closed", 100.0)).real.max() < 0


@pytest.mark.parametrize("kind", ["alone", "others_closed"])
def test_gain_margin_puts_an_eigenvalue_on_the_imaginary_axis(loops, kind):
    m = margins_of(loops, 0, kind)
    assert 1.0 < m.gain_margin < 1e3 and 0.0 < m.phase_margin_deg < 180.0
    lam = np.linalg.eigvals(loops.closed_matrix(0, kind, m.gain_margin))
    k = np.argmin(np.abs(lam.real) / np.abs(lam))
    assert abs(lam[k].real) < 0.01 * abs(lam[k])  # on the imaginary axis (1 %)
    assert abs(abs(lam[k].imag) / (2 * np.pi) - m.phase_crossover_hz) < 0.01 * m.phase_crossover_hz
    # a pair of eigenvalues crosses into the right half-plane there (with the other loops
    # broken, the table also has a slow drift mode, unstable at every gain of this loop)
    def unstable(gain):
        return int(np.sum(np.linalg.eigvals(loops.closed_matrix(0, kind, gain)).real > 0))

    assert unstable(1.03 * m.gain_margin) == unstable(0.97 * m.gain_margin) + 2
    assert unstable(1.0) == unstable(0.97 * m.gain_margin)
    if kind == "others_closed":  # gain 1 is the closed loop itself: stable
        assert unstable(1.0) == 0
    # the delay margin: phase margin / crossover angular frequency
    assert np.isclose(m.delay_margin_s, np.radians(m.phase_margin_deg)
                      / (2 * np.pi * m.gain_crossover_hz))


@pytest.mark.parametrize("kind", ["alone", "others_closed"])
def test_margins_agree_with_python_control(loops, kind):
    """python-control's own frequency response of the same state-space loop, and its
    stability_margins on it."""
    m = margins_of(loops, 3, kind)
    sys = loops.to_control(3, kind)
    w = 2 * np.pi * np.geomspace(1e-2, 1e3, 6000)
    h = np.asarray(sys(1j * w)).ravel()  # python-control evaluates its state space
    mag, phase = np.abs(h), np.degrees(np.unwrap(np.angle(h)))
    gm, pm, _, wpc, wgc, _ = control.stability_margins((mag, phase, w))
    assert np.isclose(m.gain_margin, gm, rtol=2e-3)
    assert np.isclose(m.phase_margin_deg, pm, rtol=2e-3)
    assert np.isclose(2 * np.pi * m.phase_crossover_hz, wpc, rtol=2e-3)
    assert np.isclose(2 * np.pi * m.gain_crossover_hz, wgc, rtol=2e-3)


def test_modes_margins_cli(tmp_path, capsys, monkeypatch):
    from ddts_jax.cli import main

    out, fig = tmp_path / "m.csv", tmp_path / "m.png"
    assert main(["modes", "--margins-out", str(out), "--margins-plot", str(fig)]) == 0
    text = capsys.readouterr().out
    assert "others_closed" in text and "GM [dB]" in text
    lines = out.read_text().splitlines()
    assert lines[0].startswith("actuator,loop,gain_margin") and len(lines) == 13
    assert fig.stat().st_size > 10000
    # without python-control: a one-line error, exit 2, nothing written
    monkeypatch.setitem(__import__("sys").modules, "control", None)
    out2 = tmp_path / "m2.csv"
    assert main(["modes", "--margins-out", str(out2)]) == 2
    err = capsys.readouterr().err
    assert "control" in err and err.count("\n") == 1 and not out2.exists()

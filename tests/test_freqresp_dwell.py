"""Sine dwells on the batched fixed-step engine (`analysis/_dwell.py`, issue 20).

Checked against two things computed another way: the adaptive solve (one diffrax
`simulate` per frequency under `jax.vmap`, the earlier method) with the friction band, and,
at a small amplitude without the friction band (F_f = 0), the linearised transfer function
(`linearize`: exact Jacobians, C (jwI - A)^-1 B), to which the nonlinear dwell tends.
benchmarks/dwell_accuracy.json has the README's 30 frequencies.
"""

from __future__ import annotations

import numpy as np
import pytest

from ddts_jax.analysis import frequency_response
from ddts_jax.analysis._dwell import STEPS_PER_PERIOD, dwell_step
from ddts_jax.cli import main


def _gain_phase_diff(a, b):
    """dB and degrees of a / b (complex arrays)."""
    r = np.asarray(a) / np.asarray(b)
    return 20 * np.log10(np.abs(r)), np.degrees(np.angle(r))


def test_fixed_step_dwell_matches_adaptive_dwell(params, command):
    """Friction band on (the README's case), 1 mm heave, frequencies up to the README's
    fmax (50 Hz, where the step is 1 / (20 f_max) = 1 ms): the commanded axis within
    0.01 dB and 0.1 deg of the adaptive solve at rtol 1e-8, the cross-axes within 1e-4."""
    f = np.array([3.0, 23.6, 50.0])
    kw = dict(method="dwell", settle=0.5, periods=4)
    fixed = frequency_response(params, command, "x_I", 1e-3, f, **kw)
    ref = frequency_response(params, command, "x_I", 1e-3, f, engine="adaptive", rtol=1e-8,
                             **kw)  # fmt: skip
    d_gain, d_phase = _gain_phase_diff(fixed.response[:, 0], ref.response[:, 0])
    assert np.all(np.abs(d_gain) < 0.01), d_gain
    assert np.all(np.abs(d_phase) < 0.1), d_phase
    np.testing.assert_allclose(fixed.response[:, 1:], ref.response[:, 1:], atol=1e-4)
    assert np.abs(ref.response[:, 0]).max() > 1.3  # the heave resonance (~23.6 Hz)


def test_small_amplitude_dwell_without_friction_band_tends_to_the_linear_response(params,
                                                                                  command):
    """F_f = 0 and 10 um heave (geometric nonlinearity ~ amplitude / leg length ~ 4e-6):
    the dwell's gain and phase within 1e-3 dB and 0.01 deg of the linear transfer function,
    from below the first table mode to the README's fmax."""
    f = np.array([2.0, 9.2, 23.6, 50.0])
    amp = 1e-5
    lin = frequency_response(params, command, "x_I", amp, f, friction_band=False)
    dw = frequency_response(params, command, "x_I", amp, f, method="dwell", friction_band=False,
                            settle=1.0, periods=4)  # fmt: skip
    d_gain, d_phase = _gain_phase_diff(dw.response[:, 0], lin.response[:, 0])
    assert np.all(np.abs(d_gain) < 1e-3), d_gain
    assert np.all(np.abs(d_phase) < 0.01), d_phase
    np.testing.assert_allclose(dw.response[:, 1:], lin.response[:, 1:], atol=1e-4)


def test_dwell_step_is_the_smaller_of_the_table_step_and_the_fmax_step():
    assert dwell_step(np.geomspace(0.5, 50.0, 30)) == pytest.approx(1.0 / (STEPS_PER_PERIOD * 50))
    # low frequencies only: the table step for 1e-3 dB relative to the table's 5 cm
    assert dwell_step(np.array([0.5, 1.0])) == 0.0055


def test_failed_dwell_exits_1_naming_the_frequency(tmp_path, capsys):
    """A 2 m heave leaves the stroke: exit 1, the frequency and the reason on stderr."""
    argv = ["freqresp", "--axis", "x_I", "--amplitude", "2", "--method", "dwell", "--n", "2",
            "--fmin", "1", "--fmax", "2", "--out", str(tmp_path / "b.csv")]  # fmt: skip
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "ddts: dwell at 1 Hz failed: stroke limit exceeded" in err
    assert not (tmp_path / "b.csv").exists()

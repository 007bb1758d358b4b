"""Sine dwells on the batched fixed-step engine (`analysis/_dwell.py`, issue 20).

Checked against two things computed another way: the adaptive solve (one diffrax
`simulate` per frequency under `jax.vmap`, the earlier method) with the friction band, and,
at a small amplitude without the friction band (F_f = 0), the linearised transfer function
(`linearize`: exact Jacobians, C (jwI - A)^-1 B), to which the nonlinear dwell tends.
benchmarks/dwell_accuracy.json has the README's 30 frequencies.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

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


def test_small_amplitude_dwell_without_friction_band_tends_to_the_linear_response(
        params, command, monkeypatch):  # fmt: skip
    """F_f = 0 and 10 um heave (geometric nonlinearity ~ amplitude / leg length ~ 4e-6):
    the dwell's gain and phase within 1e-3 dB and 0.01 deg of the linear transfer function,
    from below the first table mode to the README's fmax.  Two questions of one structure
    (issue 20): other frequencies, fmax (so another step and output rate) and settle time,
    the same padded sizes (4 members, 4096 steps and samples): the second one traces nothing
    (the vector field is called only while a program is traced) and answers its own
    question (checked against the linear response at its frequencies)."""
    import ddts_jax.solving._fixed_batch as fb
    from ddts_jax.analysis import _dwell

    traces = []
    field = fb.vector_field
    monkeypatch.setattr(fb, "vector_field", lambda *a: traces.append(1) or field(*a))
    from ddts_jax.runtime import _export

    monkeypatch.setattr(_dwell, "_PROGRAMS", {})  # this test's first call compiles
    # and traces: no export on disk (a CLI test before it may have turned the cache on)
    monkeypatch.setattr(_export, "compilation_cache_dir", lambda: None)
    amp = 1e-5
    for f, settle in (([2.0, 9.2, 23.6, 50.0], 1.0), ([2.5, 12.0, 30.0, 45.0], 1.2)):
        f = np.array(f)
        lin = frequency_response(params, command, "x_I", amp, f, friction_band=False)
        dw = frequency_response(params, command, "x_I", amp, f, method="dwell",
                                friction_band=False, settle=settle, periods=4)  # fmt: skip
        d_gain, d_phase = _gain_phase_diff(dw.response[:, 0], lin.response[:, 0])
        assert np.all(np.abs(d_gain) < 1e-3), (f, d_gain)
        assert np.all(np.abs(d_phase) < 0.01), (f, d_phase)
        np.testing.assert_allclose(dw.response[:, 1:], lin.response[:, 1:], atol=1e-4)
        if settle == 1.0:
            assert traces, "the first question traced the dwell program"
            traces.clear()
    assert not traces, f"the second question traced the vector field {len(traces)} times"
    assert len(_dwell._PROGRAMS) == 1


def test_dwell_step_is_the_smaller_of_the_table_step_and_the_fmax_step():
    assert dwell_step(np.geomspace(0.5, 50.0, 30)) == pytest.approx(1.0 / (STEPS_PER_PERIOD * 50))
    # low frequencies only: the table step for 1e-3 dB relative to the table's 5 cm
    assert dwell_step(np.array([0.5, 1.0])) == 0.0055


def test_padded_points_lay_out_the_times_in_the_padded_tables():
    """The padded tables of a traced program (`_dense.padded_points`) hold the times asked
    for, in order, each inside its step (tau = t_k + theta h), nothing in the padded steps,
    and the padded slots repeat the last time."""
    from ddts_jax.solving._dense import padded_points, points
    from ddts_jax.solving._segments import sample_times

    h, n = 0.3 / 250, 250
    ts = sample_times(0.0, 0.3, 1000.0)  # 1 ms samples, 1.2 ms steps: 0 ... 2 per step
    p = padded_points(ts, 0.0, h, n, rows=512, size=512, m=4)
    assert p.start and p.theta.shape == (512, 4) and p.slots.shape == (511,)
    assert points(ts, 0.0, h, n).m == 2
    got = p.tau.reshape(-1)[p.slots]
    np.testing.assert_array_equal(got[: ts.size - 1], ts[1:])
    assert np.all(got[ts.size - 1 :] == ts[-1])
    k = np.arange(512)[:, None]
    np.testing.assert_allclose(np.where(p.mask, p.tau, 0.0),
                               np.where(p.mask, k * h + p.theta * h, 0.0), atol=1e-15)
    assert p.mask.sum() == ts.size - 1 and not p.mask[n:].any()
    assert p.mask.reshape(-1)[p.slots[: ts.size - 1]].all()
    with pytest.raises(ValueError, match="cannot pad"):
        padded_points(ts, 0.0, h, n, rows=128, size=256)


def test_failed_dwell_exits_1_naming_the_frequency(tmp_path, capsys):
    """A 2 m heave leaves the stroke: exit 1, the frequency and the reason on stderr."""
    argv = ["freqresp", "--axis", "x_I", "--amplitude", "2", "--method", "dwell", "--n", "2",
            "--fmin", "1", "--fmax", "2", "--out", str(tmp_path / "b.csv")]  # fmt: skip
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert "ddts: dwell at 1 Hz failed: stroke limit exceeded" in err
    assert not (tmp_path / "b.csv").exists()


CHILD = r"""
import json, sys
from ddts_jax.cli import main, own_process_settings
own_process_settings(True)  # as the `ddts freqresp` process sets itself up, before JAX
import ddts_jax.solving._fixed_batch as fb
traces = []
field = fb.vector_field
fb.vector_field = lambda *a: traces.append(1) or field(*a)  # called only while tracing
code = main(sys.argv[1:])
print("RESULT " + json.dumps({"rc": code, "traces": len(traces)}))
"""


def _freqresp_child(cache: Path, cwd: Path, *argv: str) -> dict:
    root = Path(__file__).resolve().parent.parent
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "EQX_ON_ERROR")}
    env.update(DDTS_CACHE_DIR=str(cache), PYTHONPATH=str(root))
    p = subprocess.run([sys.executable, "-c", CHILD, "freqresp", "--axis", "x_I",
                        "--amplitude", "1e-3", "--method", "dwell", "--n", "3", *argv],
                       env=env, cwd=cwd, capture_output=True, text=True,
                       timeout=900)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    return json.loads([x for x in p.stdout.splitlines() if x.startswith("RESULT ")][-1][7:])


def test_a_later_process_with_other_frequencies_loads_the_exported_dwell_program(tmp_path):
    """Two `ddts freqresp --method dwell` processes with one cache folder: the first traces
    and exports the dwell program, the second (other --fmin/--fmax: another end time, step
    and output rate, the same padded sizes) loads it and traces nothing of the model, and
    writes the response at its own frequencies."""
    from ddts_jax.runtime import _export

    if not _export.available():
        pytest.skip("jax.export serialization needs flatbuffers")
    cache = tmp_path / "cache"
    first = _freqresp_child(cache, tmp_path, "--fmin", "1", "--fmax", "2", "--out", "a.csv")
    assert first["rc"] == 0 and first["traces"] > 0, first
    exports = sorted((cache / "ddts_analysis_exports").glob("*.jaxexport"))
    assert len(exports) == 1
    second = _freqresp_child(cache, tmp_path, "--fmin", "1.2", "--fmax", "2.5", "--out",
                             "b.csv")  # fmt: skip
    assert second == {"rc": 0, "traces": 0}, second
    assert sorted((cache / "ddts_analysis_exports").glob("*.jaxexport")) == exports
    a, b = (np.genfromtxt(tmp_path / n, delimiter=",", names=True, dtype=None,
                          encoding="utf-8") for n in ("a.csv", "b.csv"))  # fmt: skip
    np.testing.assert_allclose(a["frequency_hz"], np.geomspace(1.0, 2.0, 3))
    np.testing.assert_allclose(b["frequency_hz"], np.geomspace(1.2, 2.5, 3))
    assert np.all(np.isfinite(b["gain_db"])) and not np.allclose(a["gain_db"], b["gain_db"])

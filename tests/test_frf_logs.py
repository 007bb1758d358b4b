"""Frequency responses from logs: H1, coherence, the model beside it (issue 23 item 2)."""

import numpy as np
import pytest
from scipy import signal as sps

import ddts_jax
from ddts_jax._errors import InputError
from ddts_jax.analysis import _frf_logs as fl
from ddts_jax.analysis._linearize import without_friction_band
from ddts_jax.io import save_results, write_table
from ddts_jax.model import _signals as sig

X0 = np.array([-2.69, 0.0, 0.0, 0.0, 0.0, 0.0])
POSE = ("x_I", "y_I", "z_I", "theta", "psi", "phi")


def _synthetic_log(path, u, fs, systems, drop_command=False):
    """A log of a known linear system: pose_k = x0_k + sum_j G_kj u_j (the discrete-time
    systems `_discrete(g, fs)`, scipy dlsim)."""
    n = u.shape[0]
    t = np.arange(n) / fs
    y = np.zeros((n, 6))
    for (k, j), g in systems.items():
        y[:, k] += sps.dlsim(_discrete(g, fs), u[:, j])[1][:, 0]
    cols = ["t", *POSE] + ([] if drop_command else [f"cmd_{p}" for p in POSE])
    data = [t, *(X0[k] + y[:, k] for k in range(6))]
    if not drop_command:
        data += [X0[k] + u[:, k] for k in range(6)]
    write_table(path, cols, np.stack(data, axis=1))
    return t


def _discrete(sys, fs):
    return sys.to_discrete(1.0 / fs, method="bilinear")


def _G(sys, f, fs=200.0):
    return sps.dfreqresp(_discrete(sys, fs), 2 * np.pi * f / fs)[1]


SYS = {  # (output, input): a resonance, a lag, and a cross-coupling
    (0, 0): sps.lti([1.0], [1 / (2 * np.pi * 8) ** 2, 2 * 0.2 / (2 * np.pi * 8), 1.0]),
    (1, 1): sps.lti([1.0], [1 / (2 * np.pi * 5), 1.0]),
    (1, 0): sps.lti([0.1], [1 / (2 * np.pi * 12), 1.0]),
}


def test_multiple_input_h1_recovers_a_known_system(tmp_path):
    """Two uncorrelated random inputs in one log: H1 = Syx Sxx^-1 separates the paths
    (a one-input estimate of each would be biased by the other input only in variance,
    but the cross term (1, 0) needs both)."""
    fs, n = 200.0, 24000
    rng = np.random.RandomState(0)
    b, a = sps.butter(4, [1.0, 30.0], btype="band", fs=fs)
    u = np.zeros((n, 6))
    u[:, :2] = 1e-3 * sps.lfilter(b, a, rng.standard_normal((n, 2)), axis=0)
    path = tmp_path / "two.csv"
    _synthetic_log(path, u, fs, SYS)
    est = fl.frf_from_logs(path, segment=4.0)["pose"]
    assert est.inputs == ("cmd_x_I", "cmd_y_I") and "legs" not in fl.frf_from_logs(path)
    f = est.frequency_hz
    sel = (f > 2) & (f < 25)
    for (k, j), g in SYS.items():
        rel = np.abs(est.H[sel, k, j] / _G(g, f[sel]) - 1)
        assert rel.max() < 0.03, (k, j, rel.max())
    assert np.all(est.coherence[sel, :2] > 0.98)
    # the same from two logs, one input each: the averaged spectra give the full matrix
    u1, u2 = u.copy(), u.copy()
    u1[:, 1], u2[:, 0] = 0.0, 0.0
    p1, p2 = tmp_path / "a.csv", tmp_path / "b.csv"
    _synthetic_log(p1, u1, fs, SYS)
    _synthetic_log(p2, u2, fs, SYS)
    est2 = fl.frf_from_logs([p1, p2], segment=4.0)["pose"]
    for (k, j), g in SYS.items():
        assert np.abs(est2.H[sel, k, j] / _G(g, f[sel]) - 1).max() < 0.03
    # fully correlated inputs in one log: refused
    u3 = u.copy()
    u3[:, 1] = 0.5 * u[:, 0]
    p3 = tmp_path / "corr.csv"
    _synthetic_log(p3, u3, fs, SYS)
    with pytest.raises(InputError, match="correlated"):
        fl.frf_from_logs(p3, segment=4.0)


def test_a_log_without_the_command_columns_is_bad_input(tmp_path, capsys):
    fs, n = 100.0, 2000
    u = np.zeros((n, 6))
    u[:, 0] = 1e-3 * np.sin(2 * np.pi * 3 * np.arange(n) / fs)
    path = tmp_path / "nocmd.csv"
    _synthetic_log(path, u, fs, SYS, drop_command=True)
    from ddts_jax.cli import main

    out = tmp_path / "frf.csv"
    assert main(["freqresp", "--from-log", str(path), "--out", str(out)]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]
    assert len(err) == 1 and str(path) in err[0] and "cmd_x_I" in err[0]
    assert "Traceback" not in err[0] and not out.exists()
    # without --from-log the sine options are still required
    assert main(["freqresp", "--amplitude", "0.01"]) == 2
    assert "--axis" in capsys.readouterr().err


@pytest.fixture(scope="module")
def nofriction(params):
    return without_friction_band(params)


def _simulated_log(params, cmd, t1, path, rate=250.0):
    sol = ddts_jax.simulate(params, cmd, t1, rate=rate)
    save_results(sol, path)
    return path


def _check_against_model(est, params, band, dB=0.5, deg=3.0, threshold=0.95):
    f = est.frequency_hz
    G = np.full((f.size, 6, len(est.inputs)), np.nan, dtype=complex)
    G[f > 0] = fl.select_excited(fl.model_frf(params, X0, f[f > 0]), est)
    inband = (f >= band[0]) & (f <= band[1])
    est = est._replace(coherence=np.where(inband[:, None], est.coherence, 0.0))
    rows = fl.compare_with_model(est, G, threshold)
    for out, inp, dg, dp, n in rows:
        assert n > 10, (out, n)
        assert dg < dB and dp < deg, (out, inp, dg, dp)
    return rows


def test_chirp_and_multisine_match_the_linear_model(nofriction, tmp_path):
    """One axis each, F_f = 0: a log chirp 1-30 Hz (whole-record ratio, boxcar) and a
    Schroeder multisine 1-30 Hz, df 0.5 Hz (one 2 s period per segment, boxcar, the first
    two seconds skipped) give the linear model's FRF within 0.5 dB and 3 degrees in their bands."""
    chirp = sig.chirp(X0, [1e-3, 0, 0, 0, 0, 0], 1.0, 30.0, 6.0, taper=0.5, sweep="log")
    p = _simulated_log(nofriction, chirp, 7.0, tmp_path / "chirp.csv")
    est = fl.frf_from_logs(p, nofriction, window="boxcar", segment=7.0, overlap=0.0)["pose"]
    assert est.n_averages == 1
    # inside the sweep, away from the tapered ends (1-1.7 Hz and 24-30 Hz are swept
    # while the amplitude fades)
    _check_against_model(est, nofriction, (2.0, 20.0))
    # (the signal runs on past the log's end: its fade-out would break the periodicity)
    ms = sig.multisine(X0, [0, 1e-3, 0, 0, 0, 0], 1.0, 30.0, 0.5, 8.0, taper=0.25)
    p = _simulated_log(nofriction, ms, 6.0, tmp_path / "ms.csv")
    est = fl.frf_from_logs(p, nofriction, window="boxcar", segment=2.0, overlap=0.0,
                           skip=2.0)["pose"]
    assert est.n_averages == 2
    assert np.allclose(est.frequency_hz[est.coherence[:, 1] > 0], np.arange(2, 61) * 0.5)
    _check_against_model(est, nofriction, (1.0, 30.0))


@pytest.mark.slow
def test_random_log_h1_matches_the_linear_model(nofriction, tmp_path, capsys):
    """The issue-23 target: a 60 s band-limited random log (1-30 Hz, 1 mm / 1 mrad RMS on
    all six axes, uncorrelated) of the reference facility with F_f = 0: the 6 x 6 H1
    (Hann, 6 s segments, 75 % overlap) matches the linear model within 0.5 dB and
    3 degrees wherever the multiple coherence exceeds 0.95, on every diagonal term.  Also
    through the command line (CSV and figure)."""
    cmd = sig.band_limited_random(X0, [1e-3] * 6, 1.0, 30.0, 60.0, seed=1, taper=0.5)
    p = _simulated_log(nofriction, cmd, 60.0, tmp_path / "random.csv")
    est = fl.frf_from_logs(p, nofriction, segment=6.0, skip=1.0)
    assert est["pose"].inputs == tuple(f"cmd_{n}" for n in POSE)
    _check_against_model(est["pose"], nofriction, (0.0, np.inf))
    assert "legs" in est and est["legs"].H.shape[1:] == (6, 6)
    from ddts_jax.cli import main

    out, fig = tmp_path / "frf.csv", tmp_path / "frf.png"
    argv = ["freqresp", "--from-log", str(p), "--no-friction-band", "--segment", "6",
            "--skip", "1", "--out", str(out), "--plot", str(fig)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert text.count("largest difference to the model") == 12  # pose and legs diagonals
    lines = out.read_text().splitlines()
    assert lines[0] == ",".join(fl.FRF_COLUMNS)
    assert len(lines) - 1 == 2 * 36 * est["pose"].frequency_hz.size
    assert fig.stat().st_size > 20000


def test_freqresp_from_log_cli_writes_table_and_figure(tmp_path, capsys):
    fs, n = 100.0, 6000
    rng = np.random.RandomState(1)
    b, a = sps.butter(4, [1.0, 20.0], btype="band", fs=fs)
    u = np.zeros((n, 6))
    u[:, 0] = 1e-3 * sps.lfilter(b, a, rng.standard_normal(n))
    path = tmp_path / "one.csv"
    _synthetic_log(path, u, fs, {(0, 0): SYS[(0, 0)]})
    from ddts_jax.cli import main

    out, fig = tmp_path / "frf.csv", tmp_path / "frf.png"
    argv = ["freqresp", "--log", str(path), "--segment", "5", "--window", "hamming",
            "--out", str(out), "--plot", str(fig)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "x_I / cmd_x_I" in text and "1 excited input(s)" in text
    lines = out.read_text().splitlines()
    assert lines[0] == ",".join(fl.FRF_COLUMNS) and len(lines) == 1 + 6 * 251
    assert fig.stat().st_size > 10000
    # no leg lengths in this log: --plot-legs is bad input; a bad window too
    assert main(argv + ["--plot-legs", str(tmp_path / "legs.png")]) == 2
    assert "l_p_1" in capsys.readouterr().err
    assert main(["freqresp", "--log", str(path), "--window", "nonsense"]) == 2
    assert "--window" in capsys.readouterr().err

"""Drive iteration on a rig (issue 23 item 4): a measured FRF in the update, the one-step
mode of the rig loop, with the simulator standing in for the rig on a facility 10 % off the
model in beta_e, K_c and F_f."""

import csv
import json

import numpy as np
import pytest

import ddts_jax
from ddts_jax import drive
from ddts_jax._errors import InputError
from ddts_jax.analysis import _frf_logs as fl
from ddts_jax.cli import main
from ddts_jax.drive._grid import knot_grid, sample_command, table_command
from ddts_jax.io import save_results, write_table
from ddts_jax.model import _signals as sig
from ddts_jax.model._commands import POSE_NAMES

T1 = 1.5  # s: the docking-like capture (contact at 1.2 s), multi-axis
RATE = 250.0  # Hz: the rig's log rate (the FRF band ends at 25 Hz)
OFF_KEYS = ("hydraulics.beta_e", "hydraulics.K_c", "friction.F_f")
X0 = [-2.69, 0.0, 0.0, 0.0, 0.0, 0.0]


@pytest.fixture(scope="module")
def off(params):
    """The 'rig': the reference facility with beta_e, K_c and F_f 10 % high."""
    p = params
    for k in OFF_KEYS:
        p = ddts_jax.set_value(p, k, 1.1 * float(ddts_jax.get_value(p, k)))
    return p


@pytest.fixture(scope="module")
def target():
    return drive.docking_target(T1)


def _write_pose_csv(path, t, poses):
    write_table(path, ["t", *POSE_NAMES], np.column_stack([t, poses]))


def _play(rig, tk, values, path):
    """Play a drive on the rig and record its log (a `ddts simulate` CSV)."""
    sol = ddts_jax.simulate(rig, table_command(tk, values), T1, rate=RATE)
    save_results(sol, path)
    return path


def _loop(params, rig, target, tmp_path, steps=10, frf=None):
    """play -> record -> step, `steps` times; the peak translation (m) and rotation (rad)
    errors of each recorded response, (steps + 1, 2)."""
    tk = knot_grid(T1, 0.01)
    d = sample_command(target, tk)  # drive 0: the target itself
    peaks = []
    for k in range(steps + 1):
        log = _play(rig, tk, d, tmp_path / f"rig_{k}.csv")
        res = drive.step(params, target, (tk, d), log, frf=frf, check_model=(k == 0))
        assert res.ok, res.message()
        e = res.errors_before
        peaks.append((e["peak_translation_m"], e["peak_rotation_rad"]))
        d = res.values
    return np.array(peaks)


@pytest.mark.slow
def test_rig_loop_with_the_model_frf(params, off, target, tmp_path):
    """10 rig steps with the model's FRF on the off-model facility: the peak error falls
    at least 30x.  Measured (benchmarks/rig_drive_results.json) 189x in translation
    (0.91 mm to 4.8 um, level from step 2 on) and 106x in rotation (0.20 to 0.0019 mrad); asserted 60x
    and 40x, margins below the measurement above the issue's 30x."""
    peaks = _loop(params, off, target, tmp_path)
    assert peaks[0, 0] > 5e-4  # the plain command is off by more than half a millimetre
    red = peaks[0] / peaks[-1]
    assert red[0] >= 60.0 and red[1] >= 40.0, peaks
    assert np.all(peaks[-1] <= 1.2 * peaks.min(axis=0))  # it does not diverge again


def _random_frf(rig, tmp_path, duration):
    """H1 estimate (CSV as ddts freqresp --from-log writes it) from a band-limited random
    log of the rig: 0.5-30 Hz, 1 mm / 1 mrad RMS on all six axes, uncorrelated."""
    cmd = sig.band_limited_random(X0, [1e-3] * 6, 0.5, 30.0, duration, 1)
    log = tmp_path / "random.csv"
    save_results(ddts_jax.simulate(rig, cmd, duration, rate=RATE), log)
    est = fl.frf_from_logs(log, segment=2.0)["pose"]
    path = tmp_path / "frf.csv"
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(fl.FRF_COLUMNS)
        w.writerows(fl.frf_rows(est))
    return path


@pytest.mark.slow
def test_rig_loop_with_a_measured_frf(params, off, target, tmp_path):
    """The same loop with the FRF estimated from a 12 s random log of the off facility
    (2 s Welch segments, diagonal coherence above 0.97 over 2-25 Hz).  Measured 247x in
    translation, 126x in rotation; asserted 60x and 40x as above."""
    frf = _random_frf(off, tmp_path, 12.0)
    peaks = _loop(params, off, target, tmp_path, frf=frf)
    red = peaks[0] / peaks[-1]
    assert red[0] >= 60.0 and red[1] >= 40.0, peaks


# --- the measured FRF ------------------------------------------------------------------------


def _frf_csv(path, f, H):
    """An FRF table in the format of ddts freqresp --from-log (re/im of each entry)."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(fl.FRF_COLUMNS)
        for i, out in enumerate(POSE_NAMES):
            for j, inp in enumerate(fl.POSE_IN):
                for k, fk in enumerate(f):
                    h = H[k, i, j]
                    w.writerow(["pose", fk, out, inp, h.real, h.imag] + [0.0] * 5)
    return path


def test_measured_frf_round_trip_and_interpolation(tmp_path):
    """read_frf gives the table back; measured_frf interpolates re/im linearly and holds
    the ends."""
    f = np.arange(1.0, 31.0)
    rng = np.random.default_rng(1)
    H = rng.normal(size=(f.size, 6, 6)) + 1j * rng.normal(size=(f.size, 6, 6))
    p = _frf_csv(tmp_path / "frf.csv", f, H)
    f2, H2 = fl.read_frf(p)
    np.testing.assert_allclose(f2, f)
    np.testing.assert_allclose(H2, H, rtol=1e-15)
    grid = np.array([0.0, 1.5, 10.25, 40.0])
    G = drive.measured_frf(p, grid, (0, 3), 25.0)
    assert G[1, 0, 3] == pytest.approx(0.5 * (H[0, 0, 3] + H[1, 0, 3]))
    assert G[2, 3, 0] == pytest.approx(0.75 * H[9, 3, 0] + 0.25 * H[10, 3, 0])
    assert G[0, 0, 0] == H[0, 0, 0] and G[3, 3, 3] == H[-1, 3, 3]
    assert G[2, 1, 1] == 1.0 and G[2, 1, 0] == 0.0  # not iterated: identity


def test_iterate_with_a_measured_frf_is_the_model_update(params, target):
    """iterate(frf=...) with the model's own FRF tabulated at 0.5 Hz spacing (as a
    measured one would be) gives the update of the model's FRF, to the interpolation."""
    from ddts_jax.drive._grid import table_command as tc

    fm = np.arange(0.5, 30.01, 0.5)
    tk = knot_grid(T1, 0.01)
    H = drive.closed_loop_frf(params, tc(tk, sample_command(target, tk)), fm)
    a = drive.iterate(params, target, T1, iterations=2, rate=250.0)
    b = drive.iterate(params, target, T1, iterations=2, rate=250.0, frf=(fm, H))
    assert b.settings["frf"] == "measured" and a.settings["frf"] == "model"
    assert b.peak_after < 0.05 * b.peak_before
    assert b.peak_after == pytest.approx(a.peak_after, rel=0.2)
    assert not np.array_equal(a.values, b.values)  # the measured FRF was used


def test_frf_not_covering_the_band_is_bad_input(params, target, tmp_path, capsys):
    f = np.arange(1.0, 21.0)
    p = _frf_csv(tmp_path / "short.csv", f, np.ones((f.size, 6, 6), dtype=complex))
    with pytest.raises(InputError, match=r"1 \.\. 20 Hz .* 2 \.\. 25 Hz"):
        drive.iterate(params, target, T1, frf=p)
    tgt = tmp_path / "target.csv"
    tk = knot_grid(T1, 0.01)
    _write_pose_csv(tgt, tk, sample_command(target, tk))
    assert main(["drive", "--target", str(tgt), "--out", str(tmp_path / "d.csv"),
                 "--frf", str(p)]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(p) in err and "25 Hz" in err, err
    assert not (tmp_path / "d.csv").exists()


def test_malformed_frf_is_bad_input(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("frequency_hz,gain_db\n1,0\n")
    with pytest.raises(InputError, match="not an FRF table"):
        fl.read_frf(bad)
    bad2 = tmp_path / "bad2.csv"
    bad2.write_text(",".join(fl.FRF_COLUMNS) + "\npose,1.0,x_I,cmd_x_I,one,0,0,0,0,0,0\n")
    with pytest.raises(InputError, match="line 2"):
        fl.read_frf(bad2)


# --- one step: bad input -------------------------------------------------------------------


@pytest.fixture()
def files(target, tmp_path):
    tk = knot_grid(T1, 0.01)
    _write_pose_csv(tmp_path / "target.csv", tk, sample_command(target, tk))
    _write_pose_csv(tmp_path / "drive.csv", tk, sample_command(target, tk))
    return tmp_path


def _step_argv(d, response, *extra):
    return ["drive", "--step", "--target", str(d / "target.csv"), "--drive",
            str(d / "drive.csv"), "--response", str(response), "--out", str(d / "next.csv"),
            *extra]  # fmt: skip


def test_step_response_on_another_time_base(files, target, capsys):
    t = np.arange(0.0, 2.0 + 1e-9, 1 / 200.0)
    _write_pose_csv(files / "rig.csv", t, sample_command(target, np.minimum(t, T1)))
    assert main(_step_argv(files, files / "rig.csv")) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "rig.csv" in err and "0 .. 2 s at 200 Hz" in err and "0 .. 1.5 s" in err, err
    assert not (files / "next.csv").exists()


def test_step_response_without_pose_columns(files, capsys):
    t = np.arange(0.0, T1 + 1e-9, 1 / 200.0)
    write_table(files / "rig.csv", ["t", *(f"l_p_{i}" for i in range(1, 7))],
                np.column_stack([t, np.full((t.size, 6), 1.3)]))  # fmt: skip
    assert main(_step_argv(files, files / "rig.csv")) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "rig.csv" in err and "x_I" in err, err


def test_step_drive_on_another_span_and_missing_options(files, target, capsys):
    tk = knot_grid(1.0, 0.01)
    _write_pose_csv(files / "drive.csv", tk, sample_command(target, tk))
    t = np.arange(0.0, T1 + 1e-9, 1 / 200.0)
    _write_pose_csv(files / "rig.csv", t, sample_command(target, t))
    assert main(_step_argv(files, files / "rig.csv")) == 2
    err = capsys.readouterr().err.strip()
    assert "drive.csv" in err and "0 .. 1 s" in err and "0 .. 1.5 s" in err, err
    assert main(["drive", "--step", "--target", str(files / "target.csv"), "--out",
                 str(files / "next.csv"), "--response", str(files / "rig.csv")]) == 2  # fmt: skip
    assert "--drive" in capsys.readouterr().err
    assert main(["drive", "--target", str(files / "target.csv"), "--out",
                 str(files / "next.csv"), "--drive", str(files / "drive.csv")]) == 2  # fmt: skip
    assert "only with --step" in capsys.readouterr().err


# --- one step from the command line --------------------------------------------------------


def test_step_cli_matches_the_python_api(params, off, target, files, capsys):
    """ddts drive --step on a `ddts simulate` log of the rig writes the drive that
    drive.step computes, and reports the error of the response given."""
    tk = knot_grid(T1, 0.01)
    d0 = sample_command(target, tk)
    log = _play(off, tk, d0, files / "rig_0.csv")
    rc = main(_step_argv(files, log, "--report", str(files / "step.json"),
                         "--no-model-check"))  # fmt: skip
    out = capsys.readouterr().out
    assert rc == 0 and "error of the response given: peak" in out and " mm, " in out, out
    rep = json.loads((files / "step.json").read_text())
    t_t, p_t = ddts_jax.io.read_pose_table(files / "target.csv")  # the target as the CLI reads it
    res = drive.step(params, ddts_jax.TableCommand.from_samples(t_t, p_t), (tk, d0), log,
                     check_model=False)  # fmt: skip
    tn, vn = ddts_jax.io.read_pose_table(files / "next.csv")
    np.testing.assert_allclose(tn, tk, atol=1e-12)
    np.testing.assert_allclose(vn, res.values, rtol=0, atol=1e-12)
    assert rep["peak_error_before"] == pytest.approx(res.peak_before, rel=1e-12)
    assert rep["error_before"]["peak_translation_m"] > 5e-4  # the plain command's error
    assert np.max(np.abs(vn - d0)) > 1e-4  # the drive moved
    assert (files / "next.toml").exists()

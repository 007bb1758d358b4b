"""`ddts sweep` on the command line: a full run (Parquet, histories, plot, summary, resume of
a finished run) and every kind of bad input (exit 2, one line, nothing written)."""

import re

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

import ddts_jax as ddts
from ddts_jax.cli import main

BASE = ["sweep", "--t1", "0.3", "--settle", "0.1", "--rate", "100", "--chunk", "4",
        "--seed", "7", "--no-progress"]
VARY = ["--vary", "hydraulics.beta_e=uniform:5e8:9e8", "--vary", "servo.K_g=grid:0.0495"]


def test_cli_sweep_writes_rows_histories_and_plot(tmp_path, capsys, params, command):
    out, h5, png = tmp_path / "s.parquet", tmp_path / "h.h5", tmp_path / "s.png"
    argv = BASE + VARY + ["--n", "5", "--out", str(out), "--histories", str(h5),
                          "--history-rate", "50", "--history-channels", "l_p,dp",
                          "--plot", str(png)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "5 samples, 5 ok, 0 failed" in text and "rms_leg_error" in text
    table = pq.read_table(out)
    assert table.column_names[:3] == ["sample", "hydraulics.beta_e", "servo.K_g"]
    assert table.num_rows == 5 and set(table.column("status").to_pylist()) == {"ok"}
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with h5py.File(h5) as f:
        hist, t = f["histories"][...], f["t"][...]
        channels = list(f.attrs["channels"])
    assert hist.shape == (5, 16, 12) and channels[0] == "l_p_1" and channels[6] == "dp_1"
    np.testing.assert_allclose(t, np.arange(16) / 50)
    # sample 2's history is the single simulation's channels at 50 Hz
    p = ddts.set_value(params, "hydraulics.beta_e", table.column("hydraulics.beta_e")[2].as_py())
    sol = ddts.simulate(p, command, 0.3, rate=100.0, throw=False, max_steps=950)
    np.testing.assert_allclose(hist[2, :, :6], np.asarray(sol.l_p)[::2], rtol=1e-9)
    np.testing.assert_allclose(hist[2, :, 6:], np.asarray(sol.dp)[::2], rtol=1e-7, atol=1e-3)
    # rerunning the finished sweep recomputes nothing and keeps the files
    before = out.read_bytes(), h5.read_bytes()
    assert main(argv) == 0
    assert (out.read_bytes(), h5.read_bytes()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h.h5", "s.parquet", "s.png"]


def test_cli_sweep_accuracy_writes_rows_and_histories_at_the_same_times(tmp_path, capsys, params,
                                                                         command):
    """`--accuracy`: fixed Tsit5 steps of 5.5 ms (the table's step for 1e-6 m; 5.45 ms steps
    over 0.3 s), histories at 50 Hz, which is not a whole number of steps: the dense
    output gives them at the adaptive sweep's times, to the step's accuracy."""
    out, h5 = tmp_path / "s.parquet", tmp_path / "h.h5"
    argv = BASE + VARY + ["--n", "5", "--out", str(out), "--histories", str(h5),
                          "--history-rate", "50", "--history-channels", "l_p,dp",
                          "--accuracy", "1e-6"]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "fixed Tsit5 steps of 5.5 ms (accuracy 1e-06 m)" in text
    assert "5 samples, 5 ok, 0 failed" in text
    table = pq.read_table(out)
    assert set(table.column("n_steps").to_pylist()) == {55}
    with h5py.File(h5) as f:
        hist, t = f["histories"][...], f["t"][...]
    assert hist.shape == (5, 16, 12)
    np.testing.assert_allclose(t, np.arange(16) / 50)
    p = ddts.set_value(params, "hydraulics.beta_e", table.column("hydraulics.beta_e")[2].as_py())
    sol = ddts.simulate(p, command, 0.3, rate=100.0, throw=False, max_steps=950)
    np.testing.assert_allclose(hist[2, :, :6], np.asarray(sol.l_p)[::2], rtol=0, atol=1e-6)
    # dp: the start-up transient (first 20 ms) is the fixed step's hardest part
    np.testing.assert_allclose(hist[2, 1:, 6:], np.asarray(sol.dp)[2::2], rtol=0, atol=1e4)
    # a different accuracy against the finished file is refused, naming the setting
    assert main(argv[:-1] + ["2e-6"]) == 2
    assert "holds a different sweep (accuracy 1e-06 -> 2e-06)" in capsys.readouterr().err


BAD = [
    (VARY[:2] + ["--vary", "servo.K_gg=uniform:1:2"],
     "unknown parameter key 'servo.K_gg' (did you mean 'servo.K_g'?)"),
    (["--vary", "hydraulics.beta_e=uniform:5e8"], "expected uniform:LO:HI"),
    (["--vary", "hydraulics.beta_e=gauss:1:2"], "unknown distribution 'gauss'"),
    (["--vary", "hydraulics.beta_e=uniform:9e8:5e8"], "LO must be smaller than HI"),
    (["--vary", "hydraulics.beta_e=normal:7e8:0"], "SD must be positive"),
    (["--vary", "hydraulics.beta_e=truncnormal:7e8:-1:5e8:9e8"], "SD must be positive"),
    (["--vary", "hydraulics.beta_e=lognormal:-7e8:0.1"], "MEDIAN and SIGMA must be positive"),
    (["--vary", "hydraulics.beta_e=grid:1,x"], "expected numbers"),
    (["--vary", "hydraulics.beta_e"], "expected KEY=DIST"),
    (["--vary", "geometry.r_a=uniform:1:2"], "only scalar keys"),
    (VARY + ["--n", "0"], "--n must be at least 1"),
    (VARY[:2], "--n: is needed"),
    (VARY + ["--n", "2", "--settle", "0.5"], "--settle 0.5: must lie in [0, t1) s, and t1 = 0.3 s"),
    (VARY + ["--n", "2", "--sampler", "halton"], "invalid choice"),
    (VARY + ["--n", "2", "--histories", "{tmp}/h.h5", "--history-rate", "30"], "must divide"),
    (VARY + ["--n", "2", "--histories", "{tmp}/h.h5"],
     "--histories: needs a history rate (--history-rate)"),
    (VARY + ["--n", "2", "--scheduler", "tcp://127.0.0.1:9"], "--scheduler needs --engine dask"),
    (VARY + ["--n", "2", "--engine", "dask", "--scheduler", "tcp://127.0.0.1:9"],
     "cannot reach the Dask scheduler"),
    (VARY + ["--n", "2", "--accuracy", "0"],
     "argument --accuracy: must be a positive number of metres, got '0'"),
    (VARY + ["--n", "2", "--accuracy=-1e-6"], "must be a positive number of metres"),
    (VARY + ["--n", "2", "--accuracy", "fine"],
     "argument --accuracy: expected a number of metres, got 'fine'"),
    (VARY + ["--n", "2", "--accuracy", "inf"], "must be a positive number of metres"),
    (VARY + ["--n", "2", "--accuracy", "1e-8"],
     "--accuracy 1e-08: no measured step of 'tsit5' reaches 1e-08 m (best 1.14e-07 m)"),
    (VARY + ["--n", "2", "--accuracy", "1e-6", "--shared-step"],
     "--accuracy with --shared-step: --shared-step belongs to the adaptive solver"),
    (VARY + ["--n", "2", "--accuracy", "1e-6", "--rtol", "1e-7"],
     "--accuracy with --rtol: --rtol belongs to the adaptive solver"),
    (VARY + ["--n", "2", "--accuracy", "1e-6", "--max-steps", "900"],
     "--accuracy with --max-steps"),
    (VARY + ["--n", "2", "--rtol", "1.5"], "argument --rtol: must lie between 0 and 1"),
]


@pytest.mark.parametrize("extra, message", BAD)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, extra, message):
    extra = [a.replace("{tmp}", str(tmp_path)) for a in extra]
    out = tmp_path / "s.parquet"
    assert main(BASE + extra + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and message in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("out, message", [
    ("missing/s.parquet", "does not exist"),
    ("s.csv", "unknown format"),
    # a folder that is a regular file: nobody, root included, can create a file under it
    # (a chmod 0o500 folder stops only non-root users)
    ("a_file/s.parquet", r"not writable|does not exist|not a (folder|directory)"),
])
def test_unwritable_output_exits_2(tmp_path, capsys, out, message):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    assert main(BASE + VARY + ["--n", "2", "--out", str(tmp_path / out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and re.search(message, err), err
    assert [p.name for p in tmp_path.iterdir()] == ["a_file"]
    assert blocker.read_text() == "not a folder"


def test_a_different_sweep_against_an_existing_output_is_refused(tmp_path, capsys):
    out = tmp_path / "s.parquet"
    out.write_bytes(b"not a sweep")
    assert main(BASE + VARY + ["--n", "2", "--out", str(out)]) == 2
    assert "is not a ddts sweep result" in capsys.readouterr().err
    assert out.read_bytes() == b"not a sweep" and len(list(tmp_path.iterdir())) == 1


def test_resume_after_kill_9_gives_the_identical_file(tmp_path, capsys):
    """A real `kill -9` of a running `ddts sweep` (a separate process) after its first chunk is
    on disk; the same command rerun resumes and ends with the file of an uninterrupted run."""
    import os
    import signal
    import subprocess
    import sys
    import time

    argv = BASE + VARY + ["--n", "48"]  # 12 chunks of 4
    ref = tmp_path / "ref.parquet"
    assert main(argv + ["--out", str(ref)]) == 0
    out = tmp_path / "out.parquet"
    parts = tmp_path / "out.parquet.parts"
    proc = subprocess.Popen([sys.executable, "-m", "ddts_jax", *argv, "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while not (parts.exists() and any(parts.glob("chunk_*.parquet"))):
            assert proc.poll() is None, "the sweep ended before it could be killed"
            assert time.monotonic() < deadline, "no chunk written within 300 s"
            time.sleep(0.05)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not out.exists()  # killed before the end: no (half-written) output
    done_before = len(list(parts.glob("chunk_*.parquet")))
    assert 1 <= done_before < 12
    capsys.readouterr()
    assert main(argv + ["--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert f"resuming: {done_before} of 12 chunks already done in {parts}" in err, err
    assert out.read_bytes() == ref.read_bytes()
    assert not parts.exists()
    assert main(argv + ["--out", str(out)]) == 0  # finished: said so, nothing recomputed
    assert "already holds this sweep: nothing to compute" in capsys.readouterr().err


def test_two_concurrent_sweeps_give_the_rows_of_a_lone_sweep(tmp_path):
    """Issue 19, item 7: two `ddts sweep --workers 2` started at once (separate processes,
    four workers on this machine's cores: each worker claims a core no other holds, or
    runs unpinned) both end with the file of a lone sweep, byte for byte.  The lone sweep
    runs first, with the same workers, so that the concurrent ones find its compiled chunk
    function in the compilation cache (compiling is most of the time here)."""
    import subprocess
    import sys

    argv = BASE + VARY + ["--n", "8", "--workers", "2"]  # 2 chunks of 4

    def start(out):
        return subprocess.Popen([sys.executable, "-m", "ddts_jax", *argv, "--out", str(out)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)

    ref = tmp_path / "ref.parquet"
    lone = start(ref)
    assert lone.wait(timeout=600) == 0, lone.communicate()[1]
    outs = [tmp_path / f"out{i}.parquet" for i in range(2)]
    procs = [start(out) for out in outs]
    try:
        errs = [p.communicate(timeout=600)[1] for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [p.returncode for p in procs] == [0, 0], errs
    for out in outs:
        assert out.read_bytes() == ref.read_bytes()


def test_ctrl_c_says_what_is_kept_and_how_to_resume(tmp_path):
    """SIGINT (Ctrl-C) to a running `ddts sweep`: exit 130 and one line saying how many
    chunks are kept and that the same command resumes."""
    import signal
    import subprocess
    import sys
    import time

    out = tmp_path / "out.parquet"
    parts = tmp_path / "out.parquet.parts"
    # long enough (240 chunks of 4 samples of 3 s) to be still running at a second Ctrl-C
    base = list(BASE)
    base[base.index("--t1") + 1] = "3"
    argv = base + VARY + ["--n", "960", "--out", str(out)]
    proc = subprocess.Popen([sys.executable, "-m", "ddts_jax", *argv],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 300
        while not (parts.exists() and any(parts.glob("chunk_*.parquet"))):
            assert proc.poll() is None, "the sweep ended before it could be interrupted"
            assert time.monotonic() < deadline, "no chunk written within 300 s"
            time.sleep(0.05)
        # A SIGINT that lands inside a garbage-collector callback is swallowed by Python
        # ("Exception ignored in ... _xla_gc_callback"); press Ctrl-C again, as a user would.
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                pass
        _, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    kept = len(list(parts.glob("chunk_*.parquet")))
    line = err.strip().splitlines()[-1]
    assert line == (f"ddts: sweep: interrupted; {kept} of 240 chunks are kept in {parts}; "
                    "rerun the same command to resume"), line

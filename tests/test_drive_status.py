"""`ddts drive` / `drive.iterate` read the status of every trial and enforce the limits
locally (issue 19, items 1 and 2, and the drive's outputs that misled): a facility whose
loop is unstable, a candidate that fails (both methods), a target that breaks the leg
velocity limit for 0.2 s only, the README's example as written, the column suggestion."""

import re
import shlex
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax
from ddts_jax import drive
from ddts_jax.cli import main
from ddts_jax.drive import _iterate
from ddts_jax.drive._grid import sample_command

README = Path(__file__).resolve().parents[1] / "README.md"


def _write_target(path, command, t1, dt=0.005):
    t = np.arange(0.0, t1 + 0.5 * dt, dt)
    poses = sample_command(command, t)
    lines = ["t,x_I,y_I,z_I,theta,psi,phi"]
    lines += [",".join(repr(float(x)) for x in (ti, *p)) for ti, p in zip(t, poses)]
    path.write_text("\n".join(lines) + "\n")


def test_unstable_facility_exits_1_with_the_reason(tmp_path, command, capsys):
    """K_g = 3 (position-loop gain 60x the reference): the plain command fails; exit 1, one
    line naming the status, the time and the leg, no inf or nan printed, no drive written
    (today: the last line reads 'best feasible drive: peak pose error inf -> inf')."""
    src = Path(ddts_jax.__file__).parent / "data" / "ddts_reference.toml"
    text = re.sub(r"(?m)^K_g\s*=\s*[0-9.eE+-]+", "K_g = 3.0", src.read_text())
    assert "K_g = 3.0" in text
    (tmp_path / "kg3.toml").write_text(text)
    _write_target(tmp_path / "target.csv", command, 0.5)
    (tmp_path / "d.csv").write_text("an earlier run's drive")  # removed, not left beside
    rc = main(["drive", "--target", str(tmp_path / "target.csv"), "--params",
               str(tmp_path / "kg3.toml"), "--out", str(tmp_path / "d.csv"),
               "--iterations", "2", "--settle", "0.2"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1
    last = err.strip().splitlines()[-1]
    assert "plain command fails" in last and "t = " in last and "leg " in last, last
    assert re.search(r"stroke limit exceeded|non-finite state|solver failure", last)
    assert not re.search(r"\b(inf|nan)\b", err, re.IGNORECASE), err
    assert not (tmp_path / "d.csv").exists() and not (tmp_path / "d.toml").exists()


def _failing_after(monkeypatch, calls_ok: int, t_fail: float = 0.3):
    """Make every `simulate` of `iterate` after the first `calls_ok` report a non-finite
    state at `t_fail` (NaN samples after it), as a diverging solve does."""
    real = _iterate.simulate
    count = {"n": 0}

    def fake(*args, **kwargs):
        sol = real(*args, **kwargs)
        count["n"] += 1
        if count["n"] <= calls_ok:
            return sol
        valid = sol.t < t_fail
        nan = lambda x: jnp.where(valid[:, None], x, jnp.nan)  # noqa: E731
        return eqx.tree_at(
            lambda s: (s.status, s.t_end, s.valid, s.pose, s.l_p, s.ldot_p, s.dp), sol,
            (jnp.asarray(int(ddts_jax.Status.NONFINITE), jnp.int32),
             jnp.asarray(t_fail), valid, nan(sol.pose), nan(sol.l_p), nan(sol.ldot_p),
             nan(sol.dp)))  # fmt: skip

    monkeypatch.setattr(_iterate, "simulate", fake)


@pytest.mark.parametrize("method", ["frf", pytest.param("gauss-newton", marks=pytest.mark.slow)])
def test_failed_candidate_is_rejected_and_named(monkeypatch, params, method):
    """A candidate whose solve fails is rejected (today frf accepts it with an infinite
    peak), named in the history with its status and time, and the message says the plain
    command (frf) or the last good iterate (gauss-newton) is returned and why."""
    target = drive.docking_target(0.5)
    ok_calls = 1 if method == "frf" else 2  # plain (+ the frf first iterate)
    _failing_after(monkeypatch, ok_calls)
    res = drive.iterate(params, target, method=method, iterations=ok_calls)
    rec = res.history[-1]
    assert rec["accepted"] is False
    assert rec["status"] == "non-finite state at t = 0.3 s"
    assert rec["failures"][0]["t"] == pytest.approx(0.3) and rec["peak_error"] is None
    assert res.best_iteration == ok_calls - 1
    assert "non-finite state at t = 0.3 s" in res.stopped and not res.ok
    msg = res.message()
    assert "best feasible" not in msg and "inf" not in msg and "nan" not in msg
    if method == "frf":
        assert "the plain command (no candidate was accepted)" in msg
    else:
        assert "drive returned: iteration 1" in msg
    assert np.isfinite(res.peak_after)


def _velocity_pulse(t1=1.2, dt=0.005):
    """An x_I excursion of 0.13 m and back in 0.6 s (a sin^2 bump: 0.68 m/s peak speed,
    about 7 m/s^2) whose legs exceed 0.5 m/s for about 0.2 s in all, on a slow 10 mm sway of
    y_I: no other limit is exceeded."""
    t = np.arange(0.0, t1 + 0.5 * dt, dt)
    p = np.zeros((t.size, 6))
    p[:, 0] = -2.69
    p[:, 1] = 0.005 * (1 - np.cos(2 * np.pi * t / 0.6))
    u = np.clip((t - 0.3) / 0.6, 0.0, 1.0)
    p[:, 0] += 0.13 * np.sin(np.pi * u) ** 2
    return ddts_jax.TableCommand.from_samples(t, p)


def test_velocity_pulse_is_limited_locally(params):
    """The target breaks the leg-velocity limit for about 0.2 s only: the drive respects
    every limit (followed exactly and simulated), the limited window is named, the drive
    outside that window is not scaled down (today the whole target is scaled), and the
    history's errors are against the same (original) target as the result's."""
    target = _velocity_pulse()
    tf = np.linspace(0.0, 1.2, 1201)
    viol, times = drive.kinematic_limits(params, target, tf, drive.DriveLimits(), "target")
    assert [v.limit for v in viol] == ["leg velocity"]
    assert 0.1 < times.size * (tf[1] - tf[0]) <= 0.3  # s over the limit, in all
    res = drive.iterate(params, target, iterations=1)
    assert drive.check_kinematics(params, res.drive, tf, drive.DriveLimits(), "drive") == []
    sol = ddts_jax.simulate(params, res.drive, 1.2, rate=1000.0, throw=False)
    assert int(sol.status) == 0
    assert drive.check_response(params, sol, drive.DriveLimits()) == []
    assert len(res.limited) == 1 and res.limited[0]["limit"] == "leg velocity"
    w = res.limited[0]
    assert times.min() - 0.25 <= w["t_start"] and w["t_stop"] <= times.max() + 0.25
    assert "leg velocity limit exceeded by the target" in res.message()
    assert not res.ok  # limited where the error counts: the verb's exit 1
    # outside the window the iteration aims at the target itself (not a scaled copy), and
    # the table's error there falls
    out = (tf < w["t_start"]) | (tf > w["t_stop"])
    assert np.max(np.abs(res.reference[out] - res.target[out])) < 1e-6  # the spline: 37 nm
    inside = ~out
    assert np.max(np.abs(res.reference[inside] - res.target[inside])) > 1e-3
    o = res.errors_outside
    assert o["after"]["peak_translation_m"] < o["before"]["peak_translation_m"]
    # one reference for the history and the result: the original target
    assert res.history[0]["peak_error"] == pytest.approx(res.peak_before, rel=1e-12)
    best = res.history[res.best_iteration]
    assert best["rms_error"] == pytest.approx(res.rms_after, rel=1e-12)


def test_missing_column_suggests_only_absent_names(tmp_path):
    """A target without phi is not told "did you mean 'psi'?" (psi is there)."""
    (tmp_path / "t.csv").write_text("t,x_I,y_I,z_I,theta,psi\n" + "0,0,0,0,0,0\n" * 4)
    with pytest.raises(ddts_jax.InputError) as err:
        ddts_jax.io.read_pose_table(tmp_path / "t.csv")
    assert "phi" in str(err.value) and "did you mean" not in str(err.value)
    (tmp_path / "u.csv").write_text("t,x_I,y_I,z_I,theta,psi,phii\n" + "0,0,0,0,0,0,0\n" * 4)
    with pytest.raises(ddts_jax.InputError, match="did you mean 'phii'"):
        ddts_jax.io.read_pose_table(tmp_path / "u.csv")


def _readme_drive_lines():
    text = README.read_text()
    section = text[text.index("## Drive iteration"):]
    block = re.search(r"```sh\n(.*?)```", section, re.S).group(1)
    return [line.split("#")[0].strip() for line in block.splitlines() if line.strip()]


@pytest.mark.slow
def test_readme_drive_example_runs_as_written(tmp_path, monkeypatch, capsys):
    """Every line of the README's drive example, run as written in an empty folder, exits 0;
    the replay reproduces the reported peak error."""
    lines = _readme_drive_lines()
    assert any(line.startswith("ddts drive") for line in lines)
    monkeypatch.chdir(tmp_path)
    for line in lines:
        words = shlex.split(line)
        assert words[0] == "ddts"
        assert main(words[1:]) == 0, (line, capsys.readouterr().err)
    assert (tmp_path / "drive.csv").is_file() and (tmp_path / "drive.png").is_file()

"""Drive iteration (`ddts_jax.drive`, `ddts drive`): the replay of a written drive through
`ddts simulate`, the limits message, the robustness figures, the FRF inverse against scipy's
`lsim` and the forward-mode derivatives against finite differences.

One horizon (1 s, 10 ms knots, 1 kHz) for the iterations, so the compiled solves are shared."""

import json

import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax
from ddts_jax import drive
from ddts_jax.cli import main
from ddts_jax.drive._grid import sample_command

T1, SETTLE = 1.0, 0.3


def _write_target(path, command, t1=T1, dt=0.005):
    t = np.arange(0.0, t1 + 0.5 * dt, dt)
    poses = sample_command(command, t)
    lines = ["t,x_I,y_I,z_I,theta,psi,phi"]
    lines += [",".join(repr(float(x)) for x in (ti, *p)) for ti, p in zip(t, poses)]
    path.write_text("\n".join(lines) + "\n")
    return ddts_jax.TableCommand.from_samples(t, poses)


@pytest.fixture(scope="module")
def sine_drive(tmp_path_factory, command):
    """`ddts drive` on 1 s of the default sine: (folder, exit status, report, target)."""
    d = tmp_path_factory.mktemp("drive")
    target = _write_target(d / "target.csv", command)
    rc = main(["drive", "--target", str(d / "target.csv"), "--out", str(d / "drive.csv"),
               "--report", str(d / "drive.json"), "--plot", str(d / "drive.png"),
               "--iterations", "3", "--settle", str(SETTLE)])  # fmt: skip
    return d, rc, json.loads((d / "drive.json").read_text()), target


def test_spline_map_is_table_command():
    t = np.linspace(0.0, 1.0, 21)
    v = np.random.default_rng(0).normal(size=(21, 6))
    a = drive.SplineMap.build(t).command(jnp.asarray(v))
    b = ddts_jax.TableCommand.from_samples(t, v)
    np.testing.assert_allclose(np.asarray(a.coeffs), np.asarray(b.coeffs), rtol=1e-12, atol=1e-9)


def test_frf_inverse_against_lsim(params, command):
    """The one-shot inverse d = K r of a smooth target makes the linear model (scipy lsim,
    an independent solver) reproduce it: the regularisation and taper leave < 0.5 %."""
    from scipy.signal import lsim

    lm = ddts_jax.linearize(params, command, 0.0)
    t = np.linspace(0.0, 2.0, 401)
    bump = np.where((t > 0.2) & (t < 1.8), np.sin(np.pi * (t - 0.2) / 1.6) ** 4, 0.0)
    r = bump[:, None] * np.array([2e-3, 1e-3, -1e-3, 1e-3, 5e-4, -1e-3])[None, :]
    f = drive.frequencies(t.size, t[1] - t[0])
    K = drive.frf_inverse(lm.transfer(f), f, t.size, tuple(range(6)))
    d = np.asarray(K(jnp.asarray(r)))
    _, y, _ = lsim(lm.to_scipy(), d, t)
    assert np.max(np.abs(y - r)) < 5e-3 * np.max(np.abs(r))
    _, y_plain, _ = lsim(lm.to_scipy(), r, t)  # the plain command is 10x worse or more
    assert np.max(np.abs(y_plain - r)) > 10 * np.max(np.abs(y - r))


def test_regularised_inverse_is_pinv():
    G = np.random.default_rng(1).normal(size=(3, 6, 6)) + 1j
    np.testing.assert_allclose(drive.regularised_inverse(G, 0.0), np.linalg.pinv(G), atol=1e-10)


def test_cli_drive_replays_to_the_reported_error(sine_drive):
    d, rc, rep, target = sine_drive
    assert rc == 0
    assert rep["improvement"] > 50  # 1 s of the sine, 3 iterations
    assert [it["iteration"] for it in rep["iterations"]] == [0, 1, 2, 3]
    assert (d / "drive.toml").is_file() and (d / "drive.png").stat().st_size > 0
    # the written command file, replayed by `ddts simulate`, gives the reported error
    assert main(["simulate", "--command", str(d / "drive.toml"), "--t1", str(T1),
                 "--out", str(d / "replay.csv")]) == 0  # fmt: skip
    cols, data = ddts_jax.io.read_results(d / "replay.csv")
    t = data[:, 0]
    pose = data[:, 1:7]
    err = sample_command(target, t) - pose
    peak = np.max(np.abs(err[t >= SETTLE]))
    assert peak == pytest.approx(rep["peak_error_after"], rel=1e-6)


def test_limits_message(tmp_path, params, command, capsys):
    """A 3 Hz, 5 cm heave needs 0.82 m/s of leg 3: exit 1, one line naming the limit, the
    leg and the time; the best feasible drive is written and respects the limits."""
    import equinox as eqx

    fast = eqx.tree_at(lambda c: (c.delta, c.omega_c), command,
                       (jnp.array([0.05, 0, 0, 0, 0, 0.0]), jnp.asarray(2 * np.pi * 3.0)))
    _write_target(tmp_path / "fast.csv", fast)
    rc = main(["drive", "--target", str(tmp_path / "fast.csv"), "--out",
               str(tmp_path / "d.csv"), "--iterations", "1", "--settle", str(SETTLE)])  # fmt: skip
    assert rc == 1
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "leg velocity limit" in err and "leg 3" in err and "t = " in err
    cmd = ddts_jax.load_command(tmp_path / "d.toml")
    t = np.linspace(0.0, T1, 1001)
    assert drive.check_kinematics(params, cmd, t, drive.DriveLimits(), "drive") == []


def test_bad_input_writes_nothing(tmp_path, capsys):
    (tmp_path / "bad.csv").write_text("t,x_I\n0,1\n")
    assert main(["drive", "--target", str(tmp_path / "bad.csv"), "--out",
                 str(tmp_path / "d.csv")]) == 2  # fmt: skip
    assert "bad.csv" in capsys.readouterr().err
    assert main(["drive", "--target", str(tmp_path / "bad.csv"), "--axes", "x_I,q",
                 "--out", str(tmp_path / "d.csv")]) == 2  # fmt: skip
    assert "--axes" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == [tmp_path / "bad.csv"]
    with pytest.raises(ddts_jax.InputError, match="knot_spacing"):
        drive.iterate(ddts_jax.load_params(), ddts_jax.load_command(), 1.0, knot_spacing=2.0)


@pytest.mark.slow
def test_robustness(sine_drive, params):
    """The nominal drive on the 8 corners of beta_e, K_c, F_f +-5 % keeps at least a 5x
    improvement; the robust iteration over those corners does better on them."""
    d, _, rep, target = sine_drive
    nominal = ddts_jax.load_command(d / "drive.toml")
    rob = drive.robustness(params, target, nominal, T1, settle=SETTLE)
    assert len(rob["improvement"]) == 8
    assert rob["nominal"]["improvement"] == pytest.approx(rep["improvement"], rel=1e-6)
    assert rob["min_improvement"] > 5
    res = drive.iterate(params, target, T1, settle=SETTLE, iterations=3, robust=True)
    assert res.robust["worst_after"] < max(rob["peak_error_drive"])


@pytest.mark.slow
def test_forward_mode_derivative_against_finite_differences(params):
    """The batched JVP of the knot-grid response (what Gauss-Newton uses) against central
    differences (step 1e-4 m of a smooth bump; solver at rtol 1e-10).  The JVP of the
    adaptive solve also differentiates the step-size controller, whose derivative
    amplifies rounding into a few irregular elements (ample for a Gauss-Newton Jacobian;
    with fixed steps the JVP does not depend on the rounding of the field's derivative
    formulas).  So: 95 % of the elements within 1e-3 of the peak (a wrong derivative
    fails this), and every element within 1e-2."""
    from ddts_jax.drive._gn import response_and_jacobian

    target = drive.docking_target(0.5)
    tk = drive.knot_grid(0.5, 0.01)
    v = sample_command(target, tk)
    spline = drive.SplineMap.build(tk)
    bump = np.sin(np.pi * tk / 0.5) ** 2
    D = np.zeros((2, tk.size, 6))
    D[0, :, 0], D[1, :, 3] = 1e-4 * bump, 1e-4 * bump
    rate = (tk.size - 1) / 0.5
    y, dy = response_and_jacobian(params, spline, target.external, v, D, 0.5, rate, 1e-10,
                                  100_000)  # fmt: skip
    for k in range(2):
        yp, _ = response_and_jacobian(params, spline, target.external, v + D[k], D, 0.5, rate,
                                      1e-10, 100_000)  # fmt: skip
        ym, _ = response_and_jacobian(params, spline, target.external, v - D[k], D, 0.5, rate,
                                      1e-10, 100_000)  # fmt: skip
        fd = (yp - ym) / 2
        err = np.abs(dy[k] - fd) / np.max(np.abs(fd))
        assert np.quantile(err, 0.95) < 1e-3, np.quantile(err, 0.95)
        np.testing.assert_allclose(dy[k], fd, rtol=0, atol=1e-2 * np.max(np.abs(fd)))


@pytest.mark.slow
def test_gauss_newton_improves_on_the_frf_iterate(params):
    target = drive.docking_target(T1)
    res = drive.iterate(params, target, method="gauss-newton", iterations=2)
    h = res.history
    assert [r["method"] for r in h] == ["plain", "frf", "gauss-newton"]
    assert h[2]["accepted"] and h[2]["rms_error"] < h[1]["rms_error"]
    assert res.improvement > 30

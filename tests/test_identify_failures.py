"""`ddts identify` reports a failed fit (issue 19 item 3): a start whose simulation fails is
exit 1 with one line naming the log, the status and the time, and nothing written; a trial
step into a failing region is rejected by Levenberg-Marquardt and counted in the report; a
fit that did not converge is exit 1 unless --accept-unconverged.  Also: an unknown channel
name gets a suggestion, and the fit plot keeps positions and angles apart with their units.

One short log (1 s at 200 Hz of the reference facility under a tabulated command).
"""

import json

import numpy as np
import pytest

import ddts_jax as ddts
from ddts_jax.cli import main
from ddts_jax.identify import FitError, identify, load_log
from ddts_jax.io import save_results

T1, RATE = 1.0, 200.0
KEYS = ("hydraulics.beta_e", "friction.F_f")  # one problem shape: one compile for the module


@pytest.fixture(scope="module")
def log_file(params, command, tmp_path_factory):
    t = np.arange(int(T1 * RATE) + 1) / RATE
    table = ddts.TableCommand.from_samples(t, np.stack([np.asarray(command.pose(x)) for x in t]))
    sol = ddts.simulate(params, table, T1, rate=RATE)
    path = tmp_path_factory.mktemp("failures") / "ref_log.csv"
    save_results(sol, path)
    return path


def test_unstable_start_is_exit_1_with_the_reason(params, log_file, tmp_path, capsys):
    """The issue's example: beta_e and F_f fitted from a facility file with K_g = 3 (not
    fitted: no step can make the loop stable).  Before: 'not converged', F_f = 6e-212 with
    an interval of [1e-304, 1e304], exit 0 and fit.toml written."""
    init = tmp_path / "unstable.toml"
    ddts.save_params(ddts.set_value(params, "servo.K_g", 3.0), init)
    out, report = tmp_path / "fit.toml", tmp_path / "report.json"
    rc = main(["identify", "--log", str(log_file), "--params", str(init),
               "--fit", ",".join(KEYS), "--channels", "l_p,dp",
               "--max-iter", "5", "--out", str(out), "--report", str(report)])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1, err
    reason = [line for line in err.splitlines() if "simulation failed" in line]
    assert len(reason) == 1, err
    line = reason[0]
    assert str(log_file) in line and "at the initial parameters" in line and "no fit" in line
    assert any(s.message in line for s in ddts.Status if s != ddts.Status.OK), line
    assert " at t = " in line and " s" in line
    assert not out.exists() and not report.exists()


def test_library_raises_fit_error_naming_log_status_time(params, log_file):
    log = load_log(log_file)
    start = ddts.set_value(params, "servo.K_g", 3.0)
    with pytest.raises(FitError) as info:
        identify([log], start, KEYS, channels=("l_p", "dp"), max_iter=3)
    err = info.value
    assert err.log == str(log_file) and err.status != ddts.Status.OK
    assert 0.0 < err.t < T1


def test_unconverged_fit_is_exit_1_unless_accepted(params, log_file, tmp_path, capsys):
    """One iteration from 20 % off cannot converge: exit 1, the summary says NOT converged,
    the report is written (converged: false) and the fitted file is not; with
    --accept-unconverged exit 0 and the file written.  Before: exit 0 and fit.toml."""
    init = tmp_path / "init.toml"
    start = ddts.set_value(params, "hydraulics.beta_e", 1.2 * float(params.hydraulics.beta_e))
    ddts.save_params(start, init)
    out, report = tmp_path / "fit.toml", tmp_path / "report.json"
    argv = ["identify", "--log", str(log_file), "--params", str(init), "--fit", ",".join(KEYS),
            "--channels", "l_p,dp", "--max-iter", "1", "--out", str(out),
            "--report", str(report)]  # fmt: skip
    rc = main(argv)
    captured = capsys.readouterr()
    assert rc == 1, captured.err
    assert "NOT converged after 1 iterations" in captured.out
    last = captured.err.strip().splitlines()[-1]
    assert last.startswith("ddts: no usable fit: not converged after 1 iterations")
    assert "--accept-unconverged" in last and str(out) in last
    assert not out.exists() and json.loads(report.read_text())["converged"] is False
    assert main(argv + ["--accept-unconverged"]) == 0
    assert out.exists()


def test_unknown_channel_suggests_the_close_name(log_file, capsys):
    rc = main(["identify", "--log", str(log_file), "--fit", "hydraulics.beta_e",
               "--channels", "lp"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 2
    assert "lp" in err and "did you mean 'l_p'?" in err, err
    assert len(err.strip().splitlines()[-1]) > 0 and "Traceback" not in err


def test_fit_plot_keeps_positions_and_angles_apart(params, log_file, tmp_path):
    """Pose channels: positions in a row labelled [m] (residual [mm]), angles in their own
    row labelled [mrad] (before: one row, labelled [m] / [mm] for the angles too)."""
    from types import SimpleNamespace

    from ddts_jax.identify._loss import build_problem, initial_values, to_theta
    from ddts_jax.identify._plot import plot_fit
    from ddts_jax.plots import figure_bytes

    problem, _ = build_problem([load_log(log_file)], params, ("hydraulics.beta_e",),
                               channels=("pose",))  # fmt: skip
    theta = np.asarray(to_theta(problem, initial_values(problem)))
    result = SimpleNamespace(theta0=theta, theta=theta, loss_history=[1.0, 0.5])
    fig = plot_fit(problem, result, title="pose")
    by_title = {ax.get_title(): ax for ax in fig.axes if ax.get_title()}
    assert list(by_title) == ["x_I", "y_I", "z_I", "theta", "psi", "phi"]
    ylabels = [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel()]
    assert ylabels[:4] == ["pose position [m]", "residual [mm]", "pose angle [mrad]",
                           "residual [mrad]"]  # fmt: skip
    # the angle panels sit in a row of their own (below the positions), first column
    pos, ang = by_title["x_I"].get_subplotspec(), by_title["theta"].get_subplotspec()
    assert ang.rowspan.start > pos.rowspan.start and ang.colspan.start == 0
    # an angle panel shows milliradians: the table's angles are mrad-sized, not 1e-3 rad
    data = by_title["theta"].lines[0].get_ydata()
    truth = np.asarray(load_log(log_file).channels["theta"])
    np.testing.assert_allclose(data, 1e3 * truth[np.isfinite(truth)], rtol=1e-12)
    (tmp_path / "pose_fit.png").write_bytes(figure_bytes(fig, ".png"))


def _unexported(monkeypatch, _lm):
    """The fit's solve programs traced here, with the fakes (never an export on disk that a
    cache turned on by an earlier test in this process could serve)."""
    import equinox as eqx

    monkeypatch.setattr(_lm, "_trial_residuals", eqx.filter_jit(_lm._trial_residuals_fn))
    monkeypatch.setattr(_lm, "_trial_jacobians", eqx.filter_jit(_lm._trial_jacobians_fn))


def _drop_jacobian(out):
    r, _, status, t_end = out
    return r, status, t_end


def test_trial_step_into_a_failing_region_is_rejected(monkeypatch):
    """Levenberg-Marquardt (optimistix, the fit's own step) on a residual whose 'simulation'
    fails for theta > 1.5 (status STROKE at t = 0.25 s): r = exp(theta) - e from theta = -2,
    where the Gauss-Newton steps grow (e^(1 - theta) - 1) and land in the failing region.  Before,
    the failed trial was a finite residual the trust region judged by its size; now it is
    rejected because it failed, the fit goes on from the last accepted point, converges to
    theta = 1, and the report counts the rejections and names their cause."""
    import equinox as eqx
    import jax.numpy as jnp

    from ddts_jax.identify import _lm
    from ddts_jax.identify._failures import rejection_text

    class FakeLog(eqx.Module):
        weight: jnp.ndarray

    class FakeProblem(eqx.Module):
        logs: tuple

    def fake(theta, problem):
        x = theta[0]
        bad = x > 1.5
        r = jnp.where(bad, jnp.full(4, 1e3), jnp.full(4, jnp.exp(x) - jnp.e))
        J = jnp.where(bad, 0.0, jnp.exp(x)) * jnp.ones((4, 1))
        status = jnp.where(bad, ddts.Status.STROKE, ddts.Status.OK).astype(jnp.int32)[None]
        return r, J, status, jnp.where(bad, 0.25, 1.0)[None]

    monkeypatch.setattr(_lm, "residuals_jacobian_status", fake)
    monkeypatch.setattr(_lm, "residuals_status", lambda th, pb: _drop_jacobian(fake(th, pb)))
    _unexported(monkeypatch, _lm)
    problem = FakeProblem(logs=(FakeLog(weight=jnp.ones((4, 1))),))
    theta, _, r, _, iterations, converged, history, extra = _lm._run_lm(
        problem, jnp.array([[-2.0]]), 4, 50, 1e-8, 1e-10, None, ["fake.csv"])  # fmt: skip
    assert converged and abs(theta[0] - 1.0) < 1e-6, (theta, history)
    rejected = extra["rejected_steps"]
    assert rejected["failed_simulation"] >= 1 and rejected["total"] >= rejected["failed_simulation"]
    first = rejected["failures"][0]
    assert first["iteration"] >= 2  # (the first iteration evaluates the start)
    assert first == {"iteration": first["iteration"], "log": "fake.csv",
                     "status": "stroke limit exceeded", "t": 0.25}  # fmt: skip
    # the loss never went up: every accepted point is one whose simulation succeeded
    assert all(b <= a for a, b in zip(history, history[1:]))
    # a rejected trial costs a residual only: one Jacobian per accepted iteration
    assert extra["jacobian_evaluations"] == iterations - rejected["total"]
    text = rejection_text(rejected)
    assert text.startswith(f"{rejected['total']} trial step(s) rejected: ")
    assert (f"because the simulation failed (first: iteration {first['iteration']}, "
            "fake.csv: stroke limit exceeded at t = 0.25 s)") in text


def test_failed_fixed_step_jacobian_falls_back_to_the_accurate_one(monkeypatch):
    """Levenberg-Marquardt with the fixed-step Jacobian (here a fake: 10 % off, and NaN, as
    where a fixed-step solve failed, for theta > -0.5): the iteration where it fails is done
    again with the accurate Jacobian, which serves the rest of the fit; the fit converges
    to the root of r = exp(theta) - e and records the iteration."""
    import equinox as eqx
    import jax.numpy as jnp

    from ddts_jax.identify import _lm

    class FakeLog(eqx.Module):
        weight: jnp.ndarray

    class FakeProblem(eqx.Module):
        logs: tuple

    def accurate(theta, problem):
        x = theta[0]
        ok = jnp.asarray(ddts.Status.OK, jnp.int32)[None]
        return jnp.full(4, jnp.exp(x) - jnp.e), jnp.exp(x) * jnp.ones((4, 1)), ok, x[None]

    class FakeFixed(eqx.Module):
        dt: float = eqx.field(static=True)

        def __call__(self, theta, problem):
            r, J, status, t_end = accurate(theta, problem)
            return r, jnp.where(theta[0] > -0.5, jnp.nan, 1.1 * J), status, t_end

        def jacobian(self, theta, problem):
            return self(theta, problem)[1]

    monkeypatch.setattr(_lm, "residuals_jacobian_status", accurate)
    monkeypatch.setattr(_lm, "residuals_status",
                        lambda th, pb: _drop_jacobian(accurate(th, pb)))  # fmt: skip
    monkeypatch.setattr(_lm, "FixedStepEvaluate", FakeFixed)
    _unexported(monkeypatch, _lm)
    problem = FakeProblem(logs=(FakeLog(weight=jnp.ones((4, 1))),))
    theta, _, r, _, iterations, converged, history, extra = _lm._run_lm(
        problem, jnp.array([[-2.0]]), 4, 50, 1e-8, 1e-10, None, ["fake.csv"],
        jacobian_method="fixed-step")  # fmt: skip
    assert converged and abs(theta[0] - 1.0) < 1e-6, (theta, history)
    assert extra["jacobian_method"] == "fixed-step"
    assert len(extra["jacobian_fallback"]) == 1 and 2 <= extra["jacobian_fallback"][0]
    assert all(b <= a for a, b in zip(history, history[1:]))


def test_unknown_jacobian_method_is_an_input_error():
    with pytest.raises(ddts.InputError, match="jacobian_method"):
        identify([], ddts.load_params(), ("hydraulics.beta_e",), jacobian_method="exact")


def test_rms_summary_keeps_positions_and_angles_apart():
    """The RMS residual per group: the pose as pose_position (m) and pose_angle (rad),
    never one figure of metres and radians (before: one 'pose' entry, unit 'm or rad')."""
    from types import SimpleNamespace

    from ddts_jax.identify._report import GROUP_UNITS, rms_by_group

    cols = ("x_I", "y_I", "z_I", "theta", "psi", "phi")
    n = 4
    log = SimpleNamespace(weight=np.full((n, 6), 2.0), columns=cols)  # sigma = 0.5
    # normalised residuals: 2e-3 on positions (1e-3 m), 2e-6 on angles (1e-6 rad)
    r = np.concatenate([np.full(n, 2e-3)] * 3 + [np.full(n, 2e-6)] * 3)
    rms = rms_by_group(SimpleNamespace(logs=(log,)), r)
    assert set(rms) == {"pose_position", "pose_angle"}
    assert rms["pose_position"] == pytest.approx(1e-3) and rms["pose_angle"] == pytest.approx(1e-6)
    assert GROUP_UNITS["pose_position"] == "m" and GROUP_UNITS["pose_angle"] == "rad"


def test_stall_verdicts():
    """A stalled Levenberg-Marquardt start: converged within a standard error ("stall"), or
    where the Gauss-Newton step promises no more than the rejected trials' losses vary by
    (the adaptive solve's resolution, "floor": the six-key fit of a noise-free 10 s log
    promised 0.786 against trial losses 2055 above the current 5673, and was called
    "stuck" before), else not converged ("stuck")."""
    from ddts_jax.identify._lm import STALL_TOL_SE, stall_verdict

    assert stall_verdict(0.5 * STALL_TOL_SE**2, 10.0, 0.0) == "stall"
    assert stall_verdict(8.3, 0.786, 2055.0) == "floor"
    assert stall_verdict(8.3, 0.786, 0.5) == "stuck"
    assert stall_verdict(1e6, 1e5, 2e3) == "stuck"  # far from the optimum: a real promise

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
               "--fit", "hydraulics.beta_e,friction.F_f", "--channels", "l_p,dp",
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
        identify([log], start, ("hydraulics.beta_e",), channels=("l_p", "dp"), max_iter=3)
    err = info.value
    assert err.log == str(log_file) and err.status != ddts.Status.OK
    assert 0.0 < err.t < T1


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

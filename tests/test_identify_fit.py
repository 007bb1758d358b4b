"""Identification on one short synthetic log: noise-free recovery (LM), the Jacobian through
the solve against finite differences, Adam, and the `ddts identify` command end to end.

One problem shape throughout (0.5 s at 200 Hz, channels l_p and dp, three keys), so the
Levenberg-Marquardt step compiles once for the module and the command reuses it.
"""

import json
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax as ddts
from ddts_jax.cli import main
from ddts_jax.identify import identify, load_log
from ddts_jax.identify._fit import _rj
from ddts_jax.identify._fixed_jacobian import fixed_step_jacobian
from ddts_jax.identify._loss import _residuals_of, build_problem
from ddts_jax.identify._plot import _predict
from ddts_jax.io import save_results

T1, RATE = 0.5, 200.0
KEYS = ("hydraulics.beta_e", "friction.B_p", "servo.K_g")
FACTORS = (1.2, 0.8, 1.1)  # initial guess / truth
CHANNELS = ("l_p", "dp")


def table_command(command, t1=T1, rate=RATE):
    """The command as a table sampled on the log grid (what a replayed log gives back)."""
    t = np.arange(int(round(t1 * rate)) + 1) / rate
    return ddts.TableCommand.from_samples(t, np.stack([np.asarray(command.pose(ti)) for ti in t]))


def perturbed(params, keys=KEYS, factors=FACTORS):
    for k, f in zip(keys, factors):
        params = ddts.set_value(params, k, float(ddts.get_value(params, k)) * f)
    return params


def truth_values(params, keys=KEYS):
    return np.array([float(ddts.get_value(params, k)) for k in keys])


@pytest.fixture(scope="module")
def log_file(params, command, tmp_path_factory):
    sol = ddts.simulate(params, table_command(command), T1, rate=RATE)
    path = tmp_path_factory.mktemp("identify") / "log.csv"
    save_results(sol, path)
    return path


@pytest.fixture(scope="module")
def fit(params, log_file):
    log = load_log(log_file)
    history = []
    result = identify([log], perturbed(params), KEYS, channels=CHANNELS, max_iter=30,
                      progress=lambda i, loss, text: history.append((i, loss)))
    return log, result, history


def test_noise_free_recovery(params, fit):
    _, result, history = fit
    truth = truth_values(params)
    np.testing.assert_allclose(result.initial, truth * np.array(FACTORS), rtol=1e-12)
    np.testing.assert_allclose(result.estimate, truth, rtol=1e-6)
    assert result.converged
    assert len(history) == result.iterations == len(result.loss_history)
    assert history[-1][1] < 1e-6 * history[0][1]
    # the residual at the truth is (numerically) zero
    assert result.rms_after["l_p"] < 1e-10 and result.rms_after["dp"] < 1e-3
    assert result.rms_before["dp"] > 1e3
    # the fitted parameter set is complete: the fitted keys changed, the others not
    for k, v in zip(KEYS, result.estimate):
        assert float(ddts.get_value(result.params, k)) == pytest.approx(v, rel=1e-15)
    assert float(result.params.hydraulics.K_c) == float(params.hydraulics.K_c)
    rep = result.report()
    assert set(rep["parameters"][KEYS[0]]) == {"initial", "estimate", "std_error",
                                               "ci95_low", "ci95_high"}


@pytest.fixture(scope="module")
def tight_problem(params, log_file):
    """The problem at solver rtol 1e-10: adaptive step sizes are held fixed by the derivative
    (diffrax), so AD and FD differ by the step-size sensitivity, O(rtol); at 1e-10 that is
    1e-5 .. 1e-4 of a column, far below what a wrong Jacobian would give."""
    problem, _ = build_problem([load_log(log_file)], params, KEYS, channels=CHANNELS,
                               rtol=1e-10)
    return problem


def test_jacobian_through_solve_matches_finite_differences(params, tight_problem):
    """`residuals_and_jacobian` (one forward-mode pass through diffrax, the Jacobian of
    Levenberg-Marquardt's custom JVP and Adam's gradient) against central differences of
    the plain residual, step 1e-3 in log space, at the truth."""
    problem = tight_problem
    theta = jnp.log(jnp.asarray(truth_values(params)))
    r, J = _rj(theta, problem)
    J = np.asarray(J)

    def res(th):
        return np.asarray(_residuals_of(problem, _predict(problem, jnp.asarray(th))))

    np.testing.assert_allclose(res(theta), np.asarray(r), atol=1e-4)  # batched vs plain solve
    # the fast Jacobian of Levenberg-Marquardt (forward mode through the fixed-step loop at
    # 5 ms): within 5 % of each column (the fixed step's error in the sensitivities; the
    # beta_e column, the fastest hydraulic mode, is the worst: 3.5 % here)
    J_fixed = np.asarray(eqx.filter_jit(fixed_step_jacobian)(theta, problem))
    h = 1e-3
    for j, e in enumerate(np.eye(len(KEYS))):
        fd = (res(theta + h * e) - res(theta - h * e)) / (2 * h)
        err = np.linalg.norm(J[:, j] - fd) / np.linalg.norm(fd)
        assert err < 1e-3, (KEYS[j], err)
        err_fixed = np.linalg.norm(J_fixed[:, j] - fd) / np.linalg.norm(fd)
        assert err_fixed < 5e-2, (KEYS[j], err_fixed)
    # the gradient of the loss 0.5 |r|^2 that Adam uses: J^T r, here at a point off the truth
    theta1 = theta + jnp.array([0.05, -0.05, 0.02])
    r1, J1 = _rj(theta1, problem)
    g = np.asarray(J1).T @ np.asarray(r1)
    loss = lambda th: 0.5 * np.sum(res(th) ** 2)  # noqa: E731
    g_fd = [(loss(theta1 + h * e) - loss(theta1 - h * e)) / (2 * h) for e in np.eye(len(KEYS))]
    np.testing.assert_allclose(g, g_fd, rtol=0, atol=2e-3 * np.linalg.norm(g_fd))


@pytest.fixture(scope="module")
def noisy_log(params, command, tmp_path_factory):
    """The log of `log_file` with white noise of 1e-5 m on l_p and 5e3 Pa on dp (the same
    shapes: the compiled Levenberg-Marquardt step is reused)."""
    sol = ddts.simulate(params, table_command(command), T1, rate=RATE)
    rng = np.random.default_rng(3)
    sol = eqx.tree_at(lambda s: (s.l_p, s.dp), sol,
                      (sol.l_p + 1e-5 * rng.standard_normal(sol.l_p.shape),
                       sol.dp + 5e3 * rng.standard_normal(sol.dp.shape)))  # fmt: skip
    path = tmp_path_factory.mktemp("identify_noisy") / "log.csv"
    save_results(sol, path)
    return load_log(path)


def test_fixed_step_jacobian_fit_matches_the_adaptive_one(params, noisy_log):
    """Levenberg-Marquardt with the fast Jacobian (`jacobian_method="fixed-step"`) against
    the accurate one (the default: forward mode through the adaptive solve) on a noisy log:
    the fitted values within 0.1 %, the standard errors within 5 % (issue 20's
    constraint)."""
    kw = dict(channels=CHANNELS, max_iter=30, sigma={"l_p": 1e-5, "dp": 5e3})
    fast = identify([noisy_log], perturbed(params), KEYS, jacobian_method="fixed-step",
                    **kw)  # fmt: skip
    accurate = identify([noisy_log], perturbed(params), KEYS, **kw)
    assert fast.converged and accurate.converged
    assert (fast.jacobian_method, fast.jacobian_fallback) == ("fixed-step", [])
    assert accurate.jacobian_method == "adaptive"
    np.testing.assert_allclose(fast.estimate, accurate.estimate, rtol=1e-3)
    np.testing.assert_allclose(fast.std_error, accurate.std_error, rtol=5e-2)
    # the noise is real: the estimates are off the truth by about their standard errors
    assert np.all(np.abs(accurate.estimate - truth_values(params)) < 5 * accurate.std_error)
    assert np.all(accurate.std_error > 1e-6 * accurate.estimate)


def test_adam_decreases_the_loss(params, log_file):
    """Adam (optax, cosine schedule, forward-mode gradients J^T r) from 5 % off: the loss
    falls by an order of magnitude in a few iterations and the parameters move towards the
    truth."""
    log = load_log(log_file)
    start = perturbed(params, factors=(1.05, 0.95, 1.05))
    result = identify([log], start, KEYS, channels=CHANNELS, optimizer="adam", max_iter=5,
                      learning_rate=0.02)
    truth = truth_values(params)
    assert result.loss_history[-1] < 0.1 * result.loss_history[0]
    err0 = np.linalg.norm(result.initial / truth - 1)
    err1 = np.linalg.norm(result.estimate / truth - 1)
    assert err1 < err0


def test_cli_identify_end_to_end(params, log_file, tmp_path, capsys):
    init = tmp_path / "init.toml"
    ddts.save_params(perturbed(params), init)
    out, report, plot = tmp_path / "fitted.toml", tmp_path / "report.json", tmp_path / "fit.png"
    rc = main(["identify", "--log", str(log_file), "--params", str(init), "--fit", ",".join(KEYS),
               "--channels", ",".join(CHANNELS), "--max-iter", "30", "--out", str(out),
               "--report", str(report), "--plot", str(plot)])  # fmt: skip
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "iteration 1: loss" in captured.err  # a progress line per iteration
    fitted = ddts.load_params(out)  # loadable by `ddts simulate`
    np.testing.assert_allclose(truth_values(fitted), truth_values(params), rtol=1e-6)
    rep = json.loads(report.read_text())
    for k in KEYS:
        entry = rep["parameters"][k]
        assert entry["ci95_low"] <= entry["estimate"] <= entry["ci95_high"]
        assert entry["initial"] != pytest.approx(entry["estimate"])
    assert rep["converged"] is True and rep["iterations"] >= 1 and rep["wall_s"] > 0
    assert set(rep["rms_residual"]) == {"l_p", "dp"}
    assert len(rep["correlation"]["matrix"]) == len(KEYS)
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_multi_start_recovers_the_truth(params, log_file):
    """Three initial guesses solved together under vmap (the first the given one, the others
    spread around it in log space): the best start reaches the truth, and the progress
    line counts the converged starts."""
    log = load_log(log_file)
    lines = []
    result = identify([log], perturbed(params), KEYS, channels=CHANNELS, max_iter=30, starts=3,
                      progress=lambda i, loss, text: lines.append(text))
    np.testing.assert_allclose(result.estimate, truth_values(params), rtol=1e-6)
    assert result.converged
    assert any("/3 starts converged" in text for text in lines)


def test_progress_lines_show_values_by_key_with_units(params, log_file):
    """Progress text: the parameter values by key in their units, not the log-space theta."""
    log = load_log(log_file)
    texts = []
    identify([log], perturbed(params), KEYS, channels=CHANNELS, max_iter=1,
             progress=lambda i, loss, text: texts.append(text))  # fmt: skip
    assert "theta" not in texts[0]
    start = truth_values(perturbed(params))
    assert texts[0].startswith("hydraulics.beta_e = ") and " Pa, friction.B_p = " in texts[0]
    assert texts[0].endswith(" m^3/(s V)") and " N s/m, servo.K_g = " in texts[0]
    # one iteration from the start moves the values: they are the current ones, not theta
    first = float(texts[0].split(" = ")[1].split()[0])
    assert first > 0 and abs(first / start[0] - 1) < 0.5


def test_format_report_digits_from_the_standard_error(fit):
    from ddts_jax.identify._report import format_report

    _, result, _ = fit
    text = format_report(result)
    lines = text.splitlines()
    assert lines[0].startswith("ddts identify: converged after")
    beta = next(line for line in lines if line.strip().startswith("hydraulics.beta_e"))
    # the interval's two ends differ in the printed digits, and carry the unit
    lo_hi = beta.split("(95 %: ")[1].split(" Pa)")[0]
    lo, hi = lo_hi.split(" .. ")
    assert lo != hi and float(lo) < float(hi) and "+-" in beta and "; initial " in beta
    assert "friction.B_p" in text and "N s/m" in text and "m^3/(s V)" in text
    assert "rms residual per channel group" in text and " m -> " in text and " Pa -> " in text


def test_format_report_on_a_synthetic_result():
    """The example of the issue: 7.7e8 +- 1.2e5 printed as 7.7e+08 .. 7.7e+08 before."""
    from ddts_jax.identify._fit import IdentifyResult
    from ddts_jax.identify._report import format_report

    z = np.zeros(1)
    r = IdentifyResult(
        keys=("hydraulics.beta_e",), initial=np.array([7.0e8]), estimate=np.array([7.70123e8]),
        std_error=np.array([1.234e5]), ci95_low=np.array([7.69881e8]),
        ci95_high=np.array([7.70365e8]), correlation=np.eye(1), covariance=np.eye(1),
        condition_number=1.0, s2=1.02, rms_before={"dp": 2.0e4}, rms_after={"dp": 5.1e3},
        iterations=4, converged=True, loss_history=[1.0], wall_s=1.0, warnings=["w1"],
        params=None, theta=z, theta0=z, jacobian=z, residual=z, optimizer="lm", info={},
    )  # fmt: skip
    text = format_report(r)
    assert ("  hydraulics.beta_e = 7.7012e+08 +- 1.2e+05 Pa (95 %: 7.6988e+08 .. 7.7036e+08 "
            "Pa); initial 7.000e+08 Pa (+10 %)") in text.splitlines()
    assert "  dp 2.000e+04 Pa -> 5100 Pa" in text.splitlines()
    assert text.splitlines()[-1] == "warning: w1"


def test_fitted_toml_keeps_the_input_file(params, fit, tmp_path):
    """--out: the input file with only the fitted values replaced (tomlkit): comments,
    order and the unfitted numbers byte for byte; loadable; values exact."""
    from ddts_jax.identify._report import fitted_values, write_fitted_toml

    _, result, _ = fit
    src = tmp_path / "init.toml"
    src.write_text((Path(ddts.__path__[0]) / "data" / "ddts_reference.toml").read_text())
    out = tmp_path / "fitted.toml"
    write_fitted_toml(src, out, fitted_values(result))
    before, after = src.read_text().splitlines(), out.read_text().splitlines()
    assert len(before) == len(after)
    changed = [(a, b) for a, b in zip(before, after) if a != b]
    assert len(changed) == len(KEYS)
    assert sorted(a.split("=")[0].strip() for a, _ in changed) == sorted(
        k.split(".")[1] for k in KEYS)  # fmt: skip
    for a, b in changed:  # the key, its alignment and its comment unchanged
        assert a.split("=")[0] == b.split("=")[0] and a.split("#")[1] == b.split("#")[1]
    fitted = ddts.load_params(out)
    np.testing.assert_array_equal(truth_values(fitted), result.estimate)
    write_fitted_toml(None, tmp_path / "from_embedded.toml", {"friction.B_p": 2100.5})
    assert "B_p  = 2100.5     # viscous damping" in (tmp_path / "from_embedded.toml").read_text()


def test_fit_plot_shows_every_channel_with_residuals(params, fit, log_file, tmp_path):
    from ddts_jax.identify._plot import plot_fit
    from ddts_jax.plots import figure_bytes

    log, result, _ = fit
    problem, _ = build_problem([log], perturbed(params), KEYS, channels=CHANNELS)
    fig = plot_fit(problem, result, title="fit")
    titles = [ax.get_title() for ax in fig.axes if ax.get_title()]
    assert titles == [f"l_p_{i}" for i in range(1, 7)] + [f"dp_{i}" for i in range(1, 7)]
    ylabels = [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel()]
    assert ylabels[:4] == ["l_p [m]", "residual [mm]", "dp [MPa]", "residual [kPa]"]
    assert len(fig.axes) == 2 * 12 + 1 and all(ax.get_legend() is None for ax in fig.axes)
    (tmp_path / "fit.png").write_bytes(figure_bytes(fig, ".png"))

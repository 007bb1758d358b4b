"""Joint fit of two noisy logs with dropouts (each log its own command): the truth lies in
the reported 95 % intervals, the standard errors match the Cramer-Rao bound, and the fit
is as good as the noise allows."""

import numpy as np
import pytest

import equinox as eqx
import ddts_jax as ddts
from ddts_jax.identify import identify, load_log
from ddts_jax.io import save_results

T1, RATE = 0.5, 200.0
KEYS = ("hydraulics.beta_e", "friction.B_p", "servo.K_g")
NOISE = {"l_p": 1e-5, "dp": 5e3}


def noisy_log(params, command, path, seed):
    t = np.arange(int(T1 * RATE) + 1) / RATE
    table = ddts.TableCommand.from_samples(t, np.stack([np.asarray(command.pose(x)) for x in t]))
    sol = ddts.simulate(params, table, T1, rate=RATE)
    rng = np.random.default_rng(seed)
    noisy = eqx.tree_at(lambda s: (s.l_p, s.dp), sol,
                        (sol.l_p + NOISE["l_p"] * rng.standard_normal(sol.l_p.shape),
                         sol.dp + NOISE["dp"] * rng.standard_normal(sol.dp.shape)))
    l_p = np.asarray(noisy.l_p).copy()
    l_p[rng.choice(t.size, 5, replace=False), rng.integers(0, 6, 5)] = np.nan  # dropouts
    save_results(eqx.tree_at(lambda s: s.l_p, noisy, l_p), path)
    return load_log(path)


@pytest.fixture(scope="module")
def joint(params, command, tmp_path_factory):
    folder = tmp_path_factory.mktemp("joint")
    other = eqx.tree_at(lambda c: (c.omega_c, c.delta), command,
                        (1.7 * command.omega_c, -0.8 * command.delta))
    logs = [noisy_log(params, command, folder / "a.csv", 1),
            noisy_log(params, other, folder / "b.parquet", 2)]
    start = params
    for k, f in zip(KEYS, (0.8, 1.25, 0.9)):
        start = ddts.set_value(start, k, float(ddts.get_value(params, k)) * f)
    return logs, identify(logs, start, KEYS, channels=("l_p", "dp"), sigma=NOISE, max_iter=30)


def test_joint_fit_truth_in_intervals(params, joint):
    logs, result = joint
    truth = np.array([float(ddts.get_value(params, k)) for k in KEYS])
    assert result.converged
    assert len(result.info["logs"]) == 2 and all(i["masked"] >= 5 for i in result.info["logs"])
    assert np.all(result.ci95_low < truth) and np.all(truth < result.ci95_high), (
        result.ci95_low, truth, result.ci95_high)
    z = (result.estimate - truth) / result.std_error
    assert np.all(np.abs(z) < 3.5)
    # the noise is as given: the residual variance factor is ~1 and the rms is the noise
    assert result.s2 == pytest.approx(1.0, abs=0.1)
    assert result.rms_after["l_p"] == pytest.approx(NOISE["l_p"], rel=0.1)
    assert result.rms_after["dp"] == pytest.approx(NOISE["dp"], rel=0.1)
    assert result.rms_before["dp"] > 3 * NOISE["dp"]


def test_joint_fit_beats_a_single_log(params, joint):
    """Two logs carry more information than one: each standard error is smaller than the
    Cramer-Rao bound of the first log alone, from that log's rows of the joint Jacobian."""
    logs, result = joint
    n_a = logs[0].n * 12
    J_a = result.jacobian[:n_a]
    crb_a = np.sqrt(np.diag(np.linalg.inv(J_a.T @ J_a)))
    se_theta = np.sqrt(np.diag(result.covariance))
    assert np.all(se_theta < crb_a)
    np.testing.assert_allclose(result.correlation, result.correlation.T)
    assert np.all(np.abs(result.correlation) <= 1.0)

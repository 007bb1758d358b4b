"""Joint fit of two noisy logs with dropouts (each log its own command): the truth lies in
the reported 95 % intervals, the standard errors match the Cramer-Rao bound, and the fit
is as good as the noise allows.

The Cramer-Rao bound is computed here without the identification code: the Fisher
information sum (ds/dp)^2 / sigma^2 over the unmasked samples of both logs, with the
sensitivities ds/dp of the simulated channels by central differences of `simulate` at the
true parameters."""

import equinox as eqx
import numpy as np
import pytest

import ddts_jax as ddts
from ddts_jax.identify import identify, load_log
from ddts_jax.io import save_results

T1, RATE = 0.5, 200.0
KEYS = ("hydraulics.beta_e", "friction.B_p", "servo.K_g")
NOISE = {"l_p": 1e-5, "dp": 5e3}


def table_command(command):
    t = np.arange(int(T1 * RATE) + 1) / RATE
    return ddts.TableCommand.from_samples(t, np.stack([np.asarray(command.pose(x)) for x in t]))


def noisy_log(params, table, path, seed):
    sol = ddts.simulate(params, table, T1, rate=RATE)
    t = np.asarray(sol.t)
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
    tables = [table_command(command), table_command(other)]
    logs = [noisy_log(params, tables[0], folder / "a.csv", 1),
            noisy_log(params, tables[1], folder / "b.parquet", 2)]
    start = params
    for k, f in zip(KEYS, (0.8, 1.25, 0.9)):
        start = ddts.set_value(start, k, float(ddts.get_value(params, k)) * f)
    result = identify(logs, start, KEYS, channels=("l_p", "dp"), sigma=NOISE, max_iter=30)
    return logs, tables, result


@pytest.fixture(scope="module")
def fisher(params, joint):
    """Fisher information (p, p) of each log in the physical parameters, from central
    differences (relative step 1e-3) of `simulate` on the unmasked samples, weighted
    1/sigma^2.  At the default rtol (the solve `noisy_log` compiled) the bound agrees with one
    from rtol 1e-10 to 1e-4 relative (measured), for 1/25 of the time."""
    logs, tables, _ = joint
    out = []
    for log, table in zip(logs, tables):
        mask = np.stack([log.masks[f"l_p_{i}"] for i in range(1, 7)], axis=1)

        def channels(p, table=table, mask=mask):
            sol = ddts.simulate(p, table, T1, rate=RATE)
            l_p = np.where(mask, np.asarray(sol.l_p), 0.0) / NOISE["l_p"]
            return np.concatenate([l_p.ravel(), np.asarray(sol.dp).ravel() / NOISE["dp"]])

        S = []
        for k in KEYS:
            x = float(ddts.get_value(params, k))
            h = 1e-3 * x
            up = channels(ddts.set_value(params, k, x + h))
            down = channels(ddts.set_value(params, k, x - h))
            S.append((up - down) / (2 * h))
        S = np.stack(S, axis=1)
        out.append(S.T @ S)
    return out


def test_joint_fit_truth_in_intervals(params, joint):
    logs, _, result = joint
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


def test_standard_errors_match_the_cramer_rao_bound(joint, fisher):
    """The reported standard errors are the Cramer-Rao bound of the joint data (independent
    sensitivities, see the module docstring), scaled by the fit's residual variance factor
    s^2 (identify estimates the noise level from the residuals).  The fit's Jacobian is taken
    at the estimate and the bound at the truth, about one standard error apart; measured
    agreement 1e-4 relative, asserted 2e-3."""
    logs, _, result = joint
    crb_joint = np.sqrt(np.diag(np.linalg.inv(fisher[0] + fisher[1])))
    crb_a = np.sqrt(np.diag(np.linalg.inv(fisher[0])))
    print("std_error", result.std_error, "s2", result.s2)
    print("CRB joint", crb_joint, "CRB log a alone", crb_a)
    np.testing.assert_allclose(result.std_error, np.sqrt(result.s2) * crb_joint, rtol=2e-3)
    # the second log adds information: the test above could tell a fit that ignored it
    assert np.all(crb_joint < 0.9 * crb_a)
    np.testing.assert_allclose(result.correlation, result.correlation.T)
    assert np.all(np.abs(result.correlation) <= 1.0)
    corr = np.linalg.inv(fisher[0] + fisher[1])
    corr = corr / np.outer(crb_joint, crb_joint)
    np.testing.assert_allclose(result.correlation, corr, atol=2e-3)

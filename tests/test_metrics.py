"""Streaming metrics (`ddts_jax.solving._metrics`): the built-ins folded over a `Solution` and
updated per step in `fixed_step_batch` against the documented definitions computed with
NumPy from the saved time history; the user-metric example of docs/sweep.md in the
adaptive, shared-step and fixed-step sweep modes; the one channel function and stroke
margin against the Solution and the kinematics.

The sweeps use the definition of tests/test_sweep.py (t1 = 0.3 s, 100 Hz, chunks of 4)."""

from __future__ import annotations

import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax
from ddts_jax.solving._channels import CHANNELS, output_channels, stroke_margin
from ddts_jax.solving._fixed_batch import fixed_step_batch
from ddts_jax.solving._metrics import BUILTIN_METRICS, Metric, MetricSet
from ddts_jax.sweep import SweepError, SweepSpec, run_sweep

DOCS = Path(__file__).resolve().parents[1] / "docs" / "sweep.md"
T1, RATE, SETTLE, CHUNK = 0.3, 100.0, 0.1, 4
K_G = 0.0495
ACC = 1e-6


def numpy_builtins(t, valid, ch, q_e, l_0, l_pm, settle):
    """The built-in metrics of one member's history (docs/sweep.md, "Metrics"), NumPy."""
    after = valid & (t >= settle - 1e-12)
    err = np.abs(ch["l_p"] - ch["l_c"])[after]
    pose_err = np.abs(ch["pose"] - ch["cmd_pose"])[after].max(axis=0)
    l_p = ch["l_p"][valid]
    q = q_e[valid]
    return {
        "max_leg_error": err.max(),
        "rms_leg_error": np.sqrt(np.mean(err**2)),
        **{f"max_pose_error_{n}": pose_err[j] for j, n in enumerate(ddts_jax.POSE_NAMES)},
        "max_abs_dp": np.abs(ch["dp"][valid]).max(),
        "min_stroke_margin": np.minimum(l_p - l_0, l_0 + l_pm - l_p).min(),
        "max_bending": np.sqrt((q**2).sum(axis=-1)).max(),
    }


@pytest.fixture(scope="module")
def short_stroke(params, command):
    """The reference facility with a stroke the longest leg leaves at ~0.13 s of 0.3 s."""
    sol = ddts_jax.simulate(params, command, T1, throw=False)
    lpm = float(np.nanmax(np.asarray(sol.l_p))) - float(params.actuator.l_0) - 0.005
    return ddts_jax.set_value(params, "actuator.l_pm", lpm)


@pytest.mark.parametrize("failing", [False, True])
def test_builtins_of_a_solution_are_the_documented_definitions(params, command, short_stroke,
                                                                failing):  # fmt: skip
    p = short_stroke if failing else params
    sol = ddts_jax.simulate(p, command, T1, rate=RATE, throw=False)
    assert int(sol.status) == (3 if failing else 0)
    settle = 0.02 if failing else SETTLE  # (the failure comes before SETTLE)
    assert float(sol.t_end) > settle + 0.02
    got = jax.jit(lambda p, s: MetricSet().of_solution(p, s, settle))(p, sol)
    ch = {c: np.asarray(getattr(sol, c)) for c in CHANNELS}
    want = numpy_builtins(np.asarray(sol.t), np.asarray(sol.valid), ch,
                          np.asarray(sol.state.q_e), float(p.actuator.l_0),
                          float(p.actuator.l_pm), settle)  # fmt: skip
    assert set(got) == set(want) == set(BUILTIN_METRICS) == set(MetricSet().names)
    for name in BUILTIN_METRICS:  # a sequential fold against NumPy's sums: round-off only
        np.testing.assert_allclose(float(got[name]), want[name], rtol=1e-13, err_msg=name)


def count_valid_update(c, s):
    return c + jnp.where(s.valid, 1.0, 0.0)


def test_fixed_step_metrics_equal_those_of_its_saved_history(params, command):
    """`fixed_step_batch(metrics=...)` updates the built-ins and a user `Metric` at every
    step end: equal to the definitions applied to the saved history of those step ends."""
    betas = jnp.asarray([6.0e8, 7.8e8])
    batch = jax.vmap(lambda b: ddts_jax.set_value(params, "hydraulics.beta_e", b))(betas)
    count = Metric(lambda: 0.0, count_valid_update, channels=())
    res = jax.jit(lambda p: fixed_step_batch(
        p, command, 0.2, 2e-3, method="tsit5", metrics={"n_valid": count}, settle=0.05,
        save_state=True, channels=CHANNELS))(batch)  # fmt: skip
    assert set(res.metrics) == set(BUILTIN_METRICS) | {"n_valid"}
    t = np.asarray(res.t)
    for i in range(2):
        ch = {c: np.asarray(res.channels[c][i]) for c in CHANNELS}
        want = numpy_builtins(t, np.ones(t.shape, bool), ch, np.asarray(res.state.q_e[i]),
                              float(params.actuator.l_0), float(params.actuator.l_pm), 0.05)
        for name, value in want.items():
            np.testing.assert_allclose(float(res.metrics[name][i]), value, rtol=1e-13,
                                       err_msg=name)  # fmt: skip
        assert float(res.metrics["n_valid"][i]) == len(t)  # t0 and the 100 step ends


def test_output_channels_and_stroke_margin_are_the_solutions(params, command):
    """One member's `output_channels` at each sample equal the `Solution`'s channels; the
    stroke margin of each state is min(l_p - l_0, l_0 + l_pm - l_p) of its l_p."""
    sol = ddts_jax.simulate(params, command, 0.05, rate=200.0)
    ch = jax.vmap(lambda t, y: output_channels(params, command, t, y))(sol.t, sol.state)
    for c in CHANNELS:
        np.testing.assert_allclose(np.asarray(ch[c]), np.asarray(getattr(sol, c)), rtol=1e-14,
                                   atol=1e-14, err_msg=c)  # fmt: skip
    margin = jax.vmap(lambda y: stroke_margin(params, y))(sol.state)
    l_p, l_0, l_pm = np.asarray(sol.l_p), float(params.actuator.l_0), float(params.actuator.l_pm)
    np.testing.assert_allclose(np.asarray(margin),
                               np.minimum(l_p - l_0, l_0 + l_pm - l_p).min(axis=1), rtol=1e-14)
    with pytest.raises(ValueError, match="unknown channels"):
        output_channels(params, command, 0.0, sol.state, ("l_q",))


# --- user metrics in every sweep mode (docs/sweep.md, "User metrics") --------------------


def docs_example() -> dict:
    """Run the user-metric example of docs/sweep.md; its namespace."""
    text = DOCS.read_text()
    start = text.index("### User metrics")
    code = re.search(r"```python\n(.*?)```", text[start:], re.S).group(1)
    ns: dict = {}
    exec(compile(code, str(DOCS), "exec"), ns)  # noqa: S102  (the documentation's own code)
    return ns


def mean_error_of_solution(sol):
    """`mean_leg_error` of the example as a function of a Solution (vectorised)."""
    after = sol.valid & (sol.t >= SETTLE - 1e-12)
    e = jnp.where(after, jnp.mean(sol.l_p - sol.l_c, axis=-1), 0.0)
    return jnp.sum(e) / jnp.maximum(jnp.sum(after), 1)


def make_spec(params, command, metrics, **kw):
    vary = {"hydraulics.beta_e": "uniform:5e8:9e8", "servo.K_g": f"grid:{K_G!r},50.0"}
    return SweepSpec(params, command, T1, vary, n=3, settle=SETTLE, rate=RATE, chunk=CHUNK,
                     seed=7, metrics=metrics, **kw)  # fmt: skip


def col(table, name):
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False))


def test_user_metric_gives_the_same_values_in_every_sweep_mode(params, command):
    """The docs' streaming metrics in the adaptive, shared-step and fixed-step (`accuracy`)
    modes: the same values within the solvers' accuracy, NaN for the failing samples; the
    adaptive mode's streaming `mean_leg_error` equals the same metric written as a function
    of the Solution to round-off."""
    user = docs_example()["USER_METRICS"]
    both = {**user, "mean_leg_error_fn": mean_error_of_solution}
    rows = {
        "adaptive": run_sweep(make_spec(params, command, both), progress=False),
        "shared": run_sweep(make_spec(params, command, both, shared_step=True), progress=False),
        "fixed": run_sweep(make_spec(params, command, user, accuracy=ACC), progress=False),
    }
    status = col(rows["adaptive"], "status")
    ok = status == "ok"
    assert ok.sum() == 3 and all(s == "stroke limit exceeded" for s in status[~ok])
    a = rows["adaptive"]
    np.testing.assert_allclose(col(a, "mean_leg_error"), col(a, "mean_leg_error_fn"),
                               rtol=1e-12, atol=1e-18)  # fmt: skip
    assert list(col(rows["fixed"], "solver")[ok]) == ["fixed"] * 3
    for mode in ("shared", "fixed"):
        np.testing.assert_array_equal(col(rows[mode], "status"), status)
        for name in user:
            got, want = col(rows[mode], name), col(a, name)
            assert np.all(np.isnan(got[~ok])), (mode, name)
            # mean leg error: a length, within 3x the accuracy (as the built-in lengths,
            # tests/test_sweep_accuracy.py); max |ldot_p|: the leg rates of the start-up
            # transient, within 5e-4 m/s (tests/test_fast_batch.py: 2e-4 m/s at 5 ms)
            tol = {"mean_leg_error": 3 * ACC, "max_abs_ldot_p": 5e-4}[name]
            print(mode, name, np.max(np.abs(got[ok] - want[ok])))
            np.testing.assert_allclose(got[ok], want[ok], rtol=0, atol=tol, err_msg=name)
    assert np.all(col(a, "max_abs_ldot_p")[ok] > 1e-3)  # a non-trivial value


def test_plain_function_metric_with_accuracy_names_the_streaming_form(params, command):
    with pytest.raises(SweepError, match=r"metrics = 'f': a function of a Solution .*"
                                         r"ddts_jax.sweep.Metric"):
        make_spec(params, command, {"f": mean_error_of_solution}, accuracy=ACC)
    with pytest.raises(SweepError, match="must be a Metric or a function"):
        make_spec(params, command, {"f": 3.0})


def test_metric_definition_text_is_stable(params, command):
    """A `Metric`'s part of the sweep definition names its functions (no object address),
    so the definition hash is the same in every process (resume)."""
    user = docs_example()["USER_METRICS"]
    text = make_spec(params, command, user).definition()["metrics"]
    assert text[0].startswith("max_abs_ldot_p=ddts_jax.solving._metrics.Metric(")
    assert "peak_rate_update" in text[0] and " at 0x" not in "".join(text)

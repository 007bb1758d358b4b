"""`SolverOptions`, the `Status` enumeration, and progress bars drawn between segments.

Short horizons (T = 0.05 s), B = 2: compile time dominates.
"""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax
from ddts_jax.solving import _segments
from ddts_jax.solving._options import SolverOptions
from ddts_jax.solving._status import Status

T = 0.05


def test_status_values_and_messages():
    """The values and texts are a file format (the sweep's `status` column)."""
    assert [(s.name, int(s), s.message) for s in Status] == [
        ("OK", 0, "ok"),
        ("SOLVER", 1, "solver failure"),
        ("NONFINITE", 2, "non-finite state"),
        ("STROKE", 3, "stroke limit exceeded"),
        ("INVALID_PARAMS", 4, "invalid parameters"),
        ("MAX_STEPS", 5, "solver failure (max_steps reached)"),
    ]
    assert Status.text(np.int32(4), "K_g = -1") == "invalid parameters: K_g = -1"


def test_options_fields_and_overrides():
    opts = SolverOptions(rtol=1e-8, pcoeff=0.4, icoeff=0.3)
    assert opts.atol_value == 1e-8 and opts.max_steps == 100_000 and opts.chunk == 64
    ctrl = opts.controller()
    assert isinstance(ctrl, diffrax.PIDController)
    assert (ctrl.rtol, ctrl.atol, ctrl.pcoeff, ctrl.icoeff) == (1e-8, 1e-8, 0.4, 0.3)
    assert isinstance(SolverOptions(dt=1e-3).controller(), diffrax.ConstantStepSize)
    assert opts.replace(atol=1e-9).atol_value == 1e-9 and opts.atol is None
    # options are static configuration: equal options hash equal (one compile)
    assert hash(SolverOptions(rtol=1e-7)) == hash(SolverOptions(rtol=1e-7))
    assert jax.tree.leaves(opts) == []
    with pytest.raises(TypeError, match="no field"):
        opts.replace(rtoll=1.0)
    for bad in ({"rtol": 0.0}, {"dt": -1.0}, {"max_steps": 0}, {"chunk": 0}):
        with pytest.raises(ValueError):
            SolverOptions(**bad)


def test_keyword_arguments_and_options_are_the_same_solve(params, command):
    """`simulate(..., rtol=)` builds the options; `options=` gives them; keywords override."""
    a = ddts_jax.simulate(params, command, T, rtol=1e-7, throw=False)
    b = ddts_jax.simulate(params, command, T, options=SolverOptions(rtol=1e-7), throw=False)
    c = ddts_jax.simulate(params, command, T, options=SolverOptions(rtol=1e-3), rtol=1e-7,
                          throw=False)  # fmt: skip
    for other in (b, c):
        np.testing.assert_array_equal(np.asarray(a.l_p), np.asarray(other.l_p))
        assert int(a.stats["num_steps"]) == int(other.stats["num_steps"])
    with pytest.raises(TypeError, match="SolverOptions"):
        ddts_jax.simulate(params, command, T, options={"rtol": 1e-7})


def test_segment_plan():
    """Segments of one padded size (one compiled segment), whatever the span: all but the
    last have exactly that size; the last is padded."""
    ts = _segments.sample_times(0.0, 10.0, 1000.0)
    plan = _segments.plan(ts, 20)
    size = _segments.segment_size(ts, 20)
    assert plan[0][0] == 0 and plan[-1][1] == len(ts) - 1 and len(plan) == 20
    assert {b - a + 1 for a, b in plan[:-1]} == {size} and plan[-1][1] - plan[-1][0] < size
    assert all(b0 == a1 for (_, b0), (a1, _) in zip(plan[:-1], plan[1:]))
    for t1 in (2.0, 2.5, 3.0):  # the same segment program at 1 kHz
        ts = _segments.sample_times(0.0, t1, 1000.0)
        assert _segments.segment_size(ts, _segments.n_segments(0.0, t1)) == size
    rel = _segments.relative_grid(ts, 0, 10, 1000.0, 16)
    assert rel.shape == (16,) and np.all(rel[10:] == rel[10]) and np.all(np.diff(rel[:11]) > 0)
    ts = _segments.sample_times(0.0, 0.0505, 1000.0)  # t1 off the grid: a shorter last piece
    plan = _segments.plan(ts, 4)
    assert plan[-1][1] == len(ts) - 1
    last = _segments.relative_grid(ts, *plan[-1], 1000.0)[-1]
    assert last == pytest.approx(ts[-1] - ts[plan[-1][0]])


@pytest.fixture
def few_segments(monkeypatch):
    monkeypatch.setattr(_segments, "SEGMENT_S", T / 4)  # 4 segments of 12.5 ms


def test_progress_segments_agree_with_one_solve(params, command, few_segments, capsys):
    """With `progress=True` the solve runs in segments (one compiled segment function),
    the bar is updated between them, and the results agree with one solve to the
    tolerance (each segment restarts the step-size controller)."""
    one = ddts_jax.simulate(params, command, T, throw=False)
    seg = ddts_jax.simulate(params, command, T, throw=False, progress=True)
    err = capsys.readouterr().err
    assert "ddts simulate" in err and "100%" in err
    assert int(seg.status) == Status.OK and float(seg.t_end) == pytest.approx(T)
    np.testing.assert_array_equal(np.asarray(seg.t), np.asarray(one.t))
    assert np.all(np.asarray(seg.valid))
    dl = np.abs(np.asarray(seg.l_p - one.l_p)).max()
    ddp = np.abs(np.asarray(seg.dp - one.dp)).max() / np.abs(np.asarray(one.dp)).max()
    print(f"segments vs one solve: |dl_p| {dl:.2e} m, |ddp|/max {ddp:.2e}")
    # to the solver's accuracy (1.4e-8 m at rtol 1e-6, docs/model.md section 8): the error
    # depends on where the segments cut (9.2e-9 m, 6.3e-6 with 5 segments of 10 ms; 1.1e-8 m,
    # 9.3e-6 with the padded plan's 15, 15, 15 and 5 ms)
    assert dl < 2e-8 and ddp < 2e-5
    np.testing.assert_allclose(np.asarray(seg.cmd_pose), np.asarray(one.cmd_pose), atol=1e-15)
    assert int(seg.stats["num_steps"]) >= int(one.stats["num_steps"])


def test_progress_bar_of_a_failed_run_stops_short(params, command, monkeypatch, capsys):
    """Heave of 1 m amplitude: a leg leaves its stroke within 0.3 s (as in test_simulate)."""
    import equinox as eqx

    t1 = 0.3
    monkeypatch.setattr(_segments, "SEGMENT_S", t1 / 4)
    wild = eqx.tree_at(lambda c: c.delta, command, jnp.asarray([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    one = ddts_jax.simulate(params, wild, t1, throw=False)
    seg = ddts_jax.simulate(params, wild, t1, throw=False, progress=True)
    err = capsys.readouterr().err
    assert int(one.status) == Status.STROKE and int(seg.status) == Status.STROKE
    assert "100%" not in err and "failed" in err
    assert abs(float(seg.t_end) - float(one.t_end)) < 1e-6
    np.testing.assert_array_equal(np.asarray(seg.valid), np.asarray(one.valid))
    with pytest.raises(ddts_jax.SimulationError, match="stroke limit exceeded at t = "):
        ddts_jax.simulate(params, wild, t1, progress=True)


def test_batch_progress_segments_agree(params, command, few_segments, capsys):
    ps = jax.vmap(lambda b: ddts_jax.set_value(params, "hydraulics.beta_e", b))(
        jnp.asarray([6e8, 8e8]))
    one = ddts_jax.simulate_batch(ps, command, T)
    seg = ddts_jax.simulate_batch(ps, command, T, progress=True)
    assert "ddts simulate_batch" in capsys.readouterr().err
    np.testing.assert_array_equal(np.asarray(seg.status), [Status.OK] * 2)
    # to the solver's accuracy (1.4e-8 m at rtol 1e-6, docs/model.md section 8); the
    # shared step of a batch restarts as the worst member's
    assert np.abs(np.asarray(seg.l_p - one.l_p)).max() < 5e-8
    for k in one.stats:
        assert seg.stats[k].dtype == one.stats[k].dtype


def test_equilibrium_failure_is_a_status(params, command):
    """No closed-loop equilibrium (K_g = 0: the valve passes no flow, Q0 / K_g is not
    finite): `initial_state` raises outside jit, and `simulate` reports INVALID_PARAMS at t0
    instead of failing inside the compiled solve."""
    bad = ddts_jax.set_value(params, "servo.K_g", 0.0)
    with pytest.raises(ddts_jax.SimulationError, match="equilibrium"):
        ddts_jax.initial_state(bad, command)
    y = ddts_jax.initial_state(bad, command, throw=False)
    assert np.all(np.isnan(np.asarray(y.to_flat())))
    sol = ddts_jax.simulate(bad, command, T, throw=False)
    assert int(sol.status) == Status.INVALID_PARAMS and float(sol.t_end) == 0.0
    assert "equilibrium" in sol.reason()
    assert not np.any(np.asarray(sol.valid)[1:])


def test_identify_old_tolerance_names_are_refused(params):
    from ddts_jax.identify import identify

    with pytest.raises(TypeError, match="fit_rtol"):
        identify([], params, ["hydraulics.beta_e"], rtol=1e-6)
    with pytest.raises(TypeError, match=r"options=SolverOptions\(rtol"):
        identify([], params, ["hydraulics.beta_e"], sim_rtol=1e-6)

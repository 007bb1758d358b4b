"""Monte-Carlo sweeps (ddts_jax.sweep): sampling, agreement with single simulations,
chunking, failure isolation, resume, gradients, engines.

Every sweep here uses t1 = 0.3 s, 100 Hz metrics and chunks of 4 with the same varied keys,
so they share one compiled chunk function per process (compile time dominates)."""

import numpy as np
import pyarrow.parquet as pq
import pytest
from scipy import stats

import ddts_jax as ddts
from ddts_jax.sweep import BUILTIN_METRICS, SweepError, SweepSpec, run_sweep, summary

T1, RATE, SETTLE, CHUNK = 0.3, 100.0, 0.1, 4
K_G = 0.0495  # the reference facility's servo.K_g
BETA = "uniform:5e8:9e8"


def make_spec(params, command, k_g=(K_G,), n=5, **kw):
    vary = {"hydraulics.beta_e": BETA, "servo.K_g": "grid:" + ",".join(map(repr, k_g))}
    kw = {"settle": SETTLE, "rate": RATE, "chunk": CHUNK, "seed": 7, **kw}
    return SweepSpec(params, command, T1, vary, n=n, **kw)


@pytest.fixture(scope="module")
def base(params, command):
    spec = make_spec(params, command)
    return spec, run_sweep(spec, progress=False)


def col(table, name):
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False))


# --- sampling (no simulation) ------------------------------------------------------------


def test_sample_table_is_a_function_of_the_definition(params, command):
    a = make_spec(params, command, k_g=(K_G, 0.05, 0.06), n=6).samples()
    b = make_spec(params, command, k_g=(K_G, 0.05, 0.06), n=6, chunk=5).samples()
    np.testing.assert_array_equal(a, b)  # the chunk size does not enter the samples
    assert a.shape == (18, 2)
    # sample i = draw i // G at grid point i % G
    np.testing.assert_array_equal(a[:, 1], np.tile([K_G, 0.05, 0.06], 6))
    np.testing.assert_array_equal(a[::3, 0], a[1::3, 0])
    c = make_spec(params, command, n=6, seed=8).samples()
    assert not np.array_equal(a[::3, 0], c[:, 0])


@pytest.mark.parametrize("sampler", ["random", "lhs", "sobol"])
def test_samplers_scale_to_each_distribution(params, command, sampler):
    vary = {"hydraulics.beta_e": "uniform:5e8:9e8", "friction.F_f": "normal:2000:100",
            "table.m_T": "lognormal:5000:0.1", "hydraulics.K_c": "truncnormal:1e-11:5e-12:0:2e-11"}
    n = 2048
    x = SweepSpec(params, command, 2.0, vary, n=n, sampler=sampler, seed=1).samples()
    assert np.all((x[:, 0] >= 5e8) & (x[:, 0] < 9e8))
    assert stats.kstest((x[:, 0] - 5e8) / 4e8, "uniform").pvalue > 1e-3
    assert stats.kstest(x[:, 1], "norm", args=(2000, 100)).pvalue > 1e-3
    assert stats.kstest(np.log(x[:, 2] / 5000) / 0.1, "norm").pvalue > 1e-3
    assert np.all((x[:, 3] >= 0) & (x[:, 3] <= 2e-11))
    assert stats.kstest(x[:, 3], stats.truncnorm(-2, 2, loc=1e-11, scale=5e-12).cdf).pvalue > 1e-3
    # the inverse CDFs are scipy.stats' own, bit for bit (samples of a resumed sweep and of
    # earlier releases are unchanged)
    u = np.random.default_rng(1).random((n, 4))
    spec = SweepSpec(params, command, 2.0, vary, n=n, seed=1)
    np.testing.assert_array_equal(spec.vary["friction.F_f"].ppf(u[:, 1]),
                                  stats.norm.ppf(u[:, 1], loc=2000, scale=100))  # fmt: skip
    np.testing.assert_array_equal(spec.vary["table.m_T"].ppf(u[:, 2]),
                                  5000 * np.exp(0.1 * stats.norm.ppf(u[:, 2])))  # fmt: skip
    if sampler == "lhs":  # one draw in each of the n strata
        strata = np.floor((x[:, 0] - 5e8) / 4e8 * n).astype(int)
        assert sorted(strata) == list(range(n))


@pytest.mark.parametrize("vary", [
    {"servo.K_g": "normal:0.0495:0.05", "actuator.l_c": "uniform:1.5:2.5"},  # some invalid
    {"table.I_xx": "normal:10500:20000"},  # the inertia rule takes scalars: one by one
    {"hydraulics.beta_e": BETA},  # all valid: one check for the whole chunk
])  # fmt: skip
def test_invalid_samples_are_found_as_validate_params_finds_them(params, command, vary):
    """The chunk's impossible samples (checked at once for the chunk, with arrays for the
    varied keys, then one by one where that fails) are those `validate_params` rejects,
    with its messages."""
    from ddts_jax._errors import ParameterError
    from ddts_jax.sweep._chunk import ChunkRunner

    spec = SweepSpec(params, command, 1.0, vary, n=64, chunk=64, settle=0.5, seed=3)
    values = spec.samples()
    expect = {}
    for i, row in enumerate(values):
        p = params
        for key, x in zip(spec.keys, row):
            p = ddts.set_value(p, key, x)
        try:
            ddts.validate_params(p, "sample")
        except ParameterError as err:
            expect[i] = str(err).removeprefix("sample: ")
    assert ChunkRunner(spec)._invalid(values) == expect
    assert bool(expect) == ("servo.K_g" in vary or "table.I_xx" in vary)


# --- simulation ------------------------------------------------------------------------


def test_sample_equals_a_single_simulate(base, params, command):
    spec, table = base
    assert table.num_rows == 5 and list(col(table, "sample")) == list(range(5))
    i = 3
    p = ddts.set_value(params, "hydraulics.beta_e", col(table, "hydraulics.beta_e")[i])
    p = ddts.set_value(p, "servo.K_g", col(table, "servo.K_g")[i])
    sol = ddts.simulate(p, command, T1, rate=RATE, throw=False, max_steps=spec.max_steps)
    assert int(sol.status) == 0
    t = np.asarray(sol.t)
    after = t >= SETTLE - 1e-12
    err = np.abs(np.asarray(sol.l_p) - np.asarray(sol.l_c))[after]
    pose_err = np.abs(np.asarray(sol.pose) - np.asarray(sol.cmd_pose))[after].max(axis=0)
    l_p = np.asarray(sol.l_p)
    l_0, l_pm = float(p.actuator.l_0), float(p.actuator.l_pm)
    q = np.asarray(sol.state.q_e)
    expect = {
        "max_leg_error": err.max(),
        "rms_leg_error": np.sqrt(np.mean(err**2)),
        **{f"max_pose_error_{n}": pose_err[j] for j, n in enumerate(ddts.POSE_NAMES)},
        "max_abs_dp": np.abs(np.asarray(sol.dp)).max(),
        "min_stroke_margin": np.minimum(l_p - l_0, l_0 + l_pm - l_p).min(),
        "max_bending": np.sqrt((q**2).sum(axis=-1)).max(),
    }
    assert set(expect) == set(BUILTIN_METRICS)
    for name, value in expect.items():  # vmapped vs unbatched code: round-off only
        np.testing.assert_allclose(col(table, name)[i], value, rtol=1e-9, err_msg=name)
    assert col(table, "n_steps")[i] == int(sol.stats["num_steps"])
    assert col(table, "status")[i] == "ok" and col(table, "t_end")[i] == pytest.approx(T1)


def test_chunking_does_not_change_results(base, params, command):
    spec, table = base
    other = run_sweep(make_spec(params, command, chunk=2), progress=False)
    for name in table.column_names:
        a, b = col(table, name), col(other, name)
        if a.dtype.kind == "f":  # different batch sizes compile differently: round-off only
            np.testing.assert_allclose(a, b, rtol=1e-10, atol=0, err_msg=name)
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


def test_failing_samples_are_isolated(base, params, command):
    # servo.K_g = 50 (1000x) makes the loop unstable: a leg leaves its stroke within ms;
    # K_g = -1 is not a valid facility.  The good samples are bit-for-bit unchanged.
    spec, good = base
    mixed = run_sweep(make_spec(params, command, k_g=(K_G, 50.0, -1.0)), progress=False)
    assert mixed.num_rows == 15
    status = col(mixed, "status")
    assert list(status[0::3]) == ["ok"] * 5
    assert all(s == "stroke limit exceeded" for s in status[1::3])
    assert all(s.startswith("invalid parameters: servo.K_g = -1.0: must be positive")
               for s in status[2::3])
    for name in BUILTIN_METRICS + ("n_steps", "t_end", "hydraulics.beta_e"):
        np.testing.assert_array_equal(col(mixed, name)[0::3], col(good, name), err_msg=name)
        if name in BUILTIN_METRICS:
            assert np.all(np.isnan(col(mixed, name)[1::3]))
    assert np.all(col(mixed, "t_end")[1::3] < 0.1)  # stopped early by the stroke event
    assert np.all(col(mixed, "n_steps")[1::3] < col(good, "n_steps"))
    text = summary(mixed, spec)
    assert "5 x stroke limit exceeded" in text and "15 samples, 5 ok, 10 failed" in text


def test_shared_step_sweep_agrees_and_isolates_failures(params, command):
    """`shared_step` (simulate_batch per chunk) against the per-member sweep on the mixed
    definition: the same statuses, the good samples' metrics to the solver's accuracy
    (~1e-8 m on lengths), the stroke failures at the same time to ~1e-5 s."""
    per = run_sweep(make_spec(params, command, k_g=(K_G, 50.0, -1.0)), progress=False)
    shared = run_sweep(make_spec(params, command, k_g=(K_G, 50.0, -1.0), shared_step=True),
                       progress=False)  # fmt: skip
    assert shared.column_names == per.column_names
    np.testing.assert_array_equal(col(shared, "status"), col(per, "status"))
    np.testing.assert_array_equal(col(shared, "hydraulics.beta_e"), col(per, "hydraulics.beta_e"))
    ok = col(per, "status") == "ok"
    assert ok.sum() == 5
    for name in BUILTIN_METRICS:
        a, b = col(shared, name)[ok], col(per, name)[ok]
        tol = 1e-3 * np.abs(b).max() if name == "max_abs_dp" else 1e-7
        np.testing.assert_allclose(a, b, rtol=0, atol=tol, err_msg=name)
        assert np.all(np.isnan(col(shared, name)[~ok]))
    stroke = col(per, "status") == "stroke limit exceeded"
    dt = np.abs(col(shared, "t_end")[stroke] - col(per, "t_end")[stroke])
    print("shared-step failure times differ by", dt.max(), "s")
    assert dt.max() < 2e-5
    # one shared step count per chunk, at least the finest good member's
    assert np.all(col(shared, "n_steps")[ok] >= col(per, "n_steps")[ok].max() - 5)


def test_shared_step_with_gradients_is_not_implemented(params, command):
    with pytest.raises(SweepError, match="not implemented"):
        make_spec(params, command, shared_step=True, gradients=True)


def test_resume_after_interruption_gives_the_identical_file(tmp_path, base, params, command,
                                                            interrupt_second_chunk):
    spec = make_spec(params, command, n=10)  # 3 chunks
    ref = tmp_path / "ref.parquet"
    run_sweep(spec, ref, progress=False)
    assert not (tmp_path / "ref.parquet.parts").exists()

    out = tmp_path / "out.parquet"
    parts = tmp_path / "out.parquet.parts"

    interrupt_second_chunk(spec, out)
    assert not out.exists() and (parts / "chunk_000000.parquet").exists()
    # a process killed while writing chunk 1 leaves a temporary file behind
    (parts / ".chunk_000001.parquet.abc.tmp").write_bytes(b"PAR1 truncated")
    # a different definition against these parts is refused, and writes nothing
    with pytest.raises(SweepError, match=r"different sweep \(.*seed 7 -> 8"):
        run_sweep(make_spec(params, command, n=10, seed=8), out, progress=False)

    computed = []
    table = run_sweep(spec, out, progress=False, on_chunk=computed.append)
    assert computed and 0 not in computed  # only the chunks that did not finish
    assert sorted(computed) == [1, 2]
    assert out.read_bytes() == ref.read_bytes()
    assert not parts.exists()
    assert table.equals(pq.read_table(ref))

    again = []  # a finished sweep is recognised: nothing recomputed
    assert run_sweep(spec, out, progress=False, on_chunk=again.append).equals(table)
    assert again == []
    with pytest.raises(SweepError, match=r"holds a different sweep \(n 10 -> 11\)"):
        run_sweep(make_spec(params, command, n=11), out, progress=False)
    assert out.read_bytes() == ref.read_bytes()


def dp_final(sol):
    """A user metric: mean differential pressure at t1, Pa."""
    return sol.dp[-1].mean()


def test_gradients_match_finite_differences(params, command):
    b, h = 7e8, 7e8 * 1e-3
    vary = {"hydraulics.beta_e": f"grid:{b - h!r},{b!r},{b + h!r}"}
    spec = SweepSpec(params, command, T1, vary, settle=SETTLE, rate=RATE, chunk=CHUNK,
                     gradients=True, metrics={"dp_final": dp_final},
                     gradient_metrics=("dp_final",))
    table = run_sweep(spec, progress=False)
    assert "d_rms_leg_error/d_hydraulics.beta_e" in table.column_names
    for metric in ("rms_leg_error", "dp_final"):
        m = col(table, metric)
        fd = (m[2] - m[0]) / (2 * h)
        ad = col(table, f"d_{metric}/d_hydraulics.beta_e")[1]
        # central difference: truncation O(h^2) and solver noise ~ rtol * m / h
        np.testing.assert_allclose(ad, fd, rtol=2e-3, err_msg=metric)
        assert ad != 0


def test_spawned_process_and_dask_give_the_same_rows(base, params, command, monkeypatch):
    pytest.importorskip("dask.distributed")
    from ddts_jax.sweep import _engines

    spec = make_spec(params, command, n=10)
    here = run_sweep(spec, progress=False)
    # the --workers K pool with one spawned process (each process compiles once; K = 1
    # keeps the test to one compile, K > 1 only adds processes to the same pool)
    pool = _engines.ProcessPool
    monkeypatch.setattr(_engines, "InProcess", lambda key, spec, spec_bytes: pool(key, spec_bytes, 1))
    assert run_sweep(spec, progress=False).equals(here)
    monkeypatch.undo()
    dask = run_sweep(spec, progress=False, engine="dask", workers=2)
    assert dask.equals(here)


def _affinity(_):
    import os

    return sorted(os.sched_getaffinity(0))


def test_worker_processes_are_pinned_one_per_core(tmp_path, monkeypatch):
    """`--workers K` with K <= cores: each spawned worker runs on a core of its own."""
    import os

    # the workers' core claims in a folder of this test's own (the claims are machine-wide:
    # a sweep of another test running beside this one may hold the cores)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    from ddts_jax.sweep import _engines

    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("needs two cores")
    pool = _engines.ProcessPool("pin-test", b"", 2)
    pool.open()
    try:
        # one task per worker: each blocks briefly so that both workers take one
        got = list(pool.pool.map(_affinity_after_pause, [0, 1]))
    finally:
        pool.pool.shutdown()
    assert all(len(a) == 1 for a in got), got
    assert {a[0] for a in got} == set(cores[:2]), got


def test_core_claims_are_exclusive_and_within_the_given_cores(tmp_path):
    """`claim_core`: a core held by one claim is not given to another (a claim is an
    flock on a per-core file: two sweeps' workers never share a core), only the cores
    passed are considered, None when all are held; closing the claim frees the core."""
    import os

    from ddts_jax.runtime import _workers

    before = list(_workers._CLAIMS)
    try:
        assert _workers.claim_core([5, 7], 0, tmp_path) == 5
        assert _workers.claim_core([5, 7], 0, tmp_path) == 7  # 5 is held: the next one
        assert _workers.claim_core([5, 7], 1, tmp_path) is None
        assert _workers.claim_core([9], 0, tmp_path) == 9
        assert sorted(p.name for p in tmp_path.iterdir()) == [
            "core-5.lock", "core-7.lock", "core-9.lock"]  # fmt: skip
        os.close(_workers._CLAIMS.pop(len(before)))  # the claim of core 5 ends
        assert _workers.claim_core([5, 7], 1, tmp_path) == 5
    finally:
        for fd in _workers._CLAIMS[len(before):]:
            os.close(fd)
        del _workers._CLAIMS[len(before):]


_MASKED_WORKER = """
import json, multiprocessing, os, sys
from ddts_jax.runtime._workers import init_worker
os.sched_setaffinity(0, {int(sys.argv[1])})
init_worker("", multiprocessing.Value("i", 0), tuple(json.loads(sys.argv[2])), None)
print(json.dumps(sorted(os.sched_getaffinity(0))))
"""


def test_a_worker_is_pinned_inside_its_affinity_mask(tmp_path):
    """A worker whose affinity mask is one core (as under `taskset`) is pinned to that
    core even when the parent's list of cores starts elsewhere (before: the first of the
    list, outside the mask)."""
    import json
    import os
    import subprocess
    import sys

    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        pytest.skip("needs two cores")
    env = {**os.environ, "TMPDIR": str(tmp_path)}  # its own claim folder
    out = subprocess.run([sys.executable, "-c", _MASKED_WORKER, str(cores[-1]),
                          json.dumps(cores)], env=env, capture_output=True, text=True,
                         timeout=120, check=True).stdout  # fmt: skip
    assert json.loads(out.strip().splitlines()[-1]) == [cores[-1]]


def test_dask_workers_extend_the_users_xla_flags(monkeypatch):
    import os

    from ddts_jax.runtime._workers import WORKER_XLA_FLAGS
    from ddts_jax.sweep._engines import dask_worker_env

    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_to=/tmp/x")
    monkeypatch.delenv("EQX_ON_ERROR", raising=False)
    env = dask_worker_env(2)
    assert env["XLA_FLAGS"] == WORKER_XLA_FLAGS + " --xla_dump_to=/tmp/x"  # ours read first
    assert env["EQX_ON_ERROR"] == "nan"
    assert "XLA_FLAGS" not in dask_worker_env(1)  # one worker: inherits this process's
    assert os.environ["XLA_FLAGS"] == "--xla_dump_to=/tmp/x"  # this process: unchanged
    monkeypatch.delenv("XLA_FLAGS")
    assert dask_worker_env(2)["XLA_FLAGS"] == WORKER_XLA_FLAGS


def _affinity_after_pause(_):
    import time

    time.sleep(0.5)
    return _affinity(_)


def test_worker_initializer_runs_its_warm_up_and_survives_a_failing_one(monkeypatch):
    """`init_worker(then=...)`: the process pool's workers warm up in their initializer
    (imports, runner, compile: `_chunk.warm_up`); a failing warm-up must not raise there
    (it would break the pool), the first chunk meets the error again and reports it."""
    import types

    from ddts_jax.runtime._workers import init_worker

    monkeypatch.setenv("XLA_FLAGS", "")
    ns = types.SimpleNamespace(called=False)
    init_worker("", None, (), None, then=("builtins", "setattr", (ns, "called", True)))
    assert ns.called
    init_worker("", None, (), None, then=("ddts_jax.sweep._chunk", "warm_up", ("k", b"x")))
    init_worker("", None, (), None, then=("ddts_jax.no_such_module", "f", ()))

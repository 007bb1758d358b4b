"""Sweeps in the fixed-step mode (`SweepSpec(accuracy=...)`, `ddts sweep --accuracy`): the
chunks run `fixed_step_batch` (Tsit5, the step of the measured table) and take the metrics
at the same `rate` times as the adaptive sweep.  Agreement with the adaptive sweep, failure
isolation, gradients, resume and its refusals, the settings that do not apply.

The sweeps use the definition of tests/test_sweep.py (t1 = 0.3 s, 100 Hz metrics, chunks of
4, the same keys), so the adaptive reference shares its compiled chunk function, and every
fixed-step sweep here shares one of its own (compile time dominates)."""

import equinox as eqx
import numpy as np
import pyarrow.parquet as pq
import pytest

from ddts_jax.sweep import BUILTIN_METRICS, SweepError, SweepSpec, run_sweep, summary
from ddts_jax.sweep._spec import DEFAULT_ACCURACY_CHUNK, DEFAULT_CHUNK

T1, RATE, SETTLE, CHUNK = 0.3, 100.0, 0.1, 4
K_G = 0.0495  # the reference facility's servo.K_g
ACC = 1e-6  # -> the 5.5 ms step of the table (9.6e-7 m over 10 s)


def make_spec(params, command, k_g=(K_G,), n=5, **kw):
    vary = {"hydraulics.beta_e": "uniform:5e8:9e8",
            "servo.K_g": "grid:" + ",".join(map(repr, k_g))}  # fmt: skip
    kw = {"settle": SETTLE, "rate": RATE, "chunk": CHUNK, "seed": 7, **kw}
    return SweepSpec(params, command, T1, vary, n=n, **kw)


def col(table, name):
    return np.asarray(table.column(name).to_numpy(zero_copy_only=False))


@pytest.fixture(scope="module")
def mixed(params, command):
    """The same 15 samples (5 draws x K_g in {reference, 50 (unstable: leaves the stroke
    within ms), -1 (not a valid facility)}), adaptive and fixed-step."""
    kg = (K_G, 50.0, -1.0)
    adaptive = run_sweep(make_spec(params, command, k_g=kg), progress=False)
    fixed = run_sweep(make_spec(params, command, k_g=kg, accuracy=ACC), progress=False)
    return adaptive, fixed


# --- the definition (no simulation) ----------------------------------------------------


def test_accuracy_defaults_and_definition(params, command):
    adaptive, fixed = make_spec(params, command, chunk=None), \
        make_spec(params, command, chunk=None, accuracy=ACC)  # fmt: skip
    assert (adaptive.chunk, fixed.chunk) == (DEFAULT_CHUNK, DEFAULT_ACCURACY_CHUNK)
    assert fixed.fixed_step == 5.5e-3 and adaptive.fixed_step is None
    assert (adaptive.rtol, fixed.rtol, fixed.max_steps) == (1e-6, None, None)
    d_a, d_f = adaptive.definition(), fixed.definition()
    # an adaptive definition keeps exactly its earlier keys (so its hash, and the files and
    # parts folders written before the fixed-step mode existed, still match)
    assert "accuracy" not in d_a and {"rtol", "max_steps", "shared_step"} <= set(d_a)
    assert d_f["accuracy"] == ACC and d_f["step"] == 5.5e-3 and d_f["method"] == "tsit5"
    assert not {"rtol", "max_steps", "shared_step"} & set(d_f)
    other = make_spec(params, command, chunk=None, accuracy=2e-6)
    assert other.fixed_step == fixed.fixed_step  # the same step of the table ...
    assert other.definition_hash() != fixed.definition_hash()  # ... a different definition


def final_dp(solution):
    return solution.dp[-1].mean()


@pytest.mark.parametrize("kw, message", [
    ({"accuracy": 1e-9}, r"accuracy = 1e-09: no measured step of 'tsit5' reaches 1e-09 m "
                         r"\(best 1.14e-07 m\)"),
    ({"accuracy": 0.0}, "accuracy = 0.0: must be a positive number of metres"),
    ({"accuracy": -1e-6}, "must be a positive number of metres"),
    ({"accuracy": float("nan")}, "must be a positive number of metres"),
    ({"accuracy": "1e-6"}, "must be a positive number of metres"),
    ({"accuracy": ACC, "shared_step": True}, "shared_step: does not apply with accuracy"),
    ({"accuracy": ACC, "rtol": 1e-7}, "rtol = 1e-07: does not apply with accuracy"),
    ({"accuracy": ACC, "max_steps": 900}, "max_steps = 900: does not apply with accuracy"),
    ({"accuracy": ACC, "metrics": {"final_dp": final_dp}},
     "metrics = 'final_dp': a function of a Solution is not available with accuracy.*"
     "ddts_jax.sweep.Metric"),
])  # fmt: skip
def test_accuracy_bad_settings_are_refused(params, command, kw, message):
    with pytest.raises(SweepError, match=message):
        make_spec(params, command, **kw)


# --- simulation ------------------------------------------------------------------------


def test_accuracy_sweep_agrees_with_the_adaptive_sweep(mixed):
    """The same rows to the step's accuracy: the metrics are taken at the same 100 Hz times
    (Tsit5's dense output), so they differ only by the integration error."""
    adaptive, fixed = mixed
    # the fixed-step rows carry which solver gave them and the fixed step's error estimate
    extra = ["solver", "error_estimate"]
    names = adaptive.column_names
    at = names.index("status") + 1
    assert fixed.column_names == names[:at] + extra + names[at:]
    assert list(col(fixed, "solver")[0::3]) == ["fixed"] * 5
    assert np.all(col(fixed, "error_estimate")[0::3] <= ACC)
    np.testing.assert_array_equal(col(fixed, "status"), col(adaptive, "status"))
    np.testing.assert_array_equal(col(fixed, "hydraulics.beta_e"),
                                  col(adaptive, "hydraulics.beta_e"))
    ok = col(adaptive, "status") == "ok"
    assert ok.sum() == 5
    for name in BUILTIN_METRICS:
        a, b = col(fixed, name)[ok], col(adaptive, name)[ok]
        # Lengths (leg and pose errors, stroke margin) within 3x the accuracy asked for: the
        # table's step keeps the leg lengths within it over 10 s, and the table position
        # within the same (measured: 7e-8 m).  Angles: the same over the ~1 m lever arm of
        # the legs.  max_abs_dp: a peak of ~2.4 MPa in the start-up transient, the hardest
        # part for the fixed step, to 5e-4 (measured 1e-4).  max_bending: the bending modes
        # (~50 Hz, lightly damped) are the fastest motion the step follows, to 2 % (measured
        # 0.4 %).
        tol = {"max_abs_dp": 5e-4 * np.abs(b).max(), "max_bending": 2e-2 * b.max()}
        np.testing.assert_allclose(a, b, rtol=0, atol=tol.get(name, 3 * ACC), err_msg=name)
        assert np.all(np.isnan(col(fixed, name)[~ok])), name
    np.testing.assert_allclose(col(fixed, "t_end")[ok], T1, rtol=1e-12)
    assert np.all(col(fixed, "n_steps")[ok] == 55)  # 0.3 s / 5.5 ms (5.45 ms steps)


def test_accuracy_failing_members_fail_alone(mixed, params, command):
    """Unstable (stroke) and invalid members get their status text and NaN metrics; the good
    members are bit-for-bit those of the sweep without them (the batch is elementwise)."""
    adaptive, fixed = mixed
    status = col(fixed, "status")
    assert list(status[0::3]) == ["ok"] * 5
    assert all(s == "stroke limit exceeded" for s in status[1::3])
    assert all(s.startswith("invalid parameters: servo.K_g = -1.0: must be positive")
               for s in status[2::3])  # fmt: skip
    # K_g = 50: the loop is unstable and outruns the 5.5 ms step (its error estimate far
    # above the accuracy), so the fixed step cannot tell: the adaptive solver redoes the
    # sample and finds the stroke failure, at its own t_end; the invalid ones are not
    # simulated
    assert list(col(fixed, "solver")[1::3]) == ["adaptive"] * 5
    assert np.all(col(fixed, "error_estimate")[1::3] > ACC)
    assert list(col(fixed, "solver")[2::3]) == ["none"] * 5
    t_end = col(fixed, "t_end")
    assert np.all((t_end[1::3] > 0) & (t_end[1::3] < 0.05))
    for name in ("t_end", "n_steps", "status"):
        np.testing.assert_array_equal(col(fixed, name)[1::3], col(adaptive, name)[1::3])
    assert np.all(np.isnan(t_end[2::3])) and np.all(col(fixed, "n_steps")[2::3] == 0)
    assert np.all(np.isnan(col(fixed, "error_estimate")[2::3]))
    good = run_sweep(make_spec(params, command, accuracy=ACC), progress=False)
    for name in BUILTIN_METRICS + ("n_steps", "t_end", "hydraulics.beta_e"):
        np.testing.assert_array_equal(col(fixed, name)[0::3], col(good, name), err_msg=name)
    text = summary(fixed, make_spec(params, command, accuracy=ACC))
    assert "5 x stroke limit exceeded" in text and "15 samples, 5 ok, 10 failed" in text
    assert ("fixed step 5.5 ms: 5 of 10 samples above the accuracy 1e-06 m by its error "
            "estimate (error_estimate); 5 redone with the adaptive solver (solver = adaptive: "
            "samples 1, 4, 7, 10, 13)") in text


def test_accuracy_unstable_step_is_redone_not_reported_as_stroke(params, command):
    """Issue 19, item 4: the 5.5 ms step of the table sits near Tsit5's stability edge; for
    faster servo valves (omega_s 700 rad/s) and position filters (omega_v 640 rad/s) it goes
    unstable and the facility seemed to leave its stroke (4 of these 8 samples did before:
    'stroke limit exceeded' at 0.12-0.15 s).  The embedded error estimate flags them (and
    640/600, unstable but not yet out of stroke by 0.3 s); the adaptive solver redoes them:
    all eight are ok, the redone rows are the adaptive sweep's, the others agree with it."""
    vary = {"servo.omega_v": "grid:502.65,560,600,640", "servo.omega_s": "grid:600,700"}
    kw = {"settle": SETTLE, "rate": RATE, "chunk": CHUNK}
    adaptive = run_sweep(SweepSpec(params, command, T1, vary, **kw), progress=False)
    spec = SweepSpec(params, command, T1, vary, accuracy=ACC, **kw)
    fixed = run_sweep(spec, progress=False)
    assert list(col(fixed, "status")) == ["ok"] * 8
    solver = col(fixed, "solver")
    redo = np.array([1, 3, 5, 6, 7])
    assert list(np.flatnonzero(solver == "adaptive")) == list(redo)
    assert list(np.flatnonzero(solver == "fixed")) == [0, 2, 4]
    est = col(fixed, "error_estimate")
    # (640/600 grows slowest: 2.1e-6 m at 0.3 s, 2.4e-4 m at 0.5 s; the others above 1e-2)
    assert np.all(est[solver == "fixed"] <= ACC) and np.all(est[redo] > ACC)
    for name in BUILTIN_METRICS + ("n_steps", "t_end"):
        np.testing.assert_array_equal(col(fixed, name)[redo], col(adaptive, name)[redo],
                                      err_msg=name)  # fmt: skip
    for name in ("max_leg_error", "rms_leg_error", "min_stroke_margin"):
        np.testing.assert_allclose(col(fixed, name), col(adaptive, name), rtol=0,
                                   atol=3 * ACC, err_msg=name)  # fmt: skip
    text = summary(fixed, spec)
    assert "8 samples, 8 ok, 0 failed" in text
    assert "5 of 8 samples above the accuracy 1e-06 m" in text
    assert "5 redone with the adaptive solver (solver = adaptive: samples 1, 3, 5, 6, 7)" in text


def test_accuracy_gradients_match_finite_differences(params, command):
    """Per-sample forward-mode gradients through the fixed-step chunk (one tangent per key
    for the whole chunk: the members are independent) against central differences of the
    same fixed-step metric."""
    b, h = 7e8, 7e8 * 1e-3
    vary = {"hydraulics.beta_e": f"grid:{b - h!r},{b!r},{b + h!r}"}
    spec = SweepSpec(params, command, T1, vary, settle=SETTLE, rate=RATE, chunk=CHUNK,
                     gradients=True, accuracy=ACC)  # fmt: skip
    table = run_sweep(spec, progress=False)
    m = col(table, "rms_leg_error")
    fd = (m[2] - m[0]) / (2 * h)
    ad = col(table, "d_rms_leg_error/d_hydraulics.beta_e")
    # no step control: the fixed-step metric is smooth in beta_e, so only the O(h^2)
    # truncation of the difference remains
    np.testing.assert_allclose(ad[1], fd, rtol=1e-5)
    assert np.all(np.isfinite(ad)) and ad[1] != 0


def test_accuracy_resume_gives_the_identical_file_and_refuses_another_accuracy(
        tmp_path, params, command, interrupt_second_chunk):  # fmt: skip
    spec = make_spec(params, command, n=10, accuracy=ACC)  # 3 chunks
    ref = tmp_path / "ref.parquet"
    run_sweep(spec, ref, progress=False)
    out, parts = tmp_path / "out.parquet", tmp_path / "out.parquet.parts"

    interrupt_second_chunk(spec, out)
    assert (parts / "chunk_000000.parquet").exists()
    other = make_spec(params, command, n=10, accuracy=2e-6)
    with pytest.raises(SweepError, match=r"partial results of a different sweep "
                                         r"\(accuracy 1e-06 -> 2e-06\)"):  # fmt: skip
        run_sweep(other, out, progress=False)
    adaptive = make_spec(params, command, n=10)
    with pytest.raises(SweepError, match=r"different sweep \(accuracy 1e-06 -> '\(none\)'; "
                                         r"fallback 'adaptive, rtol 1e-06' -> '\(none\)'; "
                                         r"max_steps '\(none\)' -> 950"):  # fmt: skip
        run_sweep(adaptive, out, progress=False)
    computed = []
    table = run_sweep(spec, out, progress=False, on_chunk=computed.append)
    assert sorted(computed) == [1, 2] and not parts.exists()
    assert out.read_bytes() == ref.read_bytes()  # the fixed-step rows are reproducible
    assert table.equals(pq.read_table(ref))
    with pytest.raises(SweepError, match=r"holds a different sweep \(accuracy 1e-06 -> "
                                         r"6e-07; step 0.0055 -> 0.005\)"):  # fmt: skip
        run_sweep(make_spec(params, command, n=10, accuracy=6e-7), out, progress=False)


def test_accuracy_sweep_on_dask_gives_the_same_rows(params, command):
    pytest.importorskip("dask.distributed")
    spec = make_spec(params, command, n=10, accuracy=ACC)
    here = run_sweep(spec, progress=False)
    assert run_sweep(spec, progress=False, engine="dask", workers=1).equals(here)


def test_traced_chunk_function_kept_on_disk(tmp_path, params, command):
    """`sweep._export`: the first process exports the traced chunk function, a later one
    loads it instead of tracing; the rows are those of the traced function, bit for bit,
    and a damaged file is ignored and written anew."""
    import jax
    import jax.numpy as jnp

    from ddts_jax.sweep import _export
    from ddts_jax.sweep._chunk import _chunk_function, _compile_key

    if not _export.available():
        pytest.skip("jax.export serialization needs flatbuffers")
    spec = make_spec(params, command, accuracy=ACC)
    fn = _chunk_function(spec)
    traced = fn.traced if isinstance(fn, _export.ExportedChunk) else fn
    p = jax.tree.map(jnp.asarray, params)
    c = jax.tree.map(lambda x: jnp.asarray(x) if eqx.is_array_like(x) else x, command)
    values = jnp.asarray(spec.samples()[:CHUNK])
    want = jax.device_get(traced(p, c, values))

    def run():
        chunk = _export.ExportedChunk(traced, _compile_key(spec), tmp_path)
        return chunk, jax.device_get(chunk(p, c, values))

    def same(got):
        for k in want:
            np.testing.assert_array_equal(got[k], want[k], err_msg=k)

    first, got = run()
    assert first.loaded is False and len(list(tmp_path.glob("*.jaxexport"))) == 1
    same(got)
    second, got = run()
    assert second.loaded is True
    same(got)
    (path,) = tmp_path.glob("*.jaxexport")
    path.write_bytes(b"not an export")
    third, got = run()
    assert third.loaded is False and path.read_bytes() != b"not an export"
    same(got)
    # a worker's warm-up: loaded and compiled ahead of the first chunk, from the shapes
    # alone; the chunk then runs the compiled function, with the same rows
    fourth = _export.ExportedChunk(traced, _compile_key(spec), tmp_path)
    assert fourth.warm(p, c, jax.ShapeDtypeStruct(values.shape, values.dtype))
    assert fourth.loaded is True and fourth._compiled is not None
    same(jax.device_get(fourth(p, c, values)))


class _Box(eqx.Module):
    x: object
    mode: str = eqx.field(static=True)


def test_exported_chunk_falls_back_for_another_static_part(tmp_path):
    """An `ExportedChunk` serves only the structure and static parts it was exported for;
    another (a different model choice under the same compile key) is traced as before."""
    import jax
    import jax.numpy as jnp

    from ddts_jax.sweep import _export

    if not _export.available():
        pytest.skip("jax.export serialization needs flatbuffers")

    @jax.jit
    def traced(p, c, v):
        return {"y": v * p.x * (2.0 if p.mode == "double" else 1.0) + c.x}

    chunk = _export.ExportedChunk(traced, ("test",), tmp_path)
    v = jnp.arange(3.0)
    one = chunk(_Box(jnp.asarray(2.0), "single"), _Box(jnp.asarray(1.0), "c"), v)
    assert chunk.loaded is False
    np.testing.assert_array_equal(one["y"], v * 2.0 + 1.0)
    two = chunk(_Box(jnp.asarray(2.0), "double"), _Box(jnp.asarray(1.0), "c"), v)
    np.testing.assert_array_equal(two["y"], v * 4.0 + 1.0)

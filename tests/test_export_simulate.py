"""No tracing on a warm run (issue 20): `simulate`'s programs are kept on disk with
`jax.export` (`ddts_jax/runtime/_export.py`) while the compilation cache is on, so that a later
`ddts simulate`, with the same or another --t1, --rate or parameter value, loads them and
traces nothing of the model.

"Traced" is counted in each child process by wrapping the model's entry points that only
run while JAX traces a program (`ddts_jax.solving._simulate.scaled_field`, the vector field of
every solve, and `ddts_jax.solving._simulate.equilibrium`, the initial state): a count of 0 means
no program of the model was traced.  JAX's own trace events (`jaxpr_trace_duration`, with
the program's name) are recorded beside it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ddts_jax.runtime import _export

ROOT = Path(__file__).resolve().parent.parent
REFERENCE = ROOT / "ddts_jax" / "data" / "ddts_reference.toml"
CHILD = r"""
import json, sys
from ddts_jax.cli import main, own_process_settings
own_process_settings(True)  # as the `ddts simulate` process sets itself up, before JAX
import jax.monitoring as mon
import ddts_jax.solving._simulate as S
counts = {"model": 0}
traced = []
def counting(fn):
    def wrapped(*args, **kwargs):
        counts["model"] += 1
        return fn(*args, **kwargs)
    return wrapped
S.scaled_field = counting(S.scaled_field)
S.equilibrium = counting(S.equilibrium)
def listener(event, duration, **kw):
    if event == "/jax/core/compile/jaxpr_trace_duration":
        traced.append(kw.get("fun_name"))
mon.register_event_duration_secs_listener(listener)
if sys.argv[1] == "library-progress":  # simulate(progress=True): the start and segment programs
    import numpy as np
    import ddts_jax
    from ddts_jax.runtime._cache import enable_compilation_cache
    from ddts_jax.io import load_command, load_params
    enable_compilation_cache()
    sol = ddts_jax.simulate(load_params(None), load_command(None), float(sys.argv[2]),
                            progress=True)
    np.save(sys.argv[3], np.asarray(sol.state.to_flat()))
    code = 0
else:
    code = main(sys.argv[1:])
print("RESULT " + json.dumps({"rc": code, "model_traces": counts["model"], "traced": traced}))
"""


def _run(cache: Path, *argv: str, cwd: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "EQX_ON_ERROR")}
    env.update(DDTS_CACHE_DIR=str(cache), PYTHONPATH=str(ROOT))
    p = subprocess.run([sys.executable, "-c", CHILD, *argv], env=env, cwd=cwd,
                       capture_output=True, text=True, timeout=900)  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")][-1]
    return json.loads(line[7:])


@pytest.fixture(scope="module")
def first(tmp_path_factory):
    """One cold `ddts simulate --t1 0.05` in a fresh cache folder (shared by the tests)."""
    if not _export.available():
        pytest.skip("jax.export serialization needs flatbuffers")
    work = tmp_path_factory.mktemp("export")
    cache = work / "cache"
    res = _run(cache, "simulate", "--t1", "0.05", "--out", "first.csv", cwd=work)
    return work, cache, res


def _exports(cache: Path) -> list[Path]:
    return sorted((cache / _export.SIMULATE_FOLDER).glob("*.jaxexport"))


def test_warm_run_traces_nothing_and_writes_the_same_csv(first):
    work, cache, res = first
    assert res["rc"] == 0 and res["model_traces"] > 0  # the cold run traced the model
    assert "_simulate_whole" in res["traced"]
    (path,) = _exports(cache)
    assert path.read_bytes().startswith(_export.MAGIC)
    second = _run(cache, "simulate", "--t1", "0.05", "--out", "second.csv", cwd=work)
    assert second["rc"] == 0
    assert second["model_traces"] == 0, second
    assert (work / "second.csv").read_bytes() == (work / "first.csv").read_bytes()
    assert _exports(cache) == [path]


def test_another_end_time_and_parameter_value_trace_nothing(first):
    work, cache, _ = first
    text = REFERENCE.read_text()
    assert "beta_e = 7.0e8" in text
    (work / "mine.toml").write_text(text.replace("beta_e = 7.0e8", "beta_e = 7.5e8"))
    res = _run(cache, "simulate", "--t1", "0.07", "--params", "mine.toml", "--out", "third.csv",
               cwd=work)  # fmt: skip
    assert res["rc"] == 0
    assert res["model_traces"] == 0, res
    assert len(_exports(cache)) == 1  # served by the same export
    # and it answered the question asked: 71 samples, another trajectory
    third = np.loadtxt(work / "third.csv", delimiter=",", skiprows=1)
    base = np.loadtxt(work / "first.csv", delimiter=",", skiprows=1)
    assert third.shape[0] == 71 and base.shape[0] == 51
    np.testing.assert_array_equal(third[:, 0], np.arange(71) / 1000.0)
    assert not np.array_equal(third[:51, 1:], base[:, 1:])


def test_a_corrupted_export_is_ignored_and_rewritten(first):
    work, cache, _ = first
    (path,) = _exports(cache)
    path.write_bytes(_export.MAGIC + b"\x05\x00\x00\x00\x00\x00\x00\x00trunc")
    res = _run(cache, "simulate", "--t1", "0.05", "--out", "fourth.csv", cwd=work)
    assert res["rc"] == 0 and res["model_traces"] > 0  # traced again
    assert _exports(cache) == [path] and len(path.read_bytes()) > 10_000  # written anew
    assert (work / "fourth.csv").read_bytes() == (work / "first.csv").read_bytes()
    again = _run(cache, "simulate", "--t1", "0.05", "--out", "fifth.csv", cwd=work)
    assert again["model_traces"] == 0, again


@pytest.mark.slow
def test_progress_segments_are_served_too(tmp_path):
    """`simulate(progress=True)` runs the start and segment programs: kept on disk as well."""
    if not _export.available():
        pytest.skip("jax.export serialization needs flatbuffers")
    cache = tmp_path / "cache"
    a = _run(cache, "library-progress", "0.05", str(tmp_path / "a.npy"), cwd=tmp_path)
    b = _run(cache, "library-progress", "0.05", str(tmp_path / "b.npy"), cwd=tmp_path)
    assert a["model_traces"] > 0 and b["model_traces"] == 0, b
    assert len(_exports(cache)) == 2  # the start program and the segment program
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), np.load(tmp_path / "b.npy"))


# --- the store itself, in this process (small functions) -----------------------------------


def _function(tmp_path, fn, name="f"):
    return _export.ExportedFunction(eqx.filter_jit(fn), tmp_path, name)


def test_changed_source_hash_gives_a_new_key(tmp_path, monkeypatch):
    f = _function(tmp_path, lambda x: x)
    dyn, static = jnp.zeros(3), ("a",)
    leaves, tree = jax.tree.flatten(dyn)
    key, prefix = f.file_key(tree, static, leaves), _export.version_prefix()
    # structure, not numbers: other values give the same key, another shape or static part not
    assert f.file_key(tree, static, [jnp.ones(3)]) == key
    assert f.file_key(tree, static, [jnp.ones(4)]) != key
    assert f.file_key(tree, ("b",), leaves) != key
    monkeypatch.setattr(_export, "_SOURCE_HASH", "0" * 64)
    assert f.file_key(tree, static, leaves) != key
    assert _export.version_prefix() != prefix
    assert f.path(key).name.startswith(_export.version_prefix() + "-")


def test_exported_function_round_trip(tmp_path):
    """A pytree result (a dict of arrays and a string) read back from the file is the traced
    function's, bit for bit; Python numbers are structure (a new export), arrays arguments."""

    def fn(x, scale, tag):
        return {"y": jnp.sin(x) * scale, "tag": tag, "n": jnp.sum(x > 0)}

    x = jnp.linspace(-1.0, 2.0, 7)
    want = fn(x, 3.0, "t")
    first = _function(tmp_path, fn)
    got = first(x, 3.0, "t")
    assert first.loaded is False and got["tag"] == "t"
    second = _function(tmp_path, fn)
    again = second(x + 1.0, 3.0, "t")
    assert second.loaded is True
    np.testing.assert_array_equal(again["y"], fn(x + 1.0, 3.0, "t")["y"])
    np.testing.assert_array_equal(got["y"], want["y"])
    assert int(again["n"]) == int(fn(x + 1.0, 3.0, "t")["n"])
    second(x, 4.0, "t")  # another static number: its own export
    assert second.loaded is False and len(list(tmp_path.glob("*.jaxexport"))) == 2


def test_tracers_and_unkeyable_arguments_are_traced(tmp_path):
    """Under the caller's transformation, or with a static part that has no stable repr
    (a function), the traced function itself is called and nothing is written."""
    f = _function(tmp_path, lambda x, g: g(x) * 2.0)
    x = jnp.arange(3.0)
    np.testing.assert_array_equal(f(x, lambda v: v + 1.0), (x + 1.0) * 2.0)
    assert f.loaded is None and not list(tmp_path.glob("*.jaxexport"))
    h = _function(tmp_path, lambda x: jnp.sum(x**2), "h")
    np.testing.assert_allclose(jax.grad(h)(x), 2.0 * x)
    np.testing.assert_allclose(jax.vmap(h)(x[:, None]), x**2)
    np.testing.assert_allclose(jax.jit(h)(x), 5.0)
    assert not list(tmp_path.glob("*.jaxexport"))
    assert float(h(x)) == 5.0  # outside a transformation: exported
    assert h.loaded is False and len(list(tmp_path.glob("*.jaxexport"))) == 1


def test_committed_and_uncommitted_arguments_share_one_compiled_program(tmp_path):
    """An array from `jnp.asarray` (not committed to a device) and one committed to it (as
    the solver's outputs in identification are) are the same signature of the exported
    program: one compile, not two (identification's first trial point and its later ones
    compiled the Jacobian program twice before)."""
    f = _function(tmp_path, lambda x: jnp.cos(x) * 2.0, "c")
    x = jnp.asarray(np.linspace(0.0, 1.0, 5))
    y = jax.device_put(x + 1.0, jax.devices()[0])
    assert not x.committed and y.committed
    np.testing.assert_array_equal(f(x), jnp.cos(x) * 2.0)
    np.testing.assert_array_equal(f(y), jnp.cos(y) * 2.0)
    (entry,) = [e for e in f._entries.values() if e is not None]
    assert entry.call._cache_size() == 1

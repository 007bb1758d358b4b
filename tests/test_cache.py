"""The persistent compilation cache: with the cache turned on as the README says (an
explicit `enable_compilation_cache()`, `EQX_ON_ERROR=nan` in the environment), a second
process loads the compiled `simulate`, `simulate_batch`, `initial_state`, identification
Jacobian and sweep chunk instead of compiling them (no computation refused for host
callbacks), and the results are the same bits with and without the cache.  Without the
explicit call the library leaves JAX's cache settings alone.

Each run is a fresh Python process (`CHILD` below) with `DDTS_CACHE_DIR` set; JAX's own
cache log says what was written, refused and hit.  Short horizons (0.05 s) and B = 2.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, logging, sys
import numpy as np

records = []


class Grab(logging.Handler):
    def emit(self, record):
        records.append(record.getMessage())


for name in ("jax._src.compiler", "jax._src.compilation_cache"):
    lg = logging.getLogger(name)
    lg.setLevel(logging.DEBUG)
    lg.addHandler(Grab())

import jax

jax.config.update("jax_enable_x64", True)
import ddts_jax as ddts

out_path, which = sys.argv[1], sys.argv[2].split(",")
if sys.argv[4] == "enable":
    ddts.enable_compilation_cache(min_compile_time_s=0.0)
config_before = dict(jax.config.values)
params, command = ddts.load_params(), ddts.load_command()
T = 0.05
results = {}
if "initial_state" in which:
    results["initial_state"] = np.asarray(ddts.initial_state(params, command).to_flat())
if "simulate" in which:
    sol = ddts.simulate(params, command, T)
    results["simulate"] = np.asarray(sol.state.to_flat())
    if "jacobian" in which:  # a log of this run, fitted at the truth
        from ddts_jax.identify import load_log
        from ddts_jax.identify._loss import build_problem, residuals_and_jacobian
        from ddts_jax.io import results_table, write_table
        import equinox as eqx

        cols, data = results_table(sol)
        write_table(sys.argv[3], cols, data)
        problem, _ = build_problem([load_log(sys.argv[3])], params, ["hydraulics.beta_e"],
                                   channels=["l_p"], sigma={"l_p": 1e-5})
        theta = jax.numpy.log(jax.numpy.asarray([float(params.hydraulics.beta_e)]))
        r, J = eqx.filter_jit(residuals_and_jacobian)(theta, problem)
        results["jacobian"] = np.asarray(J)
if "simulate_batch" in which:
    ps = jax.vmap(lambda b: ddts.set_value(params, "hydraulics.beta_e", b))(
        jax.numpy.asarray([6e8, 8e8]))
    results["simulate_batch"] = np.asarray(ddts.simulate_batch(ps, command, T).state.to_flat())
if "sweep" in which:
    from ddts_jax.sweep._chunk import ChunkRunner

    spec = ddts.SweepSpec(params, command, T, {"hydraulics.beta_e": "uniform:6e8:8e8"}, n=2,
                          chunk=2, settle=0.0)
    results["sweep"] = ChunkRunner(spec).run(0)["metrics"]
np.savez(out_path, **results)
print(json.dumps({
    "hits": [m.split("'")[1] for m in records if m.startswith("Persistent compilation cache hit")],
    "written": [m.split()[1] for m in records if m.startswith("Writing ")],
    "refused": [m for m in records if "host callbacks" in m],
    "cache_dir": jax.config.jax_compilation_cache_dir or None,
    "config_changed": sorted(k for k, v in jax.config.values.items()  # (options that
                             if k in config_before and config_before[k] != v),  # JAX adds later)
}))
'''

#: the compiled computation of each entry point (jit names, as in JAX's cache log)
COMPUTATIONS = {
    "initial_state": "jit__initial_state_jit",
    "simulate": "jit__simulate_whole",
    "jacobian": "jit_residuals_and_jacobian",
    "simulate_batch": "jit__batch_whole",
    "sweep": "jit_sweep_chunk",
}
WHICH = ",".join(COMPUTATIONS)


def _run(tmp_path, name, cache_dir, which=WHICH, enable=True):
    env = dict(os.environ, DDTS_CACHE_DIR=str(cache_dir), PYTHONPATH=str(ROOT),
               EQX_ON_ERROR="nan")  # fmt: skip
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = tmp_path / f"{name}.npz"
    proc = subprocess.run([sys.executable, "-c", CHILD, str(out), which, str(tmp_path / "log.csv"),
                           "enable" if enable else "no"],
                          env=env, capture_output=True, text=True, timeout=1800)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    return report, dict(np.load(out))


@pytest.mark.slow
def test_second_process_hits_the_cache_with_the_same_results(tmp_path, library_run):
    cache = tmp_path / "cache"
    first, res1 = _run(tmp_path, "first", cache)
    second, res2 = _run(tmp_path, "second", cache)
    print("first: written", first["written"], "\nsecond: hits", second["hits"])
    assert first["cache_dir"] == str(cache)
    assert first["refused"] == [] and second["refused"] == [], (first["refused"], second["refused"])
    for entry, jit_name in COMPUTATIONS.items():
        assert jit_name in first["written"], (entry, first["written"])
        assert jit_name in second["hits"], (entry, second["hits"])
    # the first process compiles the five (small eager operations it repeats may hit entries
    # it wrote itself: every entry is kept, MIN_COMPILE_TIME_S = 0)
    assert not set(COMPUTATIONS.values()) & set(first["hits"]), first["hits"]
    # loaded executables compute the same bits as freshly compiled ones
    for key in COMPUTATIONS:
        np.testing.assert_array_equal(res1[key], res2[key], err_msg=key)
    # and the same as a process without any cache (the library's default, cache left off:
    # the process of the next test, which runs the same solve)
    off, res0, _ = library_run
    assert off["cache_dir"] is None and off["hits"] == [] and off["written"] == []
    np.testing.assert_array_equal(res0["simulate"], res1["simulate"])
    # DDTS_CACHE_DIR= (empty) turns the cache off even when it is asked for
    code = ("import jax; from ddts_jax.runtime._cache import enable_compilation_cache as e, "
            "compilation_cache_dir as d; print(e(min_compile_time_s=0.0), d())")
    env = dict(os.environ, DDTS_CACHE_DIR="", PYTHONPATH=str(ROOT))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300).stdout.split()  # fmt: skip
    assert out == ["None", "None"], out


@pytest.fixture(scope="module")
def library_run(tmp_path_factory):
    """One process that uses the library without `enable_compilation_cache()` (a cache
    folder named in DDTS_CACHE_DIR): its report and results, and that folder.  Shared by the
    two tests that need a process without any cache (one launch instead of two)."""
    tmp_path = tmp_path_factory.mktemp("library")
    cache = tmp_path / "cache"
    report, results = _run(tmp_path, "library", cache, which="initial_state,simulate",
                           enable=False)  # fmt: skip
    return report, results, cache


def test_the_library_does_not_turn_the_cache_on(library_run):
    report, _, cache = library_run
    assert report["cache_dir"] is None and report["written"] == [], report
    assert report["config_changed"] == [], report["config_changed"]
    assert not cache.exists()


def test_cache_is_not_enabled_over_a_users_own_folder(tmp_path):
    mine = str(tmp_path / "mine")
    code = (f"import jax; jax.config.update('jax_compilation_cache_dir', {mine!r})\n"
            "from ddts_jax.runtime._cache import enable_compilation_cache, compilation_cache_dir\n"
            "enable_compilation_cache(); enable_compilation_cache(min_compile_time_s=0)\n"
            "print(compilation_cache_dir(),"
            " jax.config.jax_persistent_cache_min_compile_time_secs)")
    env = dict(os.environ, DDTS_CACHE_DIR=str(tmp_path / "ours"), PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         timeout=300).stdout.split()  # fmt: skip
    assert out == [str(tmp_path / "mine"), "1.0"]  # the user's folder and JAX's threshold
    assert not (tmp_path / "ours").exists()


def test_sweep_exports_of_other_versions_are_pruned(tmp_path):
    import time

    from ddts_jax.sweep import _export

    prefix = _export.version_prefix()
    stale = tmp_path / "0123456789ab-oldkey.jaxexport"  # another version's export
    stale.write_bytes(b"x")
    mine = []
    for k in range(5):
        path = tmp_path / f"{prefix}-key{k}.jaxexport"
        path.write_bytes(b"y")
        t = time.time() - 100 + k  # key4 the newest
        os.utime(path, (t, t))
        mine.append(path)
    other = tmp_path / "notes.txt"  # not an export: never touched
    other.write_text("keep")
    removed = _export.prune(tmp_path, keep=3)
    assert sorted(removed) == sorted([stale, mine[0], mine[1]])
    assert sorted(tmp_path.iterdir()) == sorted([*mine[2:], other])


def test_a_folder_above_its_bound_is_pruned_least_recently_used_first(tmp_path):
    from ddts_jax.runtime._cache import PRUNE_TO_SHARE, prune

    files = []
    for k in range(10):  # 10 entries of 100 bytes, k = 0 the least recently used
        path = tmp_path / f"jit_f{k}-cache"
        path.write_bytes(b"x" * 100)
        os.utime(path, (1_000_000 + k, 1_000_000 + k))
        files.append(path)
    assert prune(tmp_path, 1000) == []  # at the bound: nothing removed
    removed = prune(tmp_path, 900)
    kept = sorted(p.name for p in tmp_path.iterdir())
    assert sum(p.stat().st_size for p in tmp_path.iterdir()) <= PRUNE_TO_SHARE * 900
    assert sorted(removed) == files[: len(removed)]  # the oldest ones
    assert kept == sorted(p.name for p in files[len(removed):])

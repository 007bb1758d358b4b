"""The benchmark harness (benchmarks/run.py, _harness.py, sections/): the section registry,
the worker-process protocol end to end, and the derived figures and tables of the committed
benchmarks/results.json (written by the run that measured it) recomputed by today's code.
No benchmark is run: the worker here is a plain Python child."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


@pytest.fixture(scope="module")
def bench():
    sys.path.insert(0, str(BENCH))
    try:
        import _harness
        import report
        import run

        yield run, _harness, report
    finally:
        sys.path.remove(str(BENCH))


def test_the_registry_names_one_section_function_per_section(bench):
    run, _, _ = bench
    assert tuple(run.SECTION_FUNCS) == run.SECTIONS
    for name, fn in run.SECTION_FUNCS.items():
        assert fn.__name__ == "section" and fn.__module__ == f"sections.{name}", (name, fn)


def test_the_parent_imports_no_jax(bench):
    """run.py and matched_accuracy.py import their sections without JAX (only workers do)."""
    import subprocess

    code = ("import sys; sys.path.insert(0, sys.argv[1]); import run, matched_accuracy; "
            "print(sorted(m for m in ('jax', 'ddts_jax', 'numba') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code, str(BENCH)], capture_output=True,
                         text=True, timeout=120, check=True).stdout  # fmt: skip
    assert out.strip() == "[]"


def test_a_worker_process_reports_its_results(bench):
    """`run_worker` starts benchmarks/worker.py with a function of a module; here the
    harness's rusage wrapper around a child that prints one RESULT line."""
    _, H, _ = bench
    child = [sys.executable, "-c", "print('progress'); print('RESULT x ' + '{\"a\": [1, 2]}')"]
    res = H.run_worker(H.w_rusage_wrap, {"argv": child}, timeout=120)
    assert res["x"] == {"a": [1, 2]}
    assert res["rusage"]["rc"] == 0 and res["rusage"]["ru_maxrss_children_kib"] > 0
    failing = [sys.executable, "-c", "raise SystemExit(3)"]
    with pytest.raises(RuntimeError, match="exit status 3"):
        H.run_worker(H.w_rusage_wrap, {"argv": failing}, timeout=120)


def test_a_worker_must_be_importable(bench):
    _, H, _ = bench

    def w_local(a):  # a nested function: worker.py could not find it by name
        pass

    w_local.__module__ = "__main__"
    with pytest.raises(ValueError, match="__main__"):
        H.worker_spec(w_local)


def test_the_committed_results_are_derived_and_tabled_as_when_measured(bench):
    """`ratios`, `targets` and the README's table were written by the run that measured
    results.json; today's derive_* and report.markdown give them back."""
    run, _, report = bench
    r = json.loads((BENCH / "results.json").read_text())
    assert json.loads(json.dumps(run.derive_ratios(r))) == r["ratios"]
    assert run.derive_targets(r) == r["targets"]
    readme = (BENCH / "README.md").read_text()
    block = readme[readme.index(report.START) + len(report.START) + 1 : readme.index(report.END)]
    assert report.markdown(r) == block

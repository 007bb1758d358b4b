"""Shared fixtures.  The suite runs in float64 (ddts_jax requires it and does not turn it on
at import); fixtures are session-scoped so that compiled functions are reused across tests
(compile time dominates a JAX test suite)."""

import tomllib
from dataclasses import dataclass
from decimal import Decimal
from pathlib import Path

import jax
import numpy as np
import pytest

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_rank_promotion", "allow")
# start the backend now, with the environment's XLA flags: a `ddts simulate` run in-process
# (`cli.main`) must not turn single-kernel loops on for the tests that follow it in this
# process (XLA reads its flags once; reverse-mode derivatives are wrong under that setting,
# ddts_jax/runtime/_workers.py)
jax.devices()

import ddts_jax  # noqa: E402

DATA = Path(__file__).resolve().parent / "data"  # copies of shared/params files


def _half_unit(printed: str) -> float:
    """Half a unit in the last printed digit: "0.40" -> 0.005, "601" -> 0.5, "8e4" -> 5e3."""
    return 0.5 * 10.0 ** Decimal(printed).as_tuple().exponent


@dataclass(frozen=True)
class Reference:
    """One entry of tests/data/reference_values.toml: the value as printed by its source,
    its unit, the tolerance that precision gives, and where it comes from."""

    name: str
    value: float | np.ndarray
    tolerance: float | np.ndarray
    unit: str
    source: str
    quote: str

    def check(self, got, scale: float = 1.0) -> None:
        """Assert |got / scale - value| <= tolerance (elementwise); `scale` converts the
        code's SI value to the reference's unit (e.g. 1e-3 for m -> mm, 1e6 for Pa -> MPa)."""
        got = np.asarray(got, dtype=float) / scale
        err = np.abs(got - self.value)
        if np.ndim(self.value):  # a printed row: one value per entry (a scalar: any shape)
            assert got.shape == np.shape(self.value), (self.name, got.shape)
        assert np.all(err <= self.tolerance * (1 + 1e-9)), (
            f"{self.name}: got {np.round(got, 6).tolist()} {self.unit}, {self.source} gives "
            f"{np.asarray(self.value).tolist()} +- {np.asarray(self.tolerance).tolist()} "
            f"({self.quote!r})")


def load_references(path: Path = DATA / "reference_values.toml") -> dict[str, Reference]:
    with open(path, "rb") as f:
        table = tomllib.load(f)
    out = {}
    for name, e in table.items():
        printed = e["printed"]
        many = isinstance(printed, list)
        items = printed if many else [printed]
        value = np.array([float(x) for x in items]) if many else float(printed)
        if "tolerance" in e:  # an explicit tolerance (a number, or one per printed value)
            if "why" not in e:
                raise ValueError(f"{path}: [{name}] overrides the tolerance without a 'why'")
            tol = np.asarray(e["tolerance"], dtype=float)
            if tol.ndim and tol.shape != np.shape(value):
                raise ValueError(f"{path}: [{name}] needs one tolerance per printed value")
        else:
            tol = np.array([_half_unit(x) for x in items]) if many else _half_unit(printed)
        out[name] = Reference(name, value, tol, e["unit"], e["source"], e["quote"])
    return out


@pytest.fixture(scope="session")
def ref() -> dict[str, Reference]:
    """The reference values of tests/data/reference_values.toml, by name."""
    return load_references()


@pytest.fixture(scope="session")
def params():
    return ddts_jax.load_params()


@pytest.fixture(scope="session")
def command():
    return ddts_jax.load_command()


@pytest.fixture(scope="session")
def branches_off():
    """The reference facility with the three optional servo elements switched off."""
    return ddts_jax.load_params(DATA / "ddts_branches_off.toml")


@pytest.fixture(scope="session")
def y0(params, command):
    return ddts_jax.initial_state(params, command)


@pytest.fixture
def interrupt_second_chunk(monkeypatch):
    """`run(spec, out)`: run a sweep into `out` with Ctrl-C (KeyboardInterrupt) raised as the
    second chunk starts; asserts the interruption propagates and restores the runner."""
    from ddts_jax.sweep import run_sweep
    from ddts_jax.sweep._chunk import ChunkRunner

    def run(spec, out):
        real_run, calls = ChunkRunner.run, []

        def run_then_interrupt(self, index):  # Ctrl-C in the middle of the second chunk
            calls.append(index)
            if len(calls) == 2:
                raise KeyboardInterrupt
            return real_run(self, index)

        monkeypatch.setattr(ChunkRunner, "run", run_then_interrupt)
        with pytest.raises(KeyboardInterrupt):
            run_sweep(spec, out, progress=False)
        monkeypatch.undo()

    return run


_TRACE_COUNTING_CHILD = r"""
import importlib, json, sys
from ddts_jax.cli import main, own_process_settings
own_process_settings(True)  # as the `ddts` process sets itself up, before JAX is imported
module = importlib.import_module(sys.argv[1])
traces = []
field = getattr(module, sys.argv[2])
setattr(module, sys.argv[2], lambda *a: traces.append(1) or field(*a))  # called only while tracing
code = main(sys.argv[3:])
print("RESULT " + json.dumps({"rc": code, "traces": len(traces)}))
"""


@pytest.fixture
def ddts_child():
    """`run(cache, cwd, module, name, *argv)`: `ddts ARGV` in a fresh process on the cache
    folder `cache`, counting the calls of `module.name` (a model function, called only while
    JAX traces a program); returns {"rc": exit status, "traces": that count}."""
    import json
    import os
    import subprocess
    import sys

    def run(cache: Path, cwd: Path, module: str, name: str, *argv: str) -> dict:
        root = Path(__file__).resolve().parent.parent
        env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "EQX_ON_ERROR")}
        env.update(DDTS_CACHE_DIR=str(cache), PYTHONPATH=str(root))
        p = subprocess.run([sys.executable, "-c", _TRACE_COUNTING_CHILD, module, name, *argv],
                           env=env, cwd=cwd, capture_output=True, text=True,
                           timeout=900)  # fmt: skip
        assert p.returncode == 0, p.stderr[-3000:]
        lines = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
        return json.loads(lines[-1][len("RESULT "):])

    return run

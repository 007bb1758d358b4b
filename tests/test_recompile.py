"""One compiled program per kind of question (issue 20): after one `simulate`, another end
time, start time, output rate, tolerance, parameter value or command value runs the same
compiled solve; only structure compiles again (the padded size of the output grid,
`_segments.bucket`; the solver).  The same for `simulate_batch` and for `ddts simulate`
called twice in one process.

Compiles are counted with JAX's monitoring event '/jax/core/compile/backend_compile_duration'
(sent once for every program XLA compiles or loads from the persistent cache, that is for
every miss of the in-memory cache; its `fun_name` names the program), with
`jax_explain_cache_misses` on so that a failure shows JAX's explanation of each miss.
Short horizons (tens of ms); each test warms its program first.
"""

from __future__ import annotations

import contextlib
import logging

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax import monitoring

import ddts_jax
from ddts_jax import cli
from ddts_jax.solving import _segments

SOLVE = "jit(_simulate_whole)"
BATCH = "jit(_batch_whole)"
T = 0.02


@contextlib.contextmanager
def compiled():
    """The programs compiled inside the block: a list of (fun_name, explanations so far)."""
    names: list[str] = []
    explained: list[str] = []

    def listener(event, duration, **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            names.append(kwargs.get("fun_name"))

    class Grab(logging.Handler):
        def emit(self, record):
            if "CACHE MISS" in record.getMessage():
                explained.append(record.getMessage())

    grab = Grab(level=logging.WARNING)
    logger = logging.getLogger("jax")
    old = jax.config.jax_explain_cache_misses
    jax.config.update("jax_explain_cache_misses", True)
    logger.addHandler(grab)
    monitoring.register_event_duration_secs_listener(listener)
    record = Compiled(names, explained)
    try:
        yield record
    finally:
        monitoring.unregister_event_duration_listener(listener)
        logger.removeHandler(grab)
        jax.config.update("jax_explain_cache_misses", old)


class Compiled:
    def __init__(self, names, explained):
        self.names, self.explained = names, explained

    def count(self, name: str) -> int:
        return sum(n == name for n in self.names)

    def why(self) -> str:
        return f"compiled {self.names}; JAX: " + "\n".join(self.explained[-5:])


def test_small_changes_reuse_the_compiled_solve(params, command):
    base = ddts_jax.simulate(params, command, T)  # warm (compiles on a fresh process)
    faster = eqx.tree_at(lambda c: c.delta, command, command.delta * 1.5)
    changes = {
        "t1": dict(t1=0.035),
        "t0": dict(t0=0.01, t1=0.04),
        "rate": dict(t1=T, rate=500.0),
        "rate off the grid": dict(t1=0.0333, rate=300.0),
        "rtol": dict(t1=T, rtol=1e-7),
        "atol": dict(t1=T, atol=1e-5),
        "beta_e": dict(t1=T, params=ddts_jax.set_value(params, "hydraulics.beta_e", 7.5e8)),
        "command amplitude": dict(t1=T, command=faster),
    }
    results = {}
    with compiled() as c:
        for name, kw in changes.items():
            kw = {"params": params, "command": command, **kw}
            results[name] = ddts_jax.simulate(kw.pop("params"), kw.pop("command"), kw.pop("t1"),
                                              **kw)  # fmt: skip
    assert c.names == [], c.why()  # not even an eager operation for a new output length
    # and the answers are those of the question asked
    n = {name: len(r.t) for name, r in results.items()}
    assert n["t1"] == 36 and n["t0"] == 31 and n["rate"] == 11 and n["rate off the grid"] == 11
    np.testing.assert_allclose(np.asarray(results["t0"].t)[[0, -1]], [0.01, 0.04])
    assert float(results["rate off the grid"].t[-1]) == 0.0333
    # the same trajectory up to T (the last sample of `base` ends a step, this one does not)
    dl = np.abs(np.asarray(results["t1"].l_p)[: len(base.t)] - np.asarray(base.l_p)).max()
    assert dl < 1e-8
    assert int(results["rtol"].stats["num_steps"]) > int(base.stats["num_steps"])
    for name in ("beta_e", "command amplitude", "atol"):
        assert not np.array_equal(np.asarray(results[name].dp), np.asarray(base.dp)), name
    np.testing.assert_allclose(np.asarray(results["command amplitude"].cmd_pose),
                               np.asarray(base.cmd_pose - command.x0) * 1.5 + command.x0,
                               atol=1e-15)  # fmt: skip


def test_a_new_grid_size_or_solver_compiles_once(params, command, monkeypatch):
    """The counter sees structure: 21 and 51 samples share a program (the default bucket's,
    which the tests before have compiled); with 64-sample buckets 71 samples need the next
    bucket (one compile), and 101 samples share that one; a new solver compiles."""
    with compiled() as c:
        ddts_jax.simulate(params, command, 0.02)
        ddts_jax.simulate(params, command, 0.05)
    assert c.count(SOLVE) <= 1, c.why()  # 0 when this program is already compiled
    monkeypatch.setattr(_segments, "MIN_BUCKET", 64)
    with compiled() as c:
        ddts_jax.simulate(params, command, 0.07)
        ddts_jax.simulate(params, command, 0.1, rate=1000.0)
    assert c.count(SOLVE) == 1, c.why()
    with compiled() as c:  # the 128-sample bucket of the block above, another solver
        ddts_jax.simulate(params, command, 0.07, solver=diffrax.Bosh3())
    assert c.count(SOLVE) == 1, c.why()


def test_simulate_batch_reuses_its_compiled_solve(params, command):
    ps = jax.vmap(lambda b: ddts_jax.set_value(params, "hydraulics.beta_e", b))(
        jnp.asarray([6e8, 8e8]))
    ddts_jax.simulate_batch(ps, command, T)
    qs = jax.vmap(lambda b: ddts_jax.set_value(params, "hydraulics.beta_e", b))(
        jnp.asarray([6.5e8, 9e8]))
    with compiled() as c:
        a = ddts_jax.simulate_batch(ps, command, 0.03)
        b = ddts_jax.simulate_batch(qs, command, T, rate=500.0, rtol=1e-7)
    assert c.names == [], c.why()
    assert a.t.shape == (2, 31) and a.l_p.shape == (2, 31, 6) and b.t.shape == (2, 11)
    np.testing.assert_array_equal(np.asarray(a.status), [0, 0])


def test_cli_simulate_with_another_end_time_compiles_nothing(tmp_path, capsys):
    assert cli.main(["simulate", "--t1", "0.1", "--out", str(tmp_path / "a.csv")]) == 0
    with compiled() as c:
        assert cli.main(["simulate", "--t1", "0.2", "--out", str(tmp_path / "b.csv")]) == 0
        assert cli.main(["simulate", "--t1", "0.2", "--rate", "500",
                         "--out", str(tmp_path / "c.csv")]) == 0  # fmt: skip
    assert c.count(SOLVE) == 0, c.why()
    print("ddts simulate --t1 0.2 compiled", c.names)
    rows = [len((tmp_path / f).read_text().splitlines()) - 1 for f in ("a.csv", "b.csv", "c.csv")]
    assert rows == [101, 201, 101]


@pytest.mark.parametrize("n, size", [(1, 4096), (101, 4096), (4096, 4096), (4097, 8192),
                                     (10001, 16384)])  # fmt: skip
def test_bucket_sizes(n, size):
    assert _segments.bucket(n) == size

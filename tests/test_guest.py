"""A library is a guest (issue 19): a program that imports and uses ddts_jax (simulate,
simulate_batch, fixed_step_batch, a sweep with worker processes) has the same environment
(`XLA_FLAGS` included), JAX configuration, equinox error mode and CPU affinity afterwards, and
its own `eqx.error_if` checks still raise."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

CHILD = r'''
import json, os, sys
import jax
jax.config.update("jax_enable_x64", True)
import equinox as eqx
from equinox import _errors  # read only: the mode a library must not change
import jax.numpy as jnp

env0, config0 = dict(os.environ), dict(jax.config.values)
mode0, cores0 = _errors.EQX_ON_ERROR, sorted(os.sched_getaffinity(0))

import ddts_jax as d

p, c = d.load_params(), d.load_command()
d.simulate(p, c, 0.05)
pb = jax.vmap(lambda b: d.set_value(p, "hydraulics.beta_e", b))(jnp.asarray([6e8, 8e8]))
d.simulate_batch(pb, c, 0.05)
d.fixed_step_batch(pb, c, 0.05, 0.004)
spec = d.SweepSpec(p, c, 0.05, {"hydraulics.beta_e": "uniform:6e8:8e8"}, n=4, chunk=2,
                   settle=0.0)
rows = d.run_sweep(spec, workers=2, progress=False)
assert rows.num_rows == 4

raised = False
try:
    jax.jit(lambda x: eqx.error_if(x, x > 0, "user check"))(jnp.ones(()))
except Exception as err:  # noqa: BLE001
    raised = "user check" in str(err)
print(json.dumps({
    "env": sorted(k for k in set(env0) | set(os.environ) if env0.get(k) != os.environ.get(k)),
    "config": sorted(k for k in config0 if config0[k] != jax.config.values[k]),
    "mode": [mode0, _errors.EQX_ON_ERROR],
    "cores": [cores0, sorted(os.sched_getaffinity(0))],
    "raised": raised,
}))
'''


@pytest.mark.slow
def test_using_the_library_changes_nothing_of_the_program(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("EQX_ON_ERROR", "DDTS_CACHE_DIR")}
    env.update(PYTHONPATH=str(ROOT), XLA_FLAGS="--xla_cpu_enable_fast_math=false",
               DDTS_CACHE_DIR=str(tmp_path / "cache"))  # fmt: skip
    proc = subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True,
                          text=True, timeout=1200, cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["env"] == [] and report["config"] == [], report
    assert report["mode"][0] == report["mode"][1] == "raise", report
    assert report["cores"][0] == report["cores"][1], report
    assert report["raised"], report
    assert not (tmp_path / "cache").exists()  # no cache unless the program asks for one

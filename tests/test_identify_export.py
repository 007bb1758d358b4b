"""Identification's solve programs kept on disk (`identify/_lm.py`, issue 20): a later
`ddts identify` with logs of the same structure (columns, length, rate, fitted keys) loads
the residual and Jacobian programs instead of tracing the model (a warm six-key fit of a
10 s log spent 17.6 s of its 33.9 s tracing before: benchmarks/latency_split_identify_*.json).
"""

from __future__ import annotations

import numpy as np
import pytest

import ddts_jax as ddts
from ddts_jax.identify import _lm
from ddts_jax.io import save_results

T1, RATE = 0.5, 200.0
KEYS = ("hydraulics.beta_e", "friction.F_f")

def test_a_later_fit_loads_the_exported_programs(params, command, tmp_path, ddts_child):
    """Two `ddts identify` processes on one cache folder, from two different starts: the
    first traces and exports the residual and Jacobian programs, the second loads them and
    traces nothing of the model; both fits converge to the facility the log came from."""
    from ddts_jax.runtime import _export

    if not _export.available():
        pytest.skip("jax.export serialization needs flatbuffers")
    t = np.arange(int(T1 * RATE) + 1) / RATE
    table = ddts.TableCommand.from_samples(t, np.stack([np.asarray(command.pose(x)) for x in t]))
    save_results(ddts.simulate(params, table, T1, rate=RATE), tmp_path / "log.csv")
    cache, truth = tmp_path / "cache", [float(ddts.get_value(params, k)) for k in KEYS]
    for name, factor in (("a", 1.05), ("b", 0.93)):
        start = params
        for k in KEYS:
            start = ddts.set_value(start, k, float(ddts.get_value(params, k)) * factor)
        ddts.save_params(start, tmp_path / f"init_{name}.toml")
    def _child(cache, cwd, *argv):
        return ddts_child(cache, cwd, "ddts_jax.solving._simulate", "scaled_field", *argv)

    argv = ["identify", "--log", "log.csv", "--fit", ",".join(KEYS), "--channels", "l_p,dp",
            "--max-iter", "30"]  # fmt: skip
    first = _child(cache, tmp_path, *argv, "--params", "init_a.toml", "--out", "fit_a.toml")
    assert first["rc"] == 0 and first["traces"] > 0, first
    folder = cache / _lm.EXPORT_FOLDER
    names = sorted(p.name for p in folder.glob("*.jaxexport"))
    assert len(names) == 2, names  # the trial residuals and the Jacobians
    second = _child(cache, tmp_path, *argv, "--params", "init_b.toml", "--out", "fit_b.toml")
    assert second == {"rc": 0, "traces": 0}, second
    assert sorted(p.name for p in folder.glob("*.jaxexport")) == names
    for name in ("a", "b"):
        fitted = ddts.load_params(tmp_path / f"fit_{name}.toml")
        got = [float(ddts.get_value(fitted, k)) for k in KEYS]
        np.testing.assert_allclose(got, truth, rtol=1e-5)

"""The linearisation as one compiled program, kept on disk (`analysis/_linearize.py`, issue 20).

`ddts modes` and `ddts freqresp --method linear` used to run a few dozen JAX operations one
by one around two small jitted functions; each was a program of its own, traced, lowered and
looked up in the compilation cache in every process (91 traces in a warm `ddts modes`:
benchmarks/latency_split_linear_before.json).  Now the operating point is one program: a
small change (another --t0, another facility value) does not trace it again, and a later
process loads it from its export.
"""

from __future__ import annotations

import numpy as np
import pytest

import ddts_jax as ddts
import ddts_jax.analysis._linearize as lin
from ddts_jax.analysis import linearize
from ddts_jax.model._params import set_value


def test_other_values_reuse_the_traced_program(monkeypatch):
    """Another t0 and another beta_e: the vector field is traced for the first
    linearisation only, and the answers differ as they should (the Jacobian's pressure
    rows scale with beta_e)."""
    import equinox as eqx

    traces = []
    field = lin.vector_field
    monkeypatch.setattr(lin, "vector_field", lambda *a: traces.append(1) or field(*a))
    # a fresh jitted program: nothing traced yet (equinox caches a traced program per
    # Python function, so a new function, not `_operating_point_fn` itself, which another
    # test in this process may have traced) and no export read from a cache folder
    def fresh(*args):
        return lin._operating_point_fn(*args)

    monkeypatch.setattr(lin, "_operating_point_program", eqx.filter_jit(fresh))
    params, command = ddts.load_params(), ddts.load_command()
    first = linearize(params, command, 0.0)
    n_first = len(traces)
    assert n_first > 0
    second = linearize(set_value(params, "hydraulics.beta_e", 2 * float(params.hydraulics.beta_e)),
                       command, 0.25)  # fmt: skip
    assert len(traces) == n_first, "another t0 and beta_e traced the linearisation again"
    assert not np.allclose(first.A, second.A)
    assert first.A.shape == second.A.shape


def test_a_later_process_loads_the_exported_linearisation(tmp_path, ddts_child):
    """`ddts modes` twice on one cache folder, the second at another --t0: the first traces
    and exports the operating-point program, the second loads it and traces nothing of the
    model; then `ddts freqresp --method linear` loads the same program.  The second modes
    table equals a linearisation computed here, in this process, without the export."""
    from ddts_jax.runtime import _export

    if not _export.available():
        pytest.skip("jax.export serialization needs flatbuffers")
    cache = tmp_path / "cache"

    def _child(cache, cwd, *argv):
        return ddts_child(cache, cwd, "ddts_jax.analysis._linearize", "vector_field", *argv)

    first = _child(cache, tmp_path, "modes", "--out", "a.csv")
    assert first["rc"] == 0 and first["traces"] > 0, first
    folder = cache / lin.EXPORT_FOLDER
    names = sorted(p.name for p in folder.glob("*.jaxexport"))
    assert len(names) == 3, names  # commanded pose, leg lengths, operating point
    second = _child(cache, tmp_path, "modes", "--t0", "0.3", "--out", "b.csv")
    assert second == {"rc": 0, "traces": 0}, second
    third = _child(cache, tmp_path, "freqresp", "--axis", "x_I", "--amplitude", "1e-3",
                   "--method", "linear", "--n", "5", "--out", "c.csv")  # fmt: skip
    assert third == {"rc": 0, "traces": 0}, third
    assert sorted(p.name for p in folder.glob("*.jaxexport")) == names

    b = np.genfromtxt(tmp_path / "b.csv", delimiter=",", names=True, dtype=None,
                      encoding="utf-8")  # fmt: skip
    rows = ddts.analysis.modes(linearize(ddts.load_params(), ddts.load_command(), 0.3))
    here = np.array(sorted(m.frequency_hz for m in rows))
    np.testing.assert_allclose(np.sort(b["frequency_hz"]), here, rtol=1e-9)

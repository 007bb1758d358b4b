"""The independent NumPy port (benchmarks/baselines, written from the model notes without
reading ddts_jax) against the JAX vector field, at random states, for every code path.

Metric: per state block (model-notes section 1) max|a - b| / max|a|; near rest several
derivatives come from heavy cancellation, so a per-component relative test would measure
round-off, not agreement.
"""

import sys
from pathlib import Path

import jax
import numpy as np
import pytest

import ddts_jax as d
from ddts_jax.model._state import LAYOUT

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks" / "baselines"))
import numpy_model as npm  # noqa: E402

DATA_PKG = ROOT / "ddts_jax" / "data"
DATA = Path(__file__).resolve().parent / "data"

CASES = {
    "reference": ("ddts_jax/data/ddts_reference.toml", "ddts_jax/data/command_sine.toml", {}),
    "branches_off": ("tests/data/ddts_branches_off.toml", "ddts_jax/data/command_sine.toml", {}),
    "constant_velocity": (
        "ddts_jax/data/ddts_reference.toml", "tests/data/command_constant_velocity.toml", {}),
    "bending_off": ("ddts_jax/data/ddts_reference.toml", "ddts_jax/data/command_sine.toml",
                    {"bending = true": "bending = false"}),
    "seed_literal_hp": ("ddts_jax/data/ddts_reference.toml", "ddts_jax/data/command_sine.toml",
                        {'hp_form = "consistent"': 'hp_form = "seed_literal"'}),
    "rate_feedback": ("ddts_jax/data/ddts_reference.toml", "ddts_jax/data/command_sine.toml",
                      {"K_r   = 0.0 ": "K_r   = 0.05"}),
}  # fmt: skip


def _files(tmp_path, name):
    fac, cmd, edits = CASES[name]
    text = (ROOT / fac).read_text()
    for old, new in edits.items():
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path, ROOT / cmd


def _blocks(v):
    out, i = {}, 0
    for name, width, _ in LAYOUT:
        out[name] = v[..., i : i + width]
        i += width
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_numpy_port_equals_jax_vector_field(tmp_path, name):
    fac, cmd = _files(tmp_path, name)
    params, command = d.load_params(fac), d.load_command(cmd)
    P, C = npm.load_facility(fac), npm.load_command(cmd)
    rng = np.random.default_rng(1234)
    y_rest = np.asarray(d.initial_state(params, command).to_flat())
    scale = np.asarray(d.State.typical_scale().to_flat())
    f = jax.jit(lambda t, y: d.vector_field(t, d.State.from_flat(y), (params, command)).to_flat())
    for _ in range(10):
        y = y_rest + 0.3 * scale * rng.standard_normal(90)
        t = float(rng.uniform(0, 3))
        a = np.asarray(f(t, y))
        b = npm.vector_field(t, y, P, C)
        for block, (ab, bb) in zip(_blocks(a), zip(_blocks(a).values(), _blocks(b).values())):
            ref = np.max(np.abs(bb))
            if ref == 0.0:
                assert np.all(ab == 0.0), block
            else:
                assert np.max(np.abs(ab - bb)) <= 1e-10 * ref, (block, ab, bb)


def test_rest_states_agree():
    params, command = d.load_params(), d.load_command()
    P = npm.load_facility(DATA_PKG / "ddts_reference.toml")
    C = npm.load_command(DATA_PKG / "command_sine.toml")
    for mode in ("equilibrium", "command_pose"):
        a = np.asarray(d.initial_state(params, command, mode=mode).to_flat())
        b = npm.rest_state(P, C, mode=mode)
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12 * np.abs(b).max())

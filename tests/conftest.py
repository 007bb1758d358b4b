"""Shared fixtures.  Importing ddts_jax enables float64; fixtures are session-scoped so that
compiled functions are reused across tests (compile time dominates a JAX test suite)."""

from pathlib import Path

import jax
import pytest

import ddts_jax

jax.config.update("jax_enable_x64", True)  # the model needs float64 (not an import side effect)
jax.config.update("jax_numpy_rank_promotion", "allow")

DATA = Path(__file__).resolve().parent / "data"  # copies of shared/params files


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

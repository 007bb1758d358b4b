"""Shared fixtures.  Importing ddts_jax enables float64; fixtures are session-scoped so that
compiled functions are reused across tests (compile time dominates a JAX test suite)."""

from pathlib import Path

import jax
import pytest

import ddts_jax

jax.config.update("jax_numpy_rank_promotion", "allow")

REPO = Path(__file__).resolve().parents[1]
SHARED_PARAMS = REPO.parent / "shared" / "params"


@pytest.fixture(scope="session")
def params():
    return ddts_jax.load_params()


@pytest.fixture(scope="session")
def command():
    return ddts_jax.load_command()


@pytest.fixture(scope="session")
def branches_off_path():
    """The shared branches-off facility (skips when ../shared is not beside the repo)."""
    path = SHARED_PARAMS / "ddts_branches_off.toml"
    if not path.exists():
        pytest.skip("../shared/params not available")
    return path


@pytest.fixture(scope="session")
def y0(params, command):
    return ddts_jax.initial_state(params, command)

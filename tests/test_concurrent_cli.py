"""Concurrency (issue 19): four `ddts simulate` processes started at once on an empty
compilation cache all succeed and write the same samples (the cache's writes and evictions
are locked by JAX; our files are written atomically)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_four_simulate_processes_on_an_empty_cache(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "EQX_ON_ERROR")}
    env.update(PYTHONPATH=str(ROOT), DDTS_CACHE_DIR=str(tmp_path / "cache"))
    procs = [subprocess.Popen([sys.executable, "-m", "ddts_jax", "simulate", "--t1", "0.05",
                               "--rate", "200", "--out", str(tmp_path / f"run{k}.csv")],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True)  # fmt: skip
             for k in range(4)]
    for k, p in enumerate(procs):
        out, err = p.communicate(timeout=1200)
        assert p.returncode == 0, (k, err[-2000:])
    texts = [(tmp_path / f"run{k}.csv").read_text() for k in range(4)]
    assert len(texts[0].splitlines()) == 12  # header + 11 samples
    assert all(t == texts[0] for t in texts[1:])
    assert any((tmp_path / "cache").rglob("*"))  # the cache was written meanwhile

"""How benchmarks/latency.py's six-key fit ends (issue 20, "the six-key 10 s recipe"): every
Levenberg-Marquardt iteration's current loss, trial loss, whether the trial was accepted,
the Gauss-Newton decrease promised at an accepted point and the trust region's step size,
with `identify`'s verdict (`stopped`, `converged`).

The log and start are latency.py's recipe (`make_identify_inputs`: a 10 s, 1 kHz
`ddts simulate` log of the reference facility, six keys 10 % off, channels l_p and dp).

    python benchmarks/identify_stall.py [--out benchmarks/identify_stall.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE / "identify_stall.json")
    args = ap.parse_args()
    from latency import SIX_KEYS, make_identify_inputs

    work = Path(tempfile.mkdtemp(prefix="ddts_stall_"))
    env = {**os.environ, "DDTS_CACHE_DIR": str(work / "cache")}
    make_identify_inputs(work, env)
    os.environ["EQX_ON_ERROR"] = "nan"  # as the `ddts` command (before equinox is imported)
    import jax
    import numpy as np

    jax.config.update("jax_enable_x64", True)
    import ddts_jax as ddts
    from ddts_jax.identify import _lm, identify, load_log

    rows = []
    step = _lm._lm_step

    def spy(solver, ys, states, done, r, J, status, t_end):
        out = step(solver, ys, states, done, r, J, status, t_end)
        trial = jax.tree.map(np.asarray, out[-1])
        rows.append({
            "loss": 0.5 * float(np.sum(np.asarray(states.f_info.residual[0]) ** 2)),
            "trial_loss": float(trial["loss"][0]), "accepted": bool(trial["accepted"][0]),
            "promised": float(trial["promised"][0]),
            "step_size": float(np.asarray(states.search_state.step_size)[0])})  # fmt: skip
        return out

    _lm._lm_step = spy
    log = load_log(work / "log.csv")
    res = identify([log], ddts.load_params(work / "init.toml"), SIX_KEYS,
                   channels=["l_p", "dp"], max_iter=30)  # fmt: skip
    out = {
        "command": "python benchmarks/identify_stall.py",
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], cwd=HERE, capture_output=True,
                                 text=True).stdout.strip(),  # fmt: skip
        "keys": list(SIX_KEYS), "iterations": res.iterations, "converged": res.converged,
        "stopped": res.stopped, "residual_variance_factor": res.report().get(
            "residual_variance_factor"), "per_iteration": rows,
        "estimate": [float(x) for x in res.estimate],
        "std_error": [float(x) for x in res.std_error],
    }  # fmt: skip
    args.out.write_text(json.dumps(out, indent=1) + "\n")
    for k, row in enumerate(rows, 1):
        print(f"{k:3d} loss {row['loss']:.6e} trial {row['trial_loss']:.6e} "
              f"{'accepted' if row['accepted'] else 'rejected'} promised {row['promised']:.4g} "
              f"step {row['step_size']:.3g}")  # fmt: skip
    print(res.stopped, "| converged:", res.converged)


if __name__ == "__main__":
    main()

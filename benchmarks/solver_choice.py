"""Choose the default solver and tolerance of `simulate` by measurement.

For 10 s of the default sine command on the reference facility: each candidate's worst leg
length error against a tight reference (Dopri8, rtol 1e-12), its steps and its wall time
after compilation (median of repeats); adaptive solvers at several rtol, and fixed-step
Tsit5 at several dt (`fixed_step_rows`: accuracy and the step where it goes unstable).
Writes benchmarks/solver_choice.json with the commit it ran on (and whether the working tree
had uncommitted changes), the library versions, the device and the load average of the
machine (wall times are only comparable within one file).

Every candidate uses `simulate`'s step-size controller: diffrax `PIDController` with its
default coefficients (pcoeff = 0, icoeff = 1, dcoeff = 0), i.e. an integral (I) controller.
"""

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import diffrax
import jax
import numpy as np

import ddts_jax as d

T1 = 10.0
REPEATS = 3


#: fixed steps of Tsit5 (`simulate(..., dt=)`), s: where it is accurate and where it goes unstable
FIXED_DT = (2e-3, 4e-3, 5e-3, 6e-3)


def run(params, command, solver, rtol, dt=None):
    sol = d.simulate(params, command, T1, solver=solver, rtol=rtol, dt=dt, throw=False)
    jax.block_until_ready(sol.l_p)
    times = []
    for _ in range(REPEATS):
        t = time.perf_counter()
        sol = d.simulate(params, command, T1, solver=solver, rtol=rtol, dt=dt, throw=False)
        jax.block_until_ready(sol.l_p)
        times.append(time.perf_counter() - t)
    return sol, statistics.median(times)


def _git(*args: str) -> str:
    root = Path(__file__).resolve().parent
    try:
        return subprocess.run(
            ["git", *args], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def environment() -> dict:
    """Where and on what the numbers were measured."""
    status = _git("status", "--porcelain", "--untracked-files=no")
    return {
        "commit": _git("rev-parse", "HEAD"),
        "dirty": status not in ("", "unknown"),
        "jax": jax.__version__,
        "diffrax": diffrax.__version__,
        "device": str(jax.devices()[0]),
        "cpu_count": os.cpu_count(),
        "load_average_at_start": os.getloadavg(),
        "machine": platform.platform(),
        "step_size_controller": "diffrax.PIDController(rtol, atol) with default coefficients "
        "(pcoeff=0, icoeff=1, dcoeff=0): an integral controller",
    }


def main():
    env = environment()
    params, command = d.load_params(), d.load_command()
    ref, _ = run(params, command, diffrax.Dopri8(), 1e-12)
    ref_lp = np.asarray(ref.l_p)
    rows = []
    for name, solver in [
        ("Tsit5", diffrax.Tsit5()),
        ("Dopri5", diffrax.Dopri5()),
        ("Dopri8", diffrax.Dopri8()),
        ("Bosh3", diffrax.Bosh3()),
    ]:
        for rtol in (1e-5, 1e-6, 1e-7, 1e-8):
            sol, wall = run(params, command, solver, rtol)
            err = float(np.max(np.abs(np.asarray(sol.l_p) - ref_lp)))
            row = dict(
                solver=name,
                rtol=rtol,
                max_leg_error_m=err,
                steps=int(sol.stats["num_steps"]),
                rejected=int(sol.stats["num_rejected_steps"]),
                wall_s=wall,
            )
            rows.append(row)
            print(
                f"{name:7s} rtol={rtol:.0e}  leg err {err:.2e} m  steps {row['steps']:6d} "
                f"(rej {row['rejected']:4d})  wall {wall * 1e3:8.1f} ms",
                flush=True,
            )
    fixed = []
    for dt in FIXED_DT:
        sol, wall = run(params, command, diffrax.Tsit5(), 1e-6, dt=dt)
        lp = np.asarray(sol.l_p)
        # None: the solve went unstable (non-finite samples, `status` says when)
        err = float(np.max(np.abs(lp - ref_lp))) if np.all(np.isfinite(lp)) else None
        row = dict(
            solver="Tsit5",
            dt=dt,
            status=sol.reason(),
            max_leg_error_m=err,
            steps=int(sol.stats["num_steps"]),
            wall_s=wall,
        )
        fixed.append(row)
        print(
            f"Tsit5   dt={dt * 1e3:.0f} ms  {row['status']:24s} leg err "
            f"{'n/a (not finite)' if err is None else f'{err:.2e} m'}  "
            f"steps {row['steps']:6d}  wall {wall * 1e3:8.1f} ms",
            flush=True,
        )
    out = Path(__file__).with_name("solver_choice.json")
    out.write_text(
        json.dumps(
            {
                "t1": T1,
                "reference": "Dopri8 rtol 1e-12",
                **env,
                "load_average_at_end": os.getloadavg(),
                "rows": rows,
                "fixed_step_rows": fixed,
            },
            indent=1,
        )
        + "\n"
    )


if __name__ == "__main__":
    main()

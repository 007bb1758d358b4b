"""Experiment 8: does treating the linear servo chain implicitly buy a larger step at matched
accuracy?  (Issue 21, "a larger stable step where accuracy allows".)

The fixed Tsit5 step of `fixed_step_batch` for 1e-6 m over 10 s is 5.5 ms, and it is set by
stability: the fastest closed-loop poles belong to the servo electronics (position filter,
pressure feedback, lead-lag, valve), a linear, constant-coefficient system per leg.  Here
that part is split off as the implicit term of diffrax's IMEX Runge-Kutta solvers (`KenCarp3`,
`KenCarp4`, `KenCarp5`, `MultiTerm(explicit, implicit)`):

- implicit: L Y, with L the servo-on-servo block (states x_s ... Qdot0, 42 of the 90) of
  the Jacobian of the scaled vector field at the initial state;
- explicit: f(t, Y) - L Y (the table, bending and hydraulics, and the servo chain's inputs).

The script first checks that the block is constant (the Jacobian block at a state 1 s later
equals it), then, for each solver and fixed step dt (one compiled program per solver, dt
traced), the worst leg-length error over `--t1` s at 100 Hz against diffrax `Dopri8` at
rtol 1e-12, whether the solve stayed finite, and the wall of one compiled call on one
member; explicit Tsit5 in the same `diffeqsolve` setting and `fixed_step_batch` (Tsit5, the
library's fixed-step loop) at their 1e-6 m step are the yardsticks.  Writes
`experiments/exp8_imex_servo.json`.  Run pinned to one core for the walls:

    taskset -c 1 python experiments/exp8_imex_servo.py [--t1 10] [--dts 4,5.5,8,11,16]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optimistix as optx  # noqa: E402

import ddts_jax  # noqa: E402
from ddts_jax.model._state import LAYOUT, State  # noqa: E402
from ddts_jax.model._vector_field import vector_field  # noqa: E402
from ddts_jax.solving._channels import leg_lengths  # noqa: E402

HERE = Path(__file__).resolve().parent
SERVO = ("x_s", "xdot_s", "a0", "a1", "e", "Q0", "Qdot0")


def servo_index() -> np.ndarray:
    """Flat indices of the servo-chain states."""
    out, i = [], 0
    for name, width, _ in LAYOUT:
        if name in SERVO:
            out += list(range(i, i + width))
        i += width
    return np.asarray(out)


def wall(fn, *args, repeats: int = 3) -> float:
    jax.block_until_ready(fn(*args))
    best = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best.append(time.perf_counter() - t)
    return float(min(best))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--t1", type=float, default=10.0)
    ap.add_argument("--dts", default="4,5.5,8,11,16", help="fixed steps, ms")
    ap.add_argument("--solvers", default="KenCarp3,KenCarp4,KenCarp5")
    ap.add_argument("--out", type=Path, default=HERE / "exp8_imex_servo.json")
    a = ap.parse_args()
    params, command = ddts_jax.load_params(), ddts_jax.load_command()
    scale = State.typical_scale().to_flat()

    def f(t, Y, args):
        return vector_field(t, State.from_flat(Y * scale), (params, command)).to_flat() / scale

    Y0 = ddts_jax.initial_state(params, command, 0.0).to_flat() / scale
    idx = servo_index()
    J0 = jax.jit(jax.jacfwd(lambda Y: f(0.0, Y, None)))(Y0)
    L = jnp.zeros((Y0.size, Y0.size)).at[np.ix_(idx, idx)].set(J0[np.ix_(idx, idx)])
    ts = jnp.asarray(np.round(np.arange(0.0, a.t1 + 1e-9, 0.01), 12))

    def legs(ys):
        return jax.vmap(lambda y: leg_lengths(params, State.from_flat(y * scale)))(ys)

    # the reference, and the block at a later state (constant coefficients?)
    ref_sol = ddts_jax.simulate(params, command, a.t1, rate=100.0, solver=diffrax.Dopri8(),
                                rtol=1e-12, max_steps=2_000_000)  # fmt: skip
    l_ref = np.asarray(ref_sol.l_p)
    if l_ref.shape[0] != ts.shape[0] or not np.allclose(np.asarray(ref_sol.t), ts, atol=1e-9):
        raise SystemExit("the reference's output times are not the 100 Hz grid")
    k1 = int(np.argmin(np.abs(np.asarray(ref_sol.t) - 1.0)))
    Y1 = jax.tree.map(lambda x: x[k1], ref_sol.state).to_flat() / scale
    J1 = jax.jit(jax.jacfwd(lambda Y: f(1.0, Y, None)))(Y1)
    b0, b1 = np.asarray(J0[np.ix_(idx, idx)]), np.asarray(J1[np.ix_(idx, idx)])
    block_change = float(np.max(np.abs(b1 - b0)) / np.max(np.abs(b0)))
    eig = np.linalg.eigvals(np.asarray(J0[np.ix_(idx, idx)]))
    eig_all = np.linalg.eigvals(np.asarray(J0))
    rest = np.setdiff1d(np.arange(Y0.size), idx)
    eig_rest = np.linalg.eigvals(np.asarray(J0[np.ix_(rest, rest)]))

    def run_with(solver, terms):
        def solve(dt):
            sol = diffrax.diffeqsolve(terms, solver, 0.0, a.t1, dt, Y0,
                                      stepsize_controller=diffrax.ConstantStepSize(),
                                      saveat=diffrax.SaveAt(ts=ts), max_steps=20_000,
                                      throw=False)  # fmt: skip
            return legs(sol.ys), sol.result == diffrax.RESULTS.successful
        return jax.jit(solve)

    explicit = diffrax.ODETerm(lambda t, Y, args: f(t, Y, args) - L @ Y)
    implicit = diffrax.ODETerm(lambda t, Y, args: L @ Y)
    # diffrax's default root finder for these solvers (`VeryChord`) reports "nonlinear solve
    # diverged" on the first step of this linear implicit term (its convergence-rate test);
    # optimistix's `Chord` (the Jacobian once per solve, exact for a linear term) converges
    rf = optx.Chord(rtol=1e-9, atol=1e-9)
    cases = {name: (getattr(diffrax, name)(root_finder=rf), diffrax.MultiTerm(explicit, implicit))
             for name in a.solvers.split(",")}  # fmt: skip
    cases["Tsit5 (explicit)"] = (diffrax.Tsit5(), diffrax.ODETerm(f))
    rows = []
    for name, (solver, terms) in cases.items():
        t = time.perf_counter()
        fn = run_with(solver, terms)
        dts = [5.5] if name.startswith("Tsit5") else [float(x) for x in a.dts.split(",")]
        jax.block_until_ready(fn(jnp.asarray(dts[0] * 1e-3)))
        compile_s = time.perf_counter() - t
        for dt in dts:
            lp, ok = fn(jnp.asarray(dt * 1e-3))
            lp = np.asarray(lp)
            finite = bool(np.all(np.isfinite(lp))) and bool(ok)
            err = float(np.max(np.abs(lp - l_ref))) if finite else float("inf")
            w = wall(fn, jnp.asarray(dt * 1e-3)) if finite else None
            rows.append({"solver": name, "dt_ms": dt, "finite": finite, "max_leg_error_m": err,
                         "wall_s": w, "compile_and_first_s": compile_s,
                         "steps": int(np.ceil(a.t1 / (dt * 1e-3) - 1e-9))})  # fmt: skip
            print(f"{name:18s} dt {dt:5.1f} ms  error {err:9.3e} m  wall "
                  f"{w if w is None else round(w, 4)} s  (compile+first {compile_s:.1f} s)",
                  flush=True)  # fmt: skip

    # the library's fixed-step loop at its 1e-6 m step, one member
    dt_lib = ddts_jax.step_for_accuracy(1e-6)
    pb = jax.tree.map(lambda x: jnp.asarray(x)[None] if isinstance(x, jax.Array) else x, params)

    def lib(pb):
        r = ddts_jax.fixed_step_batch(pb, command, a.t1, dt_lib, save_every=None,
                                      save_times=np.asarray(ts), channels=("l_p",))  # fmt: skip
        return r.channels["l_p"][0]

    lib_fn = jax.jit(lib)
    lp = np.asarray(lib_fn(pb))
    rows.append({"solver": "fixed_step_batch tsit5", "dt_ms": dt_lib * 1e3, "finite": True,
                 "max_leg_error_m": float(np.max(np.abs(lp - l_ref))), "wall_s": wall(lib_fn, pb),
                 "steps": int(np.ceil(a.t1 / dt_lib - 1e-9))})  # fmt: skip
    print(rows[-1], flush=True)
    out = {"t1": a.t1, "error_grid_hz": 100.0, "reference": "simulate, Dopri8, rtol 1e-12",
           "affinity": sorted(os.sched_getaffinity(0)), "load_average": os.getloadavg(),
           "servo_block_relative_change_at_1s": block_change,
           "servo_block_fastest_eigenvalue_abs": float(np.max(np.abs(eig))),
           "rest_block_fastest_eigenvalue_abs": float(np.max(np.abs(eig_rest))),
           "full_jacobian_fastest_eigenvalue_abs": float(np.max(np.abs(eig_all))),
           "rows": rows}  # fmt: skip
    tmp = a.out.with_suffix(".tmp")
    tmp.write_text(json.dumps(out, indent=1))
    tmp.replace(a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

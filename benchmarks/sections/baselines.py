"""Section `baselines`: SciPy `solve_ivp` (RK45, LSODA) on the NumPy port, and the Numba DP5 /
RK4 batch drivers (`prange` on all cores) at the same B with the same perturbations, from
the same initial states as ddts_jax's (`w_y0`), and their single 10 s trajectories."""

from __future__ import annotations

import os
import statistics
import tempfile
import time

from _harness import log, run_worker, summary
from _problem import (
    PERTURB_NUMBA,
    RK4_DT,
    RTOL,
    T_BATCH,
    T_TRAJ,
    baseline_problem,
    perturbation_factors,
    repeats_for,
    w_y0,
)


def section(ctx: dict) -> dict:
    import numpy as np
    from scipy.integrate import solve_ivp

    nm, nb, P, C = baseline_problem()
    import numba

    scale = nm.typical_scale()
    out = {"scipy": {}, "numba": {"dp5": {}, "rk4": {}}}
    res = {"baselines": out}
    # SciPy on the NumPy port, unperturbed facility, from the closed-loop equilibrium.
    y0 = nm.rest_state(P, C, mode="equilibrium")
    for method in ("RK45", "LSODA"):
        log(f"baselines: SciPy solve_ivp {method}, {T_BATCH:g} s")
        t = time.perf_counter()
        sol = solve_ivp(
            lambda t, y: nm.vector_field(t, y, P, C),
            (0.0, T_BATCH),
            y0,
            method=method,
            rtol=RTOL,
            atol=RTOL * scale,
        )
        wall = time.perf_counter() - t
        out["scipy"][method] = r = {
            "wall_s": wall,
            "sim_s_per_s": T_BATCH / wall,
            "status": int(sol.status),
            "nfev": int(sol.nfev),
            "njev": int(sol.njev),
            "steps": len(sol.t) - 1,
            "rtol": RTOL,
            "atol": "1e-6 * typical_scale()",
        }
        log(
            f"baselines: SciPy {method}: {wall:.2f} s, {r['sim_s_per_s']:.2f} sim-s/s, "
            f"{r['steps']} steps, {r['nfev']} calls"
        )
        ctx["partial"](res)
    # Numba: the same perturbed members as the JAX batches, from the same initial states.
    Bs = ctx["numba_Bs"]
    Bmax = max(Bs)
    log(f"baselines: initial states of {Bmax} perturbed members (JAX worker)")
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "y0.npy")
        run_worker(w_y0, {"B": Bmax, "path": path}, label="y0")
        Y0 = np.load(path)
    F = perturbation_factors(Bmax)
    P0 = dict(P)
    for key, fac in zip(("beta_e", "K_c", "F_f", "m_T"), F[0], strict=True):
        P0[key] = P[key] * fac
    out["numba"]["y0_check_max_dy_over_scale"] = float(
        np.max(np.abs(Y0[0] - nm.rest_state(P0, C, mode="equilibrium")) / scale)
    )  # member 0: ddts_jax.initial_state vs numpy_model.rest_state(mode="equilibrium")
    p = nb.pack_params(P, C)
    idx = [getattr(nb, name) for name in PERTURB_NUMBA]
    out["numba"].update(
        {
            "threads": numba.get_num_threads(),
            "rtol": RTOL,
            "rk4_dt": RK4_DT,
            "perturbed_indices": dict(zip(PERTURB_NUMBA, idx, strict=True)),
        }
    )
    t = time.perf_counter()
    nb.simulate_batch_dp5(np.tile(p, (2, 1)), Y0[:2], 0.01, RTOL)
    nb.simulate_batch_rk4(np.tile(p, (2, 1)), Y0[:2], 0.01, RK4_DT)
    out["numba"]["first_call_s"] = time.perf_counter() - t  # compile or cache load
    try:
        out["numba"]["threading_layer"] = numba.threading_layer()
    except Exception:  # noqa: BLE001
        pass
    # one 10 s trajectory of the unperturbed facility from the NumPy port's equilibrium
    # (a batch of one: one thread), against ddts_jax's `trajectory` section
    y_rest = np.ascontiguousarray(y0[None, :])
    for name, fn, arg in (("dp5", nb.simulate_batch_dp5, RTOL), ("rk4", nb.simulate_batch_rk4,
                                                                 RK4_DT)):  # fmt: skip
        walls = []
        for _ in range(7):
            t = time.perf_counter()
            Y, steps = fn(p[None, :], y_rest, T_TRAJ, arg)
            walls.append(time.perf_counter() - t)
        out["numba"].setdefault("trajectory", {})[name] = {
            "t1": T_TRAJ, "wall_s": summary(walls), "steps": int(steps[0]),
            "finite": bool(np.all(np.isfinite(Y)))}  # fmt: skip
        log(f"baselines: Numba {name} one {T_TRAJ:g} s trajectory: "
            f"{statistics.median(walls) * 1e3:.1f} ms ({int(steps[0])} steps)")  # fmt: skip
    for B in Bs:
        pb = np.tile(p, (B, 1))
        pb[:, idx] *= F[:B]
        yb = np.ascontiguousarray(Y0[:B])
        for name, fn, arg in (
            ("dp5", nb.simulate_batch_dp5, RTOL),
            ("rk4", nb.simulate_batch_rk4, RK4_DT),
        ):
            walls = []
            for _ in range(repeats_for(B)):
                t = time.perf_counter()
                Y, steps = fn(pb, yb, T_BATCH, arg)
                walls.append(time.perf_counter() - t)
            med = statistics.median(walls)
            out["numba"][name][str(B)] = r = {
                "B": B,
                "wall_s": summary(walls),
                "sim_s_per_s": B * T_BATCH / med,
                "sim_s_per_s_best": B * T_BATCH / min(walls),
                "steps_min": int(steps.min()),
                "steps_max": int(steps.max()),
                "all_finite": bool(np.all(np.isfinite(Y))),
            }
            log(
                f"baselines: Numba {name} B={B}: {r['sim_s_per_s']:.0f} sim-s/s "
                f"(wall {med:.3f} s, steps {r['steps_min']}-{r['steps_max']})"
            )
        ctx["partial"](res)
    return res

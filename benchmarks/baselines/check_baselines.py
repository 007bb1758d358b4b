"""Cross-checks and timings of the NumPy and Numba DDTS baselines.

Usage:  python benchmarks/baselines/check_baselines.py [--long]

(a) numpy_model.vector_field vs numba_model.vector_field_nb at 20 random states near rest
    (reference facility, sine command; plus a few extra configurations),
(b) dense 18x18 mass-matrix solve vs the Schur-complement solve,
(c) SciPy solve_ivp(RK45, rtol 1e-6, atol 1e-6*typical_scale) vs Numba DP5 for 2 s of the sine
    command from rest_state (leg lengths sampled every 1 ms), plus RK4 and the batch driver,
(d) cost of one Numba vector-field call.
--long additionally runs 10 s of the sine command (SciPy RK45 step count, notes: ~3,670).
"""
from __future__ import annotations

import os
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import numpy_model as nm  # noqa: E402
import numba_model as nb  # noqa: E402
from numba import njit  # noqa: E402

PAR = "/work/shared/params"
FAC_REF = os.path.join(PAR, "ddts_reference.toml")
FAC_OFF = os.path.join(PAR, "ddts_branches_off.toml")
CMD_SINE = os.path.join(PAR, "command_sine.toml")
CMD_CV = os.path.join(PAR, "command_constant_velocity.toml")
SCALE = nm.typical_scale()


def random_states(P, C, n, seed, amp=0.01):
    rng = np.random.default_rng(seed)
    y0 = nm.rest_state(P, C)
    out = []
    for _ in range(n):
        y = y0 + amp * SCALE * rng.standard_normal(nm.NS)
        if not P["bending"]:
            y[12:36] = 0.0
        out.append((float(rng.uniform(0.0, 2.0)), y))
    return out


def compare_vf(P, C, n=20, seed=1):
    p = nb.pack_params(P, C)
    worst_c, worst_n = 0.0, 0.0
    for t, y in random_states(P, C, n, seed):
        a = nm.vector_field(t, y, P, C)
        b = nb.vector_field(t, y, p)
        d = np.abs(a - b)
        nz = np.abs(a) > 0
        if np.any(d[~nz] != 0):
            worst_c = np.inf
        worst_c = max(worst_c, float(np.max(d[nz] / np.abs(a[nz]))))
        worst_n = max(worst_n, float(np.linalg.norm(a - b) / np.linalg.norm(a)))
    return worst_c, worst_n


def compare_solves(P, C, n=20, seed=2):
    p = nb.pack_params(P, C)
    worst_np, worst_nb = 0.0, 0.0
    for t, y in random_states(P, C, n, seed):
        ud = nm.accelerations(t, y, P, C, method="dense")
        us = nm.accelerations(t, y, P, C, method="schur")
        unb = nb.vector_field(t, y, p)[[6, 7, 8, 9, 10, 11] + list(range(24, 36))]
        worst_np = max(worst_np, float(np.max(np.abs(ud - us) / np.abs(ud))))
        worst_nb = max(worst_nb, float(np.max(np.abs(ud - unb) / np.abs(ud))))
    return worst_np, worst_nb


@njit(cache=True)
def _time_vf_loop(t, y, p, out, work, n):
    acc = 0.0
    for k in range(n):
        nb.vector_field_nb(t + 1e-9 * k, y, p, out, work)
        acc += out[36]
    return acc


def main(long_run=False):
    P = nm.load_facility(FAC_REF)
    C = nm.load_command(CMD_SINE)
    p = nb.pack_params(P, C)
    y0 = nm.rest_state(P, C)
    lp0 = nm.leg_lengths(y0, P)
    print("== rest state (command_pose, sine command, reference facility)")
    print(f"   l_p = {lp0.min():.5f} .. {lp0.max():.5f} m,  p1 = {y0[36:42].min()/1e6:.5f} .. "
          f"{y0[36:42].max()/1e6:.5f} MPa (p2 = -p1)")
    _, _, we = nm._actuator_props(np.array([2.2, 2.5, 2.8, 3.1, 3.4]), P)
    print("   bending f_e at l_p = 2.2/2.5/2.8/3.1/3.4 m:", np.round(we / (2 * np.pi), 2), "Hz")

    # (a) ---------------------------------------------------------------------------
    print("== (a) numpy vs numba vector field, 20 random states near rest")
    cases = [("reference + sine", FAC_REF, CMD_SINE, {}),
             ("reference + constant_velocity", FAC_REF, CMD_CV, {}),
             ("branches_off + sine", FAC_OFF, CMD_SINE, {}),
             ("reference, bending=false + sine", FAC_REF, CMD_SINE, {"bending": False}),
             ("branches_off, bending=false + sine", FAC_OFF, CMD_SINE, {"bending": False}),
             ("reference, hp_form=seed_literal + sine", FAC_REF, CMD_SINE, {"hp_form": "seed_literal"})]
    ok_a = True
    for name, fac, cmd, over in cases:
        Pc = nm.load_facility(fac)
        Pc.update(over)
        Cc = nm.load_command(cmd)
        wc, wn = compare_vf(Pc, Cc)
        ok = wc < 1e-12
        ok_a &= ok if name == "reference + sine" else True
        print(f"   {name:42s} max componentwise rel {wc:.2e}   normwise rel {wn:.2e}  "
              f"{'OK' if ok else 'FAIL'}")

    # (b) ---------------------------------------------------------------------------
    print("== (b) dense 18x18 solve vs Schur complement (udot), 20 states")
    for name, fac, over in [("reference", FAC_REF, {}), ("reference, bending=false", FAC_REF, {"bending": False})]:
        Pc = nm.load_facility(fac)
        Pc.update(over)
        w1, w2 = compare_solves(Pc, C)
        print(f"   {name:26s} numpy Schur vs dense: max rel {w1:.2e};  numba Cholesky-Schur vs dense: {w2:.2e}")

    # (c) ---------------------------------------------------------------------------
    T = 2.0
    rtol = 1e-6
    atol = rtol * SCALE
    t_eval = np.arange(0, int(round(T * 1000)) + 1) * 1e-3
    print(f"== (c) {T:g} s sine command from rest_state, rtol {rtol:g}, atol = rtol*typical_scale")
    t0 = time.perf_counter()
    sol = solve_ivp(lambda t, y: nm.vector_field(t, y, P, C), (0.0, T), y0, method="RK45",
                    rtol=rtol, atol=atol, dense_output=True)
    t_sp = time.perf_counter() - t0
    ys = sol.sol(t_eval)
    lp_sp = np.array([nm.leg_lengths(ys[:, k], P) for k in range(ys.shape[1])])
    nacc_sp = len(sol.t) - 1
    nrej_sp = (sol.nfev - 2) // 6 - nacc_sp
    print(f"   SciPy RK45 (numpy vf): status {sol.status}, accepted {nacc_sp}, rejected ~{nrej_sp}, "
          f"nfev {sol.nfev}, wall {t_sp:.2f} s")
    results = {}
    for label, beta_pi in [("numba DP5, PI controller (beta 0.04)", 0.04),
                           ("numba DP5, I controller (as SciPy)", 0.0)]:
        rec = np.empty((len(t_eval), 6))
        nb.dp5_integrate(p, y0, 0.0, 0.01, rtol, atol, 1e-3, np.empty((11, 6)), beta_pi, 10**7)  # warm
        t0 = time.perf_counter()
        yT, na, nr, nf = nb.dp5_integrate(p, y0, 0.0, T, rtol, atol, 1e-3, rec, beta_pi, 10**7)
        t_nb = time.perf_counter() - t0
        dlp = np.max(np.abs(rec - lp_sp))
        dyT = np.max(np.abs(yT - sol.y[:, -1]) / SCALE)
        results[label] = (na, nr, nf, t_nb, dlp)
        print(f"   {label:38s}: accepted {na}, rejected {nr}, nfev {nf}, wall {t_nb*1e3:.1f} ms; "
              f"max |l_p - l_p(SciPy)| = {dlp:.2e} m; final state max |dy|/scale = {dyT:.2e}")
    # reference solution (tight) to put the differences in context
    rec_ref = np.empty((len(t_eval), 6))
    nb.dp5_integrate(p, y0, 0.0, T, 1e-10, 1e-10 * SCALE, 1e-3, rec_ref, 0.04, 10**8)
    print(f"   tight DP5 (rtol 1e-10) reference: |SciPy - ref| = {np.max(np.abs(lp_sp - rec_ref)):.2e} m")
    for dt in (1e-3, 5e-4, 2.5e-4):
        rec4 = np.empty((len(t_eval), 6))
        nb.rk4_integrate(p, y0, 0.0, 0.01, dt, 1e-3, np.empty((11, 6)))
        t0 = time.perf_counter()
        y4, n4 = nb.rk4_integrate(p, y0, 0.0, T, dt, 1e-3, rec4)
        t4 = time.perf_counter() - t0
        err4 = np.max(np.abs(rec4 - rec_ref)) if np.all(np.isfinite(rec4)) else np.inf
        print(f"   numba RK4 dt={dt:g}: {n4} steps, wall {t4*1e3:.1f} ms, max |l_p - ref| = {err4:.2e} m")
    # leg tracking error as a plausibility number (notes 5: heave-only case <= 1.07 mm)
    lc = np.array([nm.leg_command(t, P, C)[0] for t in t_eval])
    print(f"   leg tracking |l_p - l_c| max over 2 s = {np.max(np.abs(rec_ref - lc))*1e3:.3f} mm "
          f"(this sine command: x 0.05 m, y 0.03 m, theta 0.02, phi 0.03 rad)")
    # batch driver
    B = 8
    rng = np.random.default_rng(5)
    pb = np.tile(p, (B, 1))
    pb[:, nb.I_MT] *= 1.0 + 0.05 * rng.standard_normal(B)
    yb = np.tile(y0, (B, 1))
    nb.simulate_batch_dp5(pb[:1], yb[:1], 0.01, rtol)
    nb.simulate_batch_rk4(pb[:1], yb[:1], 0.01, 2.5e-4)
    t0 = time.perf_counter()
    Yb, sb = nb.simulate_batch_dp5(pb, yb, T, rtol)
    tb = time.perf_counter() - t0
    t0 = time.perf_counter()
    Yr, sr = nb.simulate_batch_rk4(pb, yb, T, 2.5e-4)
    tr = time.perf_counter() - t0
    same = np.max(np.abs(Yb[0] - nb.dp5_integrate(pb[0], yb[0], 0.0, T, rtol, atol, 1.0, np.empty((0, 6)),
                                                  0.04, 10**7)[0]) / SCALE)
    print(f"   batch DP5 B={B} (prange, {nb.numba.get_num_threads()} threads): wall {tb*1e3:.1f} ms, "
          f"steps {sb.min()}..{sb.max()}; member 0 vs serial max |dy|/scale {same:.1e}")
    print(f"   batch RK4 B={B} dt=2.5e-4: wall {tr*1e3:.1f} ms, steps {sr[0]}; "
          f"|Y_rk4 - Y_dp5|/scale max {np.max(np.abs(Yr - Yb) / SCALE):.1e}")

    # (d) ---------------------------------------------------------------------------
    out = np.empty(nb.NS)
    work = np.empty(nb.NWORK)
    y = random_states(P, C, 1, 9)[0][1]
    _time_vf_loop(0.3, y, p, out, work, 10)
    reps, n = 200, 1000
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter_ns()
        _time_vf_loop(0.3, y, p, out, work, n)
        ts.append((time.perf_counter_ns() - t0) / n)
    t_in = np.median(ts)
    ts = []
    for _ in range(2000):
        t0 = time.perf_counter_ns()
        nb.vector_field_nb(0.3, y, p, out, work)
        ts.append(time.perf_counter_ns() - t0)
    t_py = np.median(ts)
    ts = []
    for _ in range(200):
        t0 = time.perf_counter_ns()
        nm.vector_field(0.3, y, P, C)
        ts.append(time.perf_counter_ns() - t0)
    t_np = np.median(ts)
    print("== (d) vector-field cost (median)")
    print(f"   numba, called in an njit loop: {t_in/1e3:.3f} us/call;  from Python (dispatch incl.): "
          f"{t_py/1e3:.2f} us;  numpy: {t_np/1e3:.1f} us")

    if long_run:
        T2 = 10.0
        print(f"== (long) {T2:g} s sine command, rtol 1e-6")
        t0 = time.perf_counter()
        sol2 = solve_ivp(lambda t, y: nm.vector_field(t, y, P, C), (0.0, T2), y0, method="RK45",
                         rtol=rtol, atol=atol)
        print(f"   SciPy RK45: {len(sol2.t) - 1} accepted steps, nfev {sol2.nfev}, "
              f"wall {time.perf_counter() - t0:.1f} s")
        for beta_pi in (0.04, 0.0):
            t0 = time.perf_counter()
            _, na, nr, nf = nb.dp5_integrate(p, y0, 0.0, T2, rtol, atol, 1.0, np.empty((0, 6)), beta_pi, 10**7)
            print(f"   numba DP5 beta_pi={beta_pi}: accepted {na}, rejected {nr}, "
                  f"wall {(time.perf_counter() - t0)*1e3:.1f} ms")

    print("== summary")
    print(f"   (a) numpy==numba (reference+sine) < 1e-12: {'PASS' if ok_a else 'FAIL'}")
    na, nr, nf, t_nb, dlp = results["numba DP5, PI controller (beta 0.04)"]
    print(f"   (c) 2 s sine: SciPy RK45 {t_sp:.2f} s vs numba DP5 {t_nb*1e3:.1f} ms, "
          f"leg-length diff {dlp:.1e} m")
    print(f"   (d) numba vector field {t_in/1e3:.3f} us/call")


if __name__ == "__main__":
    main(long_run="--long" in sys.argv)

"""Cross-checks and timings of the NumPy and Numba DDTS baselines.

Usage:  python benchmarks/baselines/check_baselines.py [--long]

Exit status 0 when every PASS/FAIL check passes, 1 when one fails (the timings are printed,
not checked).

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
import numba_model as nb  # noqa: E402
import numpy_model as nm  # noqa: E402
from numba import njit  # noqa: E402

# the repository's copies of the facility and command files (benchmarks/baselines -> root)
ROOT = os.path.dirname(os.path.dirname(HERE))
FAC_REF = os.path.join(ROOT, "ddts_jax", "data", "ddts_reference.toml")
FAC_OFF = os.path.join(ROOT, "tests", "data", "ddts_branches_off.toml")
CMD_SINE = os.path.join(ROOT, "ddts_jax", "data", "command_sine.toml")
CMD_CV = os.path.join(ROOT, "tests", "data", "command_constant_velocity.toml")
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


BLOCKS = [(0, 3), (3, 6), (6, 9), (9, 12), (12, 24), (24, 36)] + [(k, k + 6) for k in range(36, 90, 6)]


def block_rel(a, b, blocks=BLOCKS):
    """max over the state blocks of model-notes section 1 of ||a-b||_inf / ||a||_inf (block).

    A block that is identically zero in `a` must be identically zero in `b` (else inf)."""
    worst = 0.0
    for lo, hi in blocks:
        na = np.max(np.abs(a[lo:hi]))
        d = np.max(np.abs(a[lo:hi] - b[lo:hi]))
        if na == 0.0:
            if d != 0.0:
                return np.inf
            continue
        worst = max(worst, d / na)
    return worst


def compare_vf(P, C, n=20, seed=1):
    """Returns (blockwise rel, raw componentwise rel, normwise rel) maxima over n states."""
    p = nb.pack_params(P, C)
    wb, wc, wn = 0.0, 0.0, 0.0
    for t, y in random_states(P, C, n, seed):
        a = nm.vector_field(t, y, P, C)
        b = nb.vector_field(t, y, p)
        d = np.abs(a - b)
        nz = np.abs(a) > 0
        if np.any(d[~nz] != 0):
            wc = np.inf
        wc = max(wc, float(np.max(d[nz] / np.abs(a[nz]))))
        wn = max(wn, float(np.linalg.norm(a - b) / np.linalg.norm(a)))
        wb = max(wb, block_rel(a, b))
    return wb, wc, wn


def compare_solves(P, C, n=20, seed=2):
    """udot = [vdot, wdot, bending acc]: numpy Schur vs dense and numba vs dense (blockwise rel)."""
    p = nb.pack_params(P, C)
    idx = [6, 7, 8, 9, 10, 11] + list(range(24, 36))
    blk = [(0, 3), (3, 6), (6, 18)]
    w_np, w_nb = 0.0, 0.0
    for t, y in random_states(P, C, n, seed):
        ud = nm.accelerations(t, y, P, C, method="dense")
        us = nm.accelerations(t, y, P, C, method="schur")
        unb = nb.vector_field(t, y, p)[idx]
        w_np = max(w_np, block_rel(ud, us, blk))
        w_nb = max(w_nb, block_rel(ud, unb, blk))
    return w_np, w_nb


def tracking(P, C, delta, T=6.0):
    """Max leg tracking error |l_p - l_c| for t < 2 s and t >= 2 s (numba DP5, rtol 1e-8)."""
    C = dict(C)
    C["delta"] = np.asarray(delta, dtype=np.float64)
    p = nb.pack_params(P, C)
    y0 = nm.rest_state(P, C)
    n = int(round(T * 1000)) + 1
    rec = np.empty((n, 6))
    te = np.arange(n) * 1e-3
    nb.dp5_integrate(p, y0, 0.0, T, 1e-8, 1e-8 * SCALE, 1e-3, rec, 0.04, 10**7)
    lc = np.array([nm.leg_command(t, P, C)[0] for t in te])
    e = np.max(np.abs(rec - lc), axis=1)
    return e[te < 2].max(), e[te >= 2].max()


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
    ye = nm.rest_state(P, C, mode="equilibrium")
    lce = nm.leg_command(0.0, P, C)[0]
    Cs = dict(C, type="static")
    fe = nm.vector_field(0.0, nm.rest_state(P, Cs, mode="equilibrium"), P, Cs)
    print(f"   equilibrium mode: droop x_I = {(ye[0] - y0[0])*1e3:.4f} mm, l_p = {nm.leg_lengths(ye, P).mean():.5f} m, "
          f"Newton residual {np.max(np.abs(P['K_f'] * (lce - nm.leg_lengths(ye, P)) - ye[78:84] / P['K_g'])):.1e} V, "
          f"static-command |f|max {np.max(np.abs(fe)):.1e}")
    _, _, we = nm._actuator_props(np.array([2.2, 2.5, 2.8, 3.1, 3.4]), P)
    print("   bending f_e at l_p = 2.2/2.5/2.8/3.1/3.4 m:", np.round(we / (2 * np.pi), 2), "Hz")

    # (a) ---------------------------------------------------------------------------
    print("== (a) numpy vs numba vector field, 20 random states near rest")
    cases = [("reference + sine", FAC_REF, CMD_SINE, {}),
             ("reference + constant_velocity", FAC_REF, CMD_CV, {}),
             ("branches_off + sine", FAC_OFF, CMD_SINE, {}),
             ("reference, bending=false + sine", FAC_REF, CMD_SINE, {"bending": False}),
             ("branches_off, bending=false + sine", FAC_OFF, CMD_SINE, {"bending": False}),
             ("reference, hp_form=seed_literal + sine", FAC_REF, CMD_SINE, {"hp_form": "seed_literal"}),
             ("reference, omega_s=0 (lddot_p path) + sine", FAC_REF, CMD_SINE, {"omega_s": 0.0}),
             ("ref, omega_s=0, bending=false, K_r=0.05", FAC_REF, CMD_SINE,
              {"omega_s": 0.0, "bending": False, "K_r": 0.05}),
             ("reference, K_r=0.05 + constant_velocity", FAC_REF, CMD_CV, {"K_r": 0.05})]
    ok_a = True
    for name, fac, cmd, over in cases:
        Pc = nm.load_facility(fac)
        Pc.update(over)
        Cc = nm.load_command(cmd)
        wb, wc, wn = compare_vf(Pc, Cc)
        ok = wb < 1e-12
        ok_a &= ok
        print(f"   {name:40s} blockwise rel {wb:.1e} {'OK  ' if ok else 'FAIL'} (raw componentwise "
              f"{wc:.1e}, normwise {wn:.1e})")

    # (b) ---------------------------------------------------------------------------
    print("== (b) dense 18x18 solve vs Schur complement (udot), 20 states")
    for name, fac, over in [("reference", FAC_REF, {}), ("reference, bending=false", FAC_REF, {"bending": False})]:
        Pc = nm.load_facility(fac)
        Pc.update(over)
        w1, w2 = compare_solves(Pc, C)
        print(f"   {name:26s} numpy Schur vs dense: blockwise rel {w1:.1e};  "
              f"numba Cholesky-Schur vs dense: {w2:.1e}")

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
    print("   tracking (rtol 1e-8, 6 s, command_pose start), max |l_p - l_c| for t<2 s / t>=2 s:")
    for fname, fac in (("reference", FAC_REF), ("branches_off", FAC_OFF)):
        Pc = nm.load_facility(fac)
        for cname, d in (("heave 0.05 m", [0.05, 0, 0, 0, 0, 0]), ("lateral y 0.05 m", [0, 0.05, 0, 0, 0, 0])):
            e1, e2 = tracking(Pc, C, d)
            print(f"     {fname:12s} {cname:17s}: {e1*1e3:.3f} / {e2*1e3:.3f} mm")
    print("     (notes 5: heave <= 1.07 mm after 2 s, lateral <= 0.82 mm, branches off heave <= 0.99 mm)")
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

    # (e) ---------------------------------------------------------------------------
    print("== (e) finite-difference checks (central, h = 1e-6)")
    h = 1e-6
    rng = np.random.default_rng(3)
    E, Ed, Edd = 0.3 * rng.normal(size=6), rng.normal(size=6), rng.normal(size=6)
    inv = np.max(np.abs(nm.euler_rates(E[3:], nm.body_rates(E[3:], Ed[3:])) - Ed[3:]))
    wfd = (nm.body_rates(E[3:] + h * Ed[3:], Ed[3:] + h * Edd[3:])
           - nm.body_rates(E[3:] - h * Ed[3:], Ed[3:] - h * Edd[3:])) / (2 * h)
    print(f"   euler_rates(body_rates(Edot)) - Edot: {inv:.1e};  omegadot_c vs FD: "
          f"{np.max(np.abs(wfd - nm.body_rates_dot(E[3:], Ed[3:], Edd[3:]))):.1e}")
    t = 0.37
    _, ld, ldd = nm.leg_command(t, P, C)
    lp_, ldp, _ = nm.leg_command(t + h, P, C)
    lm_, ldm, _ = nm.leg_command(t - h, P, C)
    print(f"   commanded ldot_c, lddot_c vs FD: {np.max(np.abs((lp_ - lm_) / (2 * h) - ld)):.1e}, "
          f"{np.max(np.abs((ldp - ldm) / (2 * h) - ldd)):.1e} (|lddot_c| max {np.max(np.abs(ldd)):.2f})")
    Pn = nm.load_facility(FAC_REF)
    Pn.update({"omega_s": 0.0, "beta": 30.0})
    yr = random_states(Pn, C, 1, 4)[0][1]
    f = nm.vector_field(t, yr, Pn, C)
    ldot = lambda z: nm._mechanics(t, z, Pn, C)["ldot"]  # noqa: E731
    fd = (ldot(yr + h * f) - ldot(yr - h * f)) / (2 * h)
    # recover the lddot_p used in e': with K_r 0 -> 1, delta e' = -beta (xddot_s/alpha + xdot_s),
    # and xdot_s = ldot_p on this path
    Pk = dict(Pn, K_r=1.0)
    de = nm.vector_field(t, yr, Pk, C)[72:78] - f[72:78]
    edd = -de * Pn["alpha"] / Pn["beta"] - nm._mechanics(t, yr, Pn, C)["ldot"] * Pn["alpha"]
    print(f"   lddot_p (omega_s<1 path, recovered from e') vs FD of ldot_p along the flow: "
          f"{np.max(np.abs(edd - fd)):.1e} (|lddot_p| max {np.max(np.abs(fd)):.3f})")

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
    print(f"   (a) numpy == numba, blockwise rel < 1e-12 in all {len(cases)} configurations: {'PASS' if ok_a else 'FAIL'}")
    na, nr, nf, t_nb, dlp = results["numba DP5, PI controller (beta 0.04)"]
    print(f"   (c) 2 s sine: SciPy RK45 {t_sp:.2f} s vs numba DP5 {t_nb*1e3:.1f} ms, "
          f"leg-length diff {dlp:.1e} m")
    print(f"   (d) numba vector field {t_in/1e3:.3f} us/call")
    return ok_a


if __name__ == "__main__":
    sys.exit(0 if main(long_run="--long" in sys.argv) else 1)

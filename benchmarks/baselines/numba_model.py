"""Independent Numba baseline of the DDTS active-table model (no ddts_jax import): the
integrators here, the model (packed parameters, vector field) in numba_field.py, whose names
are re-exported, so `numba_model` is the whole API.

The vector field is written scalar-style, allocation-free: it writes into `out` (90,) and uses
a caller-supplied scratch buffer `work` (NWORK,).  Parameters (facility + command) are packed
into one flat float64 array by `pack_params`.

Public API
----------
pack_params(P, C) -> (NP,) float64          P, C from numpy_model.load_facility/load_command
pack_from_files(facility_toml, command_toml) -> (NP,) float64
typical_scale_nb() -> (90,)                  (njit)
vector_field_nb(t, y, p, out, work) -> None  (njit, allocation-free)
vector_field(t, y, p) -> (90,)               (convenience wrapper, allocates)
leg_lengths_nb(y, p, out6) -> None           (njit)
dp5_integrate(p, y0, t0, t1, rtol, atol, dt_out, rec, beta_pi, max_steps)
    -> (y1, n_accepted, n_rejected, n_fev)   (njit) adaptive Dormand-Prince 5(4), FSAL,
       PI controller (beta_pi = 0.04, Hairer) or I controller (beta_pi = 0, = SciPy RK45);
       rec (nrec, 6) receives the six leg lengths at t0 + k dt_out by the 4th-order dense output.
rk4_integrate(p, y0, t0, t1, dt, dt_out, rec) -> (y1, n_steps)   (njit) classic RK4, fixed dt;
       records at step times t0 + k dt_out (dt_out must be an integer multiple of dt).
simulate_batch_dp5(params_batch (B,NP), y0_batch (B,90), t1, rtol) -> (Y (B,90), steps (B,))
simulate_batch_rk4(params_batch (B,NP), y0_batch (B,90), t1, dt) -> (Y (B,90), steps (B,))
    (njit, parallel=True, prange over B; start time 0; atol = rtol * typical_scale)
"""
from __future__ import annotations

import numba  # noqa: F401  (numba_model.numba: the threading layer, thread count)
import numpy as np
from numba import njit, prange
from numba_field import *  # noqa: F403  (the model's names are this module's API too)
from numba_field import NS, NWORK, leg_lengths_nb, typical_scale_nb, vector_field_nb

# ---------------------------------------------------------------- Dormand-Prince 5(4)
_C2, _C3, _C4, _C5 = 1.0 / 5.0, 3.0 / 10.0, 4.0 / 5.0, 8.0 / 9.0
_A21 = 1.0 / 5.0
_A31, _A32 = 3.0 / 40.0, 9.0 / 40.0
_A41, _A42, _A43 = 44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0
_A51, _A52, _A53, _A54 = 19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0
_A61, _A62, _A63, _A64, _A65 = 9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0
_B1, _B3, _B4, _B5, _B6 = 35.0 / 384.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0
# error coefficients (b5 - b4), 7 stages (FSAL)
_E1, _E3, _E4, _E5, _E6, _E7 = (-71.0 / 57600.0, 71.0 / 16695.0, -71.0 / 1920.0, 17253.0 / 339200.0,
                                -22.0 / 525.0, 1.0 / 40.0)
# dense-output matrix (Shampine / SciPy RK45), y(t+xh) = y + h K^T P [x, x^2, x^3, x^4]
_PD = np.array([
    [1.0, -8048581381.0 / 2820520608.0, 8663915743.0 / 2820520608.0, -12715105075.0 / 11282082432.0],
    [0.0, 0.0, 0.0, 0.0],
    [0.0, 131558114200.0 / 32700410799.0, -68118460800.0 / 10900136933.0, 87487479700.0 / 32700410799.0],
    [0.0, -1754552775.0 / 470086768.0, 14199869525.0 / 1410260304.0, -10690763975.0 / 1880347072.0],
    [0.0, 127303824393.0 / 49829197408.0, -318862633887.0 / 49829197408.0, 701980252875.0 / 199316789632.0],
    [0.0, -282668133.0 / 205662961.0, 2019193451.0 / 616988883.0, -1453857185.0 / 822651844.0],
    [0.0, 40617522.0 / 29380423.0, -110615467.0 / 29380423.0, 69997945.0 / 29380423.0]])


@njit(fastmath=False, cache=True)
def _wrms(v, ya, yb, atol, rtol):
    s = 0.0
    for k in range(v.shape[0]):
        sc = atol[k] + rtol * max(abs(ya[k]), abs(yb[k]))
        q = v[k] / sc
        s += q * q
    return np.sqrt(s / v.shape[0])


@njit(fastmath=False, cache=True)
def _record_dense(rec, k0, t0, dt_out, t, h, y, K, pose, p, l6):
    """Record leg lengths at sample times in (t, t+h] by the dense output; returns next k."""
    nrec = rec.shape[0]
    k = k0
    tn = t + h
    while k < nrec:
        ts = t0 + k * dt_out
        if ts > tn + 1e-9 * dt_out:
            break
        x = (ts - t) / h
        if x > 1.0:
            x = 1.0
        x2 = x * x; x3 = x2 * x; x4 = x3 * x
        for c in range(6):
            s = 0.0
            for j in range(7):
                bj = _PD[j, 0] * x + _PD[j, 1] * x2 + _PD[j, 2] * x3 + _PD[j, 3] * x4
                s += bj * K[j, c]
            pose[c] = y[c] + h * s
        leg_lengths_nb(pose, p, l6)
        for c in range(6):
            rec[k, c] = l6[c]
        k += 1
    return k


@njit(fastmath=False, cache=True)
def dp5_integrate(p, y0, t0, t1, rtol, atol, dt_out, rec, beta_pi, max_steps):
    n = NS
    K = np.empty((7, n))
    y = y0.copy()
    yt = np.empty(n)
    yn = np.empty(n)
    er = np.empty(n)
    work = np.empty(NWORK)
    pose = np.zeros(n)
    l6 = np.empty(6)
    nfev = 0
    # first sample
    krec = 0
    if rec.shape[0] > 0:
        leg_lengths_nb(y, p, l6)
        for c in range(6):
            rec[0, c] = l6[c]
        krec = 1
    vector_field_nb(t0, y, p, K[0], work)
    nfev += 1
    # initial step (Hairer / SciPy select_initial_step, order 4)
    d0 = 0.0; d1 = 0.0
    for k in range(n):
        sc = atol[k] + abs(y[k]) * rtol
        d0 += (y[k] / sc) ** 2
        d1 += (K[0, k] / sc) ** 2
    d0 = np.sqrt(d0 / n); d1 = np.sqrt(d1 / n)
    if d0 < 1e-5 or d1 < 1e-5:
        h0 = 1e-6
    else:
        h0 = 0.01 * d0 / d1
    for k in range(n):
        yt[k] = y[k] + h0 * K[0, k]
    vector_field_nb(t0 + h0, yt, p, K[1], work)
    nfev += 1
    d2 = 0.0
    for k in range(n):
        sc = atol[k] + abs(y[k]) * rtol
        d2 += ((K[1, k] - K[0, k]) / sc) ** 2
    d2 = np.sqrt(d2 / n) / h0
    if d1 <= 1e-15 and d2 <= 1e-15:
        h1 = max(1e-6, h0 * 1e-3)
    else:
        h1 = (0.01 / max(d1, d2)) ** (1.0 / 5.0)
    h = min(100.0 * h0, h1, t1 - t0)

    safe = 0.9
    facc1 = 1.0 / 0.2      # step may shrink by at most 5
    facc2 = 1.0 / 10.0     # and grow by at most 10
    expo1 = 0.2 - beta_pi * 0.75
    facold = 1e-4
    last_rejected = False
    nacc = 0
    nrej = 0
    t = t0
    while t < t1 and nacc + nrej < max_steps:
        if t + h > t1:
            h = t1 - t
        for k in range(n):
            yt[k] = y[k] + h * _A21 * K[0, k]
        vector_field_nb(t + _C2 * h, yt, p, K[1], work)
        for k in range(n):
            yt[k] = y[k] + h * (_A31 * K[0, k] + _A32 * K[1, k])
        vector_field_nb(t + _C3 * h, yt, p, K[2], work)
        for k in range(n):
            yt[k] = y[k] + h * (_A41 * K[0, k] + _A42 * K[1, k] + _A43 * K[2, k])
        vector_field_nb(t + _C4 * h, yt, p, K[3], work)
        for k in range(n):
            yt[k] = y[k] + h * (_A51 * K[0, k] + _A52 * K[1, k] + _A53 * K[2, k] + _A54 * K[3, k])
        vector_field_nb(t + _C5 * h, yt, p, K[4], work)
        for k in range(n):
            yt[k] = y[k] + h * (_A61 * K[0, k] + _A62 * K[1, k] + _A63 * K[2, k] + _A64 * K[3, k]
                                + _A65 * K[4, k])
        vector_field_nb(t + h, yt, p, K[5], work)
        for k in range(n):
            yn[k] = y[k] + h * (_B1 * K[0, k] + _B3 * K[2, k] + _B4 * K[3, k] + _B5 * K[4, k]
                                + _B6 * K[5, k])
        vector_field_nb(t + h, yn, p, K[6], work)
        nfev += 6
        for k in range(n):
            er[k] = h * (_E1 * K[0, k] + _E3 * K[2, k] + _E4 * K[3, k] + _E5 * K[4, k]
                         + _E6 * K[5, k] + _E7 * K[6, k])
        err = _wrms(er, y, yn, atol, rtol)
        if not np.isfinite(err):
            err = 1e10
        fac11 = err ** expo1
        if err <= 1.0:
            if rec.shape[0] > 0:
                krec = _record_dense(rec, krec, t0, dt_out, t, h, y, K, pose, p, l6)
            fac = fac11 / facold ** beta_pi
            fac = max(facc2, min(facc1, fac / safe))
            hnew = h / fac
            facold = max(err, 1e-4)
            t = t + h if (t1 - (t + h)) > 1e-14 * abs(t1) else t1
            for k in range(n):
                y[k] = yn[k]
                K[0, k] = K[6, k]
            if last_rejected:
                hnew = min(hnew, h)
            last_rejected = False
            nacc += 1
            h = hnew
        else:
            hnew = h / min(facc1, fac11 / safe)
            last_rejected = True
            nrej += 1
            h = hnew
    return y, nacc, nrej, nfev


@njit(fastmath=False, cache=True)
def rk4_integrate(p, y0, t0, t1, dt, dt_out, rec):
    n = NS
    nsteps = int(np.round((t1 - t0) / dt))
    nsub = int(np.round(dt_out / dt))
    if nsub < 1:
        nsub = 1
    y = y0.copy()
    k1 = np.empty(n); k2 = np.empty(n); k3 = np.empty(n); k4 = np.empty(n)
    yt = np.empty(n)
    work = np.empty(NWORK)
    l6 = np.empty(6)
    nrec = rec.shape[0]
    krec = 0
    if nrec > 0:
        leg_lengths_nb(y, p, l6)
        for c in range(6):
            rec[0, c] = l6[c]
        krec = 1
    for s in range(nsteps):
        t = t0 + s * dt
        vector_field_nb(t, y, p, k1, work)
        for k in range(n):
            yt[k] = y[k] + 0.5 * dt * k1[k]
        vector_field_nb(t + 0.5 * dt, yt, p, k2, work)
        for k in range(n):
            yt[k] = y[k] + 0.5 * dt * k2[k]
        vector_field_nb(t + 0.5 * dt, yt, p, k3, work)
        for k in range(n):
            yt[k] = y[k] + dt * k3[k]
        vector_field_nb(t + dt, yt, p, k4, work)
        for k in range(n):
            y[k] += dt / 6.0 * (k1[k] + 2.0 * k2[k] + 2.0 * k3[k] + k4[k])
        if krec < nrec and (s + 1) % nsub == 0:
            leg_lengths_nb(y, p, l6)
            for c in range(6):
                rec[krec, c] = l6[c]
            krec += 1
    return y, nsteps


@njit(fastmath=False, cache=True, parallel=True)
def simulate_batch_dp5(params_batch, y0_batch, t1, rtol):
    B = params_batch.shape[0]
    Y = np.empty((B, NS))
    steps = np.empty(B, dtype=np.int64)
    scale = typical_scale_nb()
    for b in prange(B):
        atol = rtol * scale
        rec = np.empty((0, 6))
        yb, na, nr, nf = dp5_integrate(params_batch[b], y0_batch[b], 0.0, t1, rtol, atol, 1.0,
                                       rec, 0.04, 10_000_000)
        for k in range(NS):
            Y[b, k] = yb[k]
        steps[b] = na
    return Y, steps


@njit(fastmath=False, cache=True, parallel=True)
def simulate_batch_rk4(params_batch, y0_batch, t1, dt):
    B = params_batch.shape[0]
    Y = np.empty((B, NS))
    steps = np.empty(B, dtype=np.int64)
    for b in prange(B):
        rec = np.empty((0, 6))
        yb, ns = rk4_integrate(params_batch[b], y0_batch[b], 0.0, t1, dt, dt, rec)
        for k in range(NS):
            Y[b, k] = yb[k]
        steps[b] = ns
    return Y, steps

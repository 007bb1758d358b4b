"""Independent Numba baseline of the DDTS active-table model: the model itself (no ddts_jax
import); the integrators are in numba_model.py, which re-exports everything here.

The vector field is written scalar-style, allocation-free: it writes into `out` (90,) and uses
a caller-supplied scratch buffer `work` (NWORK,).  Parameters (facility + command) are packed
into one flat float64 array by `pack_params`.  API: see numba_model.py.
"""
from __future__ import annotations

import numpy as np
from numba import njit

NS = 90

# ---------------------------------------------------------------- packed parameter layout
I_MT, I_IXX, I_IYY, I_IZZ, I_IXY, I_IXZ, I_IYZ, I_G = 0, 1, 2, 3, 4, 5, 6, 7
I_L0, I_LC, I_LR, I_EI, I_MP, I_IAC, I_ZE, I_IP, I_MQ = 8, 9, 10, 11, 12, 13, 14, 15, 16
I_BE, I_A1, I_A2, I_V01, I_V02, I_KC, I_CP = 17, 18, 19, 20, 21, 22, 23
I_BP, I_FF, I_VBW = 24, 25, 26
I_KF, I_KRC, I_KR, I_KG, I_KPF, I_WPF1, I_WPF = 27, 28, 29, 30, 31, 32, 33
I_ALPHA, I_BETA, I_WV, I_ZV, I_WS, I_ZS = 34, 35, 36, 37, 38, 39
I_BEND, I_HP = 40, 41
I_RA = 42        # 18 values, row-major (leg, xyz)
I_YF = 60        # 6
I_ZF = 66        # 6
I_CTYPE = 72     # 0 static, 1 sine, 2 constant velocity
I_WC = 73
I_X0 = 74        # 6
I_DEL = 80       # 6
I_RATE = 86      # 6
I_FEXT = 92      # 3
I_MEXT = 95      # 3
I_WF = 98
NP = 99

# ---------------------------------------------------------------- work buffer layout
W_J, W_GY, W_GZ = 0, 36, 72          # (6 legs x 6)
W_S = 108                            # 6x6 Schur matrix (lower triangle used)
W_RHS = 144                          # 6
W_LP = 150                           # 6
W_LD = 156                           # 6
W_R = 162                            # 6  l_c / l_p
W_CE = 168                           # 12 bending generalized forces
W_RS = 180                           # 18 r_s (inertial)
W_A6 = 198                           # 6 table accelerations
NWORK = 204

_CTYPES = {"static": 0, "sine": 1, "constant_velocity": 2}


def pack_params(P, C) -> np.ndarray:
    """Flat parameter vector from numpy_model.load_facility / load_command dicts."""
    if P.get("velocity_terms", "seed") != "seed":
        raise NotImplementedError("velocity_terms = 'seed' only")
    p = np.zeros(NP)
    for idx, key in [(I_MT, "m_T"), (I_IXX, "I_xx"), (I_IYY, "I_yy"), (I_IZZ, "I_zz"),
                     (I_IXY, "I_xy"), (I_IXZ, "I_xz"), (I_IYZ, "I_yz"), (I_G, "g"),
                     (I_L0, "l_0"), (I_LC, "l_c"), (I_LR, "l_r"), (I_EI, "EI_r"),
                     (I_MP, "m_p"), (I_IAC, "I_Ac"), (I_ZE, "zeta_e"),
                     (I_BE, "beta_e"), (I_A1, "A_1"), (I_A2, "A_2"), (I_V01, "V_01"),
                     (I_V02, "V_02"), (I_KC, "K_c"), (I_CP, "C_p"),
                     (I_BP, "B_p"), (I_FF, "F_f"), (I_VBW, "v_bw"),
                     (I_KF, "K_f"), (I_KRC, "K_rc"), (I_KR, "K_r"), (I_KG, "K_g"),
                     (I_KPF, "K_pf"), (I_WPF1, "omega_pf1"), (I_WPF, "omega_pf"),
                     (I_ALPHA, "alpha"), (I_BETA, "beta"), (I_WV, "omega_v"), (I_ZV, "zeta_v"),
                     (I_WS, "omega_s"), (I_ZS, "zeta_s")]:
        p[idx] = float(P[key])
    p[I_IP] = P["m_p"] * P["l_r"] ** 2 / 12.0
    p[I_MQ] = P["I_Ac"] / P["l_c"] ** 2 + P["m_p"] / 2.0
    p[I_BEND] = 1.0 if P["bending"] else 0.0
    p[I_HP] = 0.0 if P["hp_form"] == "consistent" else 1.0
    p[I_RA:I_RA + 18] = np.asarray(P["r_a"], dtype=np.float64).reshape(18)
    p[I_YF:I_YF + 6] = P["y_f"]
    p[I_ZF:I_ZF + 6] = P["z_f"]
    p[I_CTYPE] = _CTYPES[C["type"]]
    p[I_WC] = C["omega_c"]
    p[I_X0:I_X0 + 6] = C["x0"]
    p[I_DEL:I_DEL + 6] = C["delta"]
    p[I_RATE:I_RATE + 6] = C["rate"]
    p[I_FEXT:I_FEXT + 3] = C["F_ext"]
    p[I_MEXT:I_MEXT + 3] = C["M_ext"]
    p[I_WF] = C["omega_F"]
    return p


def pack_from_files(facility_toml, command_toml) -> np.ndarray:
    import numpy_model as nm
    return pack_params(nm.load_facility(facility_toml), nm.load_command(command_toml))


@njit(fastmath=False, cache=True)
def typical_scale_nb():
    s = np.empty(NS)
    for k in range(NS):
        if k < 3:
            s[k] = 1.0
        elif k < 12:
            s[k] = 0.1
        elif k < 24:
            s[k] = 1e-5
        elif k < 36:
            s[k] = 1e-2
        elif k < 48:
            s[k] = 1e6
        elif k < 54:
            s[k] = 1.0
        elif k < 60:
            s[k] = 0.1
        elif k < 78:
            s[k] = 0.01
        elif k < 84:
            s[k] = 1e-3
        else:
            s[k] = 1.0
    return s


@njit(fastmath=False, cache=True)
def leg_lengths_nb(y, p, out6):
    th, ps, ph = y[3], y[4], y[5]
    ct, st = np.cos(th), np.sin(th)
    cs, ss = np.cos(ps), np.sin(ps)
    cf, sf = np.cos(ph), np.sin(ph)
    A00 = ct * cs; A01 = -cf * ct * ss + st * sf; A02 = sf * ct * ss + cf * st
    A10 = ss; A11 = cf * cs; A12 = -sf * cs
    A20 = -st * cs; A21 = cf * st * ss + sf * ct; A22 = -sf * st * ss + cf * ct
    for i in range(6):
        rx = p[I_RA + 3 * i]; ry = p[I_RA + 3 * i + 1]; rz = p[I_RA + 3 * i + 2]
        sx = y[0] + A00 * rx + A01 * ry + A02 * rz
        sy = y[1] + A10 * rx + A11 * ry + A12 * rz - p[I_YF + i]
        sz = y[2] + A20 * rx + A21 * ry + A22 * rz - p[I_ZF + i]
        out6[i] = np.sqrt(sx * sx + sy * sy + sz * sz)


@njit(fastmath=False, cache=True)
def vector_field_nb(t, y, p, out, w):
    # ---------------- rotation (eq 4)
    th, ps, ph = y[3], y[4], y[5]
    ct, st = np.cos(th), np.sin(th)
    cs, ss = np.cos(ps), np.sin(ps)
    cf, sf = np.cos(ph), np.sin(ph)
    A00 = ct * cs; A01 = -cf * ct * ss + st * sf; A02 = sf * ct * ss + cf * st
    A10 = ss; A11 = cf * cs; A12 = -sf * cs
    A20 = -st * cs; A21 = cf * st * ss + sf * ct; A22 = -sf * st * ss + cf * ct
    v0, v1, v2 = y[6], y[7], y[8]
    w0, w1, w2 = y[9], y[10], y[11]

    mT = p[I_MT]
    Ixx = p[I_IXX]; Iyy = p[I_IYY]; Izz = p[I_IZZ]
    Ixy = p[I_IXY]; Ixz = p[I_IXZ]; Iyz = p[I_IYZ]
    bending = p[I_BEND] > 0.5
    mq = p[I_MQ]; lcs = p[I_LC]; lr = p[I_LR]; mp = p[I_MP]
    A1 = p[I_A1]; A2 = p[I_A2]

    # ---------------- table block of M (lower triangle) and C
    for k in range(36):
        w[W_S + k] = 0.0
    w[W_S + 0] = mT
    w[W_S + 7] = mT
    w[W_S + 14] = mT
    w[W_S + 21] = Ixx
    w[W_S + 27] = -Ixy; w[W_S + 28] = Iyy
    w[W_S + 33] = -Ixz; w[W_S + 34] = -Iyz; w[W_S + 35] = Izz
    # I_T w
    Iw0 = Ixx * w0 - Ixy * w1 - Ixz * w2
    Iw1 = -Ixy * w0 + Iyy * w1 - Iyz * w2
    Iw2 = -Ixz * w0 - Iyz * w1 + Izz * w2
    sF = np.sin(p[I_WF] * t)
    mg = mT * p[I_G]
    w[W_RHS + 0] = mg * A00 + p[I_FEXT] * sF - mT * (w1 * v2 - w2 * v1)
    w[W_RHS + 1] = mg * A01 + p[I_FEXT + 1] * sF - mT * (w2 * v0 - w0 * v2)
    w[W_RHS + 2] = mg * A02 + p[I_FEXT + 2] * sF - mT * (w0 * v1 - w1 * v0)
    w[W_RHS + 3] = p[I_MEXT] * sF - (w1 * Iw2 - w2 * Iw1)
    w[W_RHS + 4] = p[I_MEXT + 1] * sF - (w2 * Iw0 - w0 * Iw2)
    w[W_RHS + 5] = p[I_MEXT + 2] * sF - (w0 * Iw1 - w1 * Iw0)

    # ---------------- legs: geometry, forces, mass contributions
    for i in range(6):
        rx = p[I_RA + 3 * i]; ry = p[I_RA + 3 * i + 1]; rz = p[I_RA + 3 * i + 2]
        sx = y[0] + A00 * rx + A01 * ry + A02 * rz
        sy = y[1] + A10 * rx + A11 * ry + A12 * rz - p[I_YF + i]
        sz = y[2] + A20 * rx + A21 * ry + A22 * rz - p[I_ZF + i]
        w[W_RS + 3 * i] = sx; w[W_RS + 3 * i + 1] = sy; w[W_RS + 3 * i + 2] = sz
        lp = np.sqrt(sx * sx + sy * sy + sz * sz)
        rho = np.sqrt(sy * sy + sz * sz)
        # TI columns
        c1x = sx / lp; c1y = sy / lp; c1z = sz / lp
        c2x = 0.0; c2y = sz / rho; c2z = -sy / rho
        c3x = -rho / lp; c3y = sx * sy / (lp * rho); c3z = sx * sz / (lp * rho)
        # rows of T_i = A^T c_k
        t1x = A00 * c1x + A10 * c1y + A20 * c1z
        t1y = A01 * c1x + A11 * c1y + A21 * c1z
        t1z = A02 * c1x + A12 * c1y + A22 * c1z
        t2x = A00 * c2x + A10 * c2y + A20 * c2z
        t2y = A01 * c2x + A11 * c2y + A21 * c2z
        t2z = A02 * c2x + A12 * c2y + A22 * c2z
        t3x = A00 * c3x + A10 * c3y + A20 * c3z
        t3y = A01 * c3x + A11 * c3y + A21 * c3z
        t3z = A02 * c3x + A12 * c3y + A22 * c3z
        bJ = W_J + 6 * i; bY = W_GY + 6 * i; bZ = W_GZ + 6 * i
        w[bJ] = t1x; w[bJ + 1] = t1y; w[bJ + 2] = t1z
        w[bJ + 3] = ry * t1z - rz * t1y; w[bJ + 4] = rz * t1x - rx * t1z; w[bJ + 5] = rx * t1y - ry * t1x
        w[bY] = t2x; w[bY + 1] = t2y; w[bY + 2] = t2z
        w[bY + 3] = ry * t2z - rz * t2y; w[bY + 4] = rz * t2x - rx * t2z; w[bY + 5] = rx * t2y - ry * t2x
        w[bZ] = t3x; w[bZ + 1] = t3y; w[bZ + 2] = t3z
        w[bZ + 3] = ry * t3z - rz * t3y; w[bZ + 4] = rz * t3x - rx * t3z; w[bZ + 5] = rx * t3y - ry * t3x
        ld = (w[bJ] * v0 + w[bJ + 1] * v1 + w[bJ + 2] * v2
              + w[bJ + 3] * w0 + w[bJ + 4] * w1 + w[bJ + 5] * w2)
        w[W_LP + i] = lp
        w[W_LD + i] = ld
        # actuator properties
        IA = p[I_IAC] + p[I_IP] + mp * (lp - 0.5 * lr) ** 2
        # friction / force
        CF = ld / p[I_VBW]
        if CF > 1.0:
            CF = 1.0
        elif CF < -1.0:
            CF = -1.0
        Fp = A1 * y[36 + i] - A2 * y[42 + i] - p[I_BP] * ld - CF * p[I_FF]
        for k in range(6):
            w[W_RHS + k] += Fp * w[bJ + k]
        r = lcs / lp
        w[W_R + i] = r
        g2 = IA / (lp * lp)
        if bending:
            lr1 = lp - lcs
            ke = 3.0 * p[I_EI] * lp * lp / (lr1 * lr1 * lcs * lcs * lr)
            we = np.sqrt(ke / mq)
            cdamp = 2.0 * p[I_ZE] * we * mq
            cey = -ke * y[12 + 2 * i] - cdamp * y[24 + 2 * i]
            cez = -ke * y[13 + 2 * i] - cdamp * y[25 + 2 * i]
            w[W_CE + 2 * i] = cey
            w[W_CE + 2 * i + 1] = cez
            g2 = g2 - mq * r * r
            for k in range(6):
                w[W_RHS + k] -= r * (cey * w[bY + k] + cez * w[bZ + k])
        for a in range(6):
            ja = mp * w[bJ + a]; ya = g2 * w[bY + a]; za = g2 * w[bZ + a]
            for b in range(a + 1):
                w[W_S + 6 * a + b] += ja * w[bJ + b] + ya * w[bY + b] + za * w[bZ + b]

    # ---------------- Cholesky solve S a6 = rhs (in place, lower triangle)
    for j in range(6):
        d = w[W_S + 7 * j]
        for k in range(j):
            d -= w[W_S + 6 * j + k] * w[W_S + 6 * j + k]
        d = np.sqrt(d)
        w[W_S + 7 * j] = d
        for i2 in range(j + 1, 6):
            s = w[W_S + 6 * i2 + j]
            for k in range(j):
                s -= w[W_S + 6 * i2 + k] * w[W_S + 6 * j + k]
            w[W_S + 6 * i2 + j] = s / d
    for i2 in range(6):                       # forward
        s = w[W_RHS + i2]
        for k in range(i2):
            s -= w[W_S + 6 * i2 + k] * w[W_A6 + k]
        w[W_A6 + i2] = s / w[W_S + 7 * i2]
    for i2 in range(5, -1, -1):               # backward
        s = w[W_A6 + i2]
        for k in range(i2 + 1, 6):
            s -= w[W_S + 6 * k + i2] * w[W_A6 + k]
        w[W_A6 + i2] = s / w[W_S + 7 * i2]
    a0_, a1_, a2_ = w[W_A6], w[W_A6 + 1], w[W_A6 + 2]
    a3_, a4_, a5_ = w[W_A6 + 3], w[W_A6 + 4], w[W_A6 + 5]

    # ---------------- rigid-body kinematics
    out[0] = A00 * v0 + A01 * v1 + A02 * v2
    out[1] = A10 * v0 + A11 * v1 + A12 * v2
    out[2] = A20 * v0 + A21 * v1 + A22 * v2
    tps = ss / cs
    out[3] = (cf * w1 - sf * w2) / cs
    out[4] = sf * w1 + cf * w2
    out[5] = w0 - cf * tps * w1 + sf * tps * w2
    for k in range(6):
        out[6 + k] = w[W_A6 + k]

    # ---------------- command (eqs 15-18, notes 4.2)
    ctype = p[I_CTYPE]
    wc = p[I_WC]
    if ctype == 1.0:
        sn = np.sin(wc * t); cn = np.cos(wc * t)
        f0 = sn; f1 = wc * cn; f2 = -wc * wc * sn
        ex = p[I_X0] + p[I_DEL] * f0; ey = p[I_X0 + 1] + p[I_DEL + 1] * f0; ez = p[I_X0 + 2] + p[I_DEL + 2] * f0
        eth = p[I_X0 + 3] + p[I_DEL + 3] * f0; eps = p[I_X0 + 4] + p[I_DEL + 4] * f0; eph = p[I_X0 + 5] + p[I_DEL + 5] * f0
        dx = p[I_DEL] * f1; dyy = p[I_DEL + 1] * f1; dz = p[I_DEL + 2] * f1
        dth = p[I_DEL + 3] * f1; dps = p[I_DEL + 4] * f1; dph = p[I_DEL + 5] * f1
        ddx = p[I_DEL] * f2; ddy = p[I_DEL + 1] * f2; ddz = p[I_DEL + 2] * f2
        ddth = p[I_DEL + 3] * f2; ddps = p[I_DEL + 4] * f2; ddph = p[I_DEL + 5] * f2
    elif ctype == 2.0:
        ex = p[I_X0] + p[I_RATE] * t; ey = p[I_X0 + 1] + p[I_RATE + 1] * t; ez = p[I_X0 + 2] + p[I_RATE + 2] * t
        eth = p[I_X0 + 3] + p[I_RATE + 3] * t; eps = p[I_X0 + 4] + p[I_RATE + 4] * t
        eph = p[I_X0 + 5] + p[I_RATE + 5] * t
        dx = p[I_RATE]; dyy = p[I_RATE + 1]; dz = p[I_RATE + 2]
        dth = p[I_RATE + 3]; dps = p[I_RATE + 4]; dph = p[I_RATE + 5]
        ddx = 0.0; ddy = 0.0; ddz = 0.0; ddth = 0.0; ddps = 0.0; ddph = 0.0
    else:
        ex = p[I_X0]; ey = p[I_X0 + 1]; ez = p[I_X0 + 2]
        eth = p[I_X0 + 3]; eps = p[I_X0 + 4]; eph = p[I_X0 + 5]
        dx = 0.0; dyy = 0.0; dz = 0.0; dth = 0.0; dps = 0.0; dph = 0.0
        ddx = 0.0; ddy = 0.0; ddz = 0.0; ddth = 0.0; ddps = 0.0; ddph = 0.0
    cct, cst = np.cos(eth), np.sin(eth)
    ccs, css = np.cos(eps), np.sin(eps)
    ccf, csf = np.cos(eph), np.sin(eph)
    B00 = cct * ccs; B01 = -ccf * cct * css + cst * csf; B02 = csf * cct * css + ccf * cst
    B10 = css; B11 = ccf * ccs; B12 = -csf * ccs
    B20 = -cst * ccs; B21 = ccf * cst * css + csf * cct; B22 = -csf * cst * css + ccf * cct
    wcx = dph + css * dth
    wcy = ccf * ccs * dth + csf * dps
    wcz = -csf * ccs * dth + ccf * dps
    wdx = ddph + css * ddth + ccs * dps * dth
    wdy = ccf * ccs * ddth + csf * ddps + dth * (-csf * dph * ccs - ccf * css * dps) + ccf * dph * dps
    wdz = -csf * ccs * ddth + ccf * ddps + dth * (-ccf * dph * ccs + csf * css * dps) - csf * dph * dps

    # ---------------- per-leg: bending, servo, hydraulics
    Kf = p[I_KF]; Krc = p[I_KRC]; Kr = p[I_KR]; Kg = p[I_KG]
    ws = p[I_WS]; zs = p[I_ZS]; beta = p[I_BETA]; alpha = p[I_ALPHA]
    wv = p[I_WV]; zv = p[I_ZV]; wpf1 = p[I_WPF1]; wpf = p[I_WPF]; Kpf = p[I_KPF]
    hp_lit = p[I_HP] > 0.5
    be = p[I_BE]; Kc = p[I_KC]; Cp = p[I_CP]; l0 = p[I_L0]
    for i in range(6):
        bY = W_GY + 6 * i; bZ = W_GZ + 6 * i
        lp = w[W_LP + i]; ld = w[W_LD + i]
        if bending:
            r = w[W_R + i]
            gya = (w[bY] * a0_ + w[bY + 1] * a1_ + w[bY + 2] * a2_
                   + w[bY + 3] * a3_ + w[bY + 4] * a4_ + w[bY + 5] * a5_)
            gza = (w[bZ] * a0_ + w[bZ + 1] * a1_ + w[bZ + 2] * a2_
                   + w[bZ + 3] * a3_ + w[bZ + 4] * a4_ + w[bZ + 5] * a5_)
            out[12 + 2 * i] = y[24 + 2 * i]
            out[13 + 2 * i] = y[25 + 2 * i]
            out[24 + 2 * i] = w[W_CE + 2 * i] / mq - r * gya
            out[25 + 2 * i] = w[W_CE + 2 * i + 1] / mq - r * gza
        else:
            out[12 + 2 * i] = 0.0
            out[13 + 2 * i] = 0.0
            out[24 + 2 * i] = 0.0
            out[25 + 2 * i] = 0.0
        rx = p[I_RA + 3 * i]; ry = p[I_RA + 3 * i + 1]; rz = p[I_RA + 3 * i + 2]
        # commanded leg (eqs 19-21, notes 4.2)
        qx = wcy * rz - wcz * ry; qy = wcz * rx - wcx * rz; qz = wcx * ry - wcy * rx      # wc x ra
        ax = wdy * rz - wdz * ry + (wcy * qz - wcz * qy)
        ay = wdz * rx - wdx * rz + (wcz * qx - wcx * qz)
        az = wdx * ry - wdy * rx + (wcx * qy - wcy * qx)
        csx = ex + B00 * rx + B01 * ry + B02 * rz
        csy = ey + B10 * rx + B11 * ry + B12 * rz - p[I_YF + i]
        csz = ez + B20 * rx + B21 * ry + B22 * rz - p[I_ZF + i]
        cdx = dx + B00 * qx + B01 * qy + B02 * qz
        cdy = dyy + B10 * qx + B11 * qy + B12 * qz
        cdz = dz + B20 * qx + B21 * qy + B22 * qz
        cax = ddx + B00 * ax + B01 * ay + B02 * az
        cay = ddy + B10 * ax + B11 * ay + B12 * az
        caz = ddz + B20 * ax + B21 * ay + B22 * az
        lcm = np.sqrt(csx * csx + csy * csy + csz * csz)
        lcmd = (csx * cdx + csy * cdy + csz * cdz) / lcm
        lcmdd = (cdx * cdx + cdy * cdy + cdz * cdz + csx * cax + csy * cay + csz * caz - lcmd * lcmd) / lcm
        delta = Kf * lcm + Krc * lcmd
        deltad = Kf * lcmd + Krc * lcmdd
        # position feedback filter (eqs 23-24)
        if ws >= 1.0:
            xs = y[48 + i]; xsd = y[54 + i]
            xsdd = ws * ws * (lp - 2.0 * zs / ws * xsd - xs)
            out[48 + i] = xsd
            out[54 + i] = xsdd
        else:
            xs = lp; xsd = ld
            # exact actuator acceleration (notes 4.4)
            ux = w1 * rz - w2 * ry; uy = w2 * rx - w0 * rz; uz = w0 * ry - w1 * rx        # w x ra
            bx = v0 + ux; by = v1 + uy; bz = v2 + uz
            aax = a0_ + (w1 * v2 - w2 * v1) + (a4_ * rz - a5_ * ry) + (w1 * uz - w2 * uy)
            aay = a1_ + (w2 * v0 - w0 * v2) + (a5_ * rx - a3_ * rz) + (w2 * ux - w0 * uz)
            aaz = a2_ + (w0 * v1 - w1 * v0) + (a3_ * ry - a4_ * rx) + (w0 * uy - w1 * ux)
            rdx = A00 * bx + A01 * by + A02 * bz
            rdy = A10 * bx + A11 * by + A12 * bz
            rdz = A20 * bx + A21 * by + A22 * bz
            rax_ = A00 * aax + A01 * aay + A02 * aaz
            ray_ = A10 * aax + A11 * aay + A12 * aaz
            raz_ = A20 * aax + A21 * aay + A22 * aaz
            sx = w[W_RS + 3 * i]; sy = w[W_RS + 3 * i + 1]; sz = w[W_RS + 3 * i + 2]
            xsdd = (rdx * rdx + rdy * rdy + rdz * rdz + sx * rax_ + sy * ray_ + sz * raz_ - ld * ld) / lp
            out[48 + i] = 0.0
            out[54 + i] = 0.0
        p1 = y[36 + i]; p2 = y[42 + i]
        a0s = y[60 + i]; a1s = y[66 + i]
        a0d = wpf1 * (Kpf * (p1 - p2) - a0s)
        if hp_lit:
            a1d = wpf * (a0d - a1s)
        else:
            a1d = a0d - wpf * a1s
        out[60 + i] = a0d
        out[66 + i] = a1d
        if beta >= 1.0:
            e = y[72 + i]
            out[72 + i] = beta * ((deltad - a1d - Kr * xsdd - Kf * xsd) / alpha
                                  + (delta - a1s - Kr * xsd - Kf * xs) - e)
        else:
            e = delta - a1s - Kr * xsd - Kf * xs
            out[72 + i] = 0.0
        if wv >= 1.0:
            Q0 = y[78 + i]; Q0d = y[84 + i]
            out[78 + i] = Q0d
            out[84 + i] = wv * wv * (Kg * e - 2.0 * zv / wv * Q0d - Q0)
        else:
            Q0 = Kg * e
            out[78 + i] = 0.0
            out[84 + i] = 0.0
        # hydraulics (eqs 39-40)
        V1 = p[I_V01] + A1 * (lp - l0)
        V2 = p[I_V02] - A2 * (lp - l0)
        leak = Cp * (p1 - p2)
        out[36 + i] = be / V1 * (Q0 - 2.0 * Kc * p1 - leak - A1 * ld)
        out[42 + i] = be / V2 * (-Q0 - 2.0 * Kc * p2 + leak + A2 * ld)


def vector_field(t, y, p):
    out = np.empty(NS)
    work = np.empty(NWORK)
    vector_field_nb(float(t), np.ascontiguousarray(y, dtype=np.float64), p, out, work)
    return out

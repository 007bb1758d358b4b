"""Independent plain-NumPy baseline of the DDTS active-table model.

Written from /work/shared/design/model-notes.md and the seed document only (no import of
ddts_jax), so that it can cross-check the JAX implementation.

State: the flat 90-vector of model-notes section 1.  Conventions (see model-notes):

* A = Ry(theta) Rz(psi) Rx(phi)  (table -> inertial), rdot_I = A v_T.
* r_s_i = r_I + A r_a_i - (0, y_f_i, z_f_i), l_p = |r_s|, TI_i per eq 10 (corrected),
  T_i = TI_i^T A, J_i = [T_i1; r_a x T_i1], Gy_i = [T_i2; r_a x T_i2], Gz_i = [T_i3; r_a x T_i3].
* M udot = C with M per notes 4.5 and C per notes 4.6 ("seed" velocity terms only).
* Hydraulics eq 40, force eq 41/43, servo eqs 22-29 with the notes' errata.

Public API
----------
load_facility(path) -> dict
load_command(path) -> dict
typical_scale() -> (90,) ndarray
rest_state(P, C, mode="command_pose"|"equilibrium") -> (90,) ndarray   (notes 4.8)
vector_field(t, y, P, C) -> (90,) ndarray
accelerations(t, y, P, C, method="schur"|"dense") -> (18,) ndarray  (udot)
mass_matrix_and_forces(t, y, P, C) -> (M (18,18) or (6,6), Cvec)
command(t, C) -> (E, Edot, Eddot)          pose order (x_I, y_I, z_I, theta, psi, phi)
leg_lengths(y, P) -> (6,) ndarray
"""
from __future__ import annotations

import tomllib

import numpy as np

NS = 90
# state slices (model-notes section 1)
S_POS = slice(0, 3)
S_EUL = slice(3, 6)
S_V = slice(6, 9)
S_W = slice(9, 12)
S_Q = slice(12, 24)
S_QD = slice(24, 36)
S_P1 = slice(36, 42)
S_P2 = slice(42, 48)
S_XS = slice(48, 54)
S_XSD = slice(54, 60)
S_A0 = slice(60, 66)
S_A1 = slice(66, 72)
S_E = slice(72, 78)
S_Q0 = slice(78, 84)
S_Q0D = slice(84, 90)

_SCALARS = {
    "table": ["m_T", "I_xx", "I_yy", "I_zz", "I_xy", "I_xz", "I_yz", "g"],
    "actuator": ["l_0", "l_pm", "l_c", "l_r", "EI_r", "m_p", "I_Ac", "zeta_e"],
    "hydraulics": ["beta_e", "A_1", "A_2", "V_01", "V_02", "K_c", "C_p"],
    "friction": ["B_p", "F_f", "v_bw"],
    "servo": ["K_f", "K_rc", "K_r", "K_g", "K_pf", "omega_pf1", "omega_pf", "alpha", "beta",
              "omega_v", "zeta_v", "omega_s", "zeta_s"],
}


def load_facility(path) -> dict:
    """Read a facility TOML into a flat dict (floats, (6,3)/(6,) float64 arrays, flags)."""
    with open(path, "rb") as fh:
        d = tomllib.load(fh)
    P = {}
    for sec, names in _SCALARS.items():
        for n in names:
            P[n] = float(d[sec][n])
    g = d["geometry"]
    P["r_a"] = np.asarray(g["r_a"], dtype=np.float64).reshape(6, 3)
    P["y_f"] = np.asarray(g["y_f"], dtype=np.float64).reshape(6)
    P["z_f"] = np.asarray(g["z_f"], dtype=np.float64).reshape(6)
    m = d.get("model", {})
    P["bending"] = bool(m.get("bending", True))
    P["velocity_terms"] = str(m.get("velocity_terms", "seed"))
    P["hp_form"] = str(m.get("hp_form", "consistent"))
    if P["velocity_terms"] != "seed":
        raise NotImplementedError("baseline implements velocity_terms = 'seed' only")
    if P["hp_form"] not in ("consistent", "seed_literal"):
        raise ValueError("hp_form must be 'consistent' or 'seed_literal'")
    # derived constants
    P["I_T"] = np.array([[P["I_xx"], -P["I_xy"], -P["I_xz"]],
                         [-P["I_xy"], P["I_yy"], -P["I_yz"]],
                         [-P["I_xz"], -P["I_yz"], P["I_zz"]]])
    P["I_p"] = P["m_p"] * P["l_r"] ** 2 / 12.0
    P["m_q"] = P["I_Ac"] / P["l_c"] ** 2 + P["m_p"] / 2.0
    P["f"] = np.stack([np.zeros(6), P["y_f"], P["z_f"]], axis=1)  # (6,3) floor joints
    return P


def load_command(path) -> dict:
    """Read a command TOML.  Pose vectors are ordered (x_I, y_I, z_I, theta, psi, phi)."""
    with open(path, "rb") as fh:
        d = tomllib.load(fh)
    c = d["command"]
    C = {"type": str(c["type"]), "omega_c": float(c.get("omega_c", 0.0))}
    if C["type"] not in ("sine", "constant_velocity", "static"):
        raise NotImplementedError(f"command type {C['type']!r} not supported by the baseline")
    C["x0"] = np.array([c.get(k, 0.0) for k in ("x_I0", "y_I0", "z_I0", "theta_0", "psi_0", "phi_0")],
                       dtype=np.float64)
    C["delta"] = np.array([c.get(k, 0.0) for k in ("delta_x_I", "delta_y_I", "delta_z_I",
                                                    "delta_theta", "delta_psi", "delta_phi")],
                          dtype=np.float64)
    C["rate"] = np.array([c.get(k, 0.0) for k in ("delta_xdot_I", "delta_ydot_I", "delta_zdot_I",
                                                   "delta_thetadot", "delta_psidot", "delta_phidot")],
                         dtype=np.float64)
    e = d.get("external", {})
    C["F_ext"] = np.asarray(e.get("F_ext", [0.0, 0.0, 0.0]), dtype=np.float64)
    C["M_ext"] = np.asarray(e.get("M_ext", [0.0, 0.0, 0.0]), dtype=np.float64)
    C["omega_F"] = float(e.get("omega_F", 0.0))
    return C


def typical_scale() -> np.ndarray:
    s = np.empty(NS)
    s[0:3] = 1.0
    s[3:6] = 0.1
    s[6:9] = 0.1
    s[9:12] = 0.1
    s[12:24] = 1e-5
    s[24:36] = 1e-2
    s[36:48] = 1e6
    s[48:54] = 1.0
    s[54:60] = 0.1
    s[60:66] = 0.01
    s[66:72] = 0.01
    s[72:78] = 0.01
    s[78:84] = 1e-3
    s[84:90] = 1.0
    return s


# ----------------------------------------------------------------------------- kinematics

def rot_A(theta, psi, phi):
    """Eq 4: A = Ry(theta) Rz(psi) Rx(phi), table -> inertial."""
    ct, st = np.cos(theta), np.sin(theta)
    cs, ss = np.cos(psi), np.sin(psi)
    cf, sf = np.cos(phi), np.sin(phi)
    return np.array([
        [ct * cs, -cf * ct * ss + st * sf, sf * ct * ss + cf * st],
        [ss, cf * cs, -sf * cs],
        [-st * cs, cf * st * ss + sf * ct, -sf * st * ss + cf * ct],
    ])


def euler_rates(eul, w):
    """Notes 4.1: (thetadot, psidot, phidot) from body rates."""
    theta, psi, phi = eul
    cf, sf = np.cos(phi), np.sin(phi)
    cs, tp = np.cos(psi), np.tan(psi)
    return np.array([(cf * w[1] - sf * w[2]) / cs,
                     sf * w[1] + cf * w[2],
                     w[0] - cf * tp * w[1] + sf * tp * w[2]])


def body_rates(eul, euld):
    """Eq 18 / notes 4.1: omega = H(E) Edot with Edot ordered (theta, psi, phi)."""
    theta, psi, phi = eul
    td, pd, fd = euld
    cf, sf = np.cos(phi), np.sin(phi)
    cs, ss = np.cos(psi), np.sin(psi)
    return np.array([fd + ss * td, cf * cs * td + sf * pd, -sf * cs * td + cf * pd])


def body_rates_dot(eul, euld, euldd):
    """d/dt of body_rates: H Eddot + Hdot Edot."""
    theta, psi, phi = eul
    td, pd, fd = euld
    tdd, pdd, fdd = euldd
    cf, sf = np.cos(phi), np.sin(phi)
    cs, ss = np.cos(psi), np.sin(psi)
    return np.array([
        fdd + ss * tdd + cs * pd * td,
        cf * cs * tdd + sf * pdd + td * (-sf * fd * cs - cf * ss * pd) + cf * fd * pd,
        -sf * cs * tdd + cf * pdd + td * (-cf * fd * cs + sf * ss * pd) - sf * fd * pd,
    ])


def command(t, C):
    """Commanded pose, rate, acceleration (each (6,), order x_I, y_I, z_I, theta, psi, phi)."""
    typ = C["type"]
    if typ == "sine":
        w = C["omega_c"]
        s, c = np.sin(w * t), np.cos(w * t)
        return C["x0"] + C["delta"] * s, C["delta"] * w * c, -C["delta"] * w * w * s
    if typ == "constant_velocity":
        return C["x0"] + C["rate"] * t, C["rate"].copy(), np.zeros(6)
    if typ == "static":
        return C["x0"].copy(), np.zeros(6), np.zeros(6)
    raise NotImplementedError(typ)


def leg_command(t, P, C):
    """Commanded leg length, rate, acceleration (6,) each (eqs 17-21, notes 4.2)."""
    E, Ed, Edd = command(t, C)
    Ac = rot_A(*E[3:6])
    wc = body_rates(E[3:6], Ed[3:6])
    wcd = body_rates_dot(E[3:6], Ed[3:6], Edd[3:6])
    ra = P["r_a"]
    wxr = np.cross(wc, ra)                                # (6,3) table axes
    rs = E[0:3] + ra @ Ac.T - P["f"]
    rsd = Ed[0:3] + wxr @ Ac.T
    rsdd = Edd[0:3] + (np.cross(wcd, ra) + np.cross(wc, wxr)) @ Ac.T
    lc = np.sqrt(np.sum(rs * rs, axis=1))
    lcd = np.sum(rs * rsd, axis=1) / lc
    lcdd = (np.sum(rsd * rsd, axis=1) + np.sum(rs * rsdd, axis=1) - lcd ** 2) / lc
    return lc, lcd, lcdd


def _legs(y, P):
    """Per-leg geometry of the current state."""
    A = rot_A(*y[S_EUL])
    ra = P["r_a"]
    rs = y[S_POS] + ra @ A.T - P["f"]                     # (6,3) inertial
    lp = np.sqrt(np.sum(rs * rs, axis=1))
    rho = np.sqrt(rs[:, 1] ** 2 + rs[:, 2] ** 2)
    # TI columns (inertial components), eq 10 corrected
    c1 = rs / lp[:, None]
    c2 = np.stack([np.zeros(6), rs[:, 2] / rho, -rs[:, 1] / rho], axis=1)
    c3 = np.stack([-rho / lp, rs[:, 0] * rs[:, 1] / (lp * rho), rs[:, 0] * rs[:, 2] / (lp * rho)], axis=1)
    # rows of T_i = TI_i^T A  ->  row k = A^T col_k   (table axes)
    T1, T2, T3 = c1 @ A, c2 @ A, c3 @ A
    J = np.concatenate([T1, np.cross(ra, T1)], axis=1)    # (6,6)
    Gy = np.concatenate([T2, np.cross(ra, T2)], axis=1)
    Gz = np.concatenate([T3, np.cross(ra, T3)], axis=1)
    return A, rs, lp, J, Gy, Gz


def leg_lengths(y, P):
    A = rot_A(*y[S_EUL])
    rs = y[S_POS] + P["r_a"] @ A.T - P["f"]
    return np.sqrt(np.sum(rs * rs, axis=1))


def _actuator_props(lp, P):
    IA = P["I_Ac"] + P["I_p"] + P["m_p"] * (lp - 0.5 * P["l_r"]) ** 2
    lr1 = lp - P["l_c"]
    ke = 3.0 * P["EI_r"] * lp ** 2 / (lr1 ** 2 * P["l_c"] ** 2 * P["l_r"])
    we = np.sqrt(ke / P["m_q"])
    return IA, ke, we


def _mechanics(t, y, P, C):
    """Everything needed for M udot = C: returns dict of blocks."""
    A, rs, lp, J, Gy, Gz = _legs(y, P)
    v, w = y[S_V], y[S_W]
    u6 = np.concatenate([v, w])
    ldot = J @ u6
    IA, ke, we = _actuator_props(lp, P)
    p1, p2 = y[S_P1], y[S_P2]
    CF = np.clip(ldot / P["v_bw"], -1.0, 1.0)
    Fp = P["A_1"] * p1 - P["A_2"] * p2 - P["B_p"] * ldot - CF * P["F_f"]
    mT, IT = P["m_T"], P["I_T"]
    sF = np.sin(C["omega_F"] * t)
    C6 = Fp @ J
    C6[0:3] += A.T @ np.array([mT * P["g"], 0.0, 0.0]) + C["F_ext"] * sF - mT * np.cross(w, v)
    C6[3:6] += C["M_ext"] * sF - np.cross(w, IT @ w)
    M11 = np.zeros((6, 6))
    M11[0:3, 0:3] = mT * np.eye(3)
    M11[3:6, 3:6] = IT
    M11 += P["m_p"] * J.T @ J + (Gy.T * (IA / lp ** 2)) @ Gy + (Gz.T * (IA / lp ** 2)) @ Gz
    qe = y[S_Q].reshape(6, 2)
    qed = y[S_QD].reshape(6, 2)
    mq = P["m_q"]
    Ce = -ke[:, None] * qe - (2.0 * P["zeta_e"] * mq * we)[:, None] * qed   # (6,2)
    return dict(A=A, rs=rs, lp=lp, J=J, Gy=Gy, Gz=Gz, ldot=ldot, u6=u6, IA=IA, ke=ke, we=we,
                Fp=Fp, C6=C6, M11=M11, Ce=Ce)


def mass_matrix_and_forces(t, y, P, C):
    """Dense M (18x18; 6x6 when bending is off) and the generalized-force column C."""
    m = _mechanics(t, y, P, C)
    if not P["bending"]:
        return m["M11"], m["C6"]
    M = np.zeros((18, 18))
    M[0:6, 0:6] = m["M11"]
    k = P["m_q"] * P["l_c"] / m["lp"]
    for i in range(6):
        M[0:6, 6 + 2 * i] = k[i] * m["Gy"][i]
        M[0:6, 7 + 2 * i] = k[i] * m["Gz"][i]
    M[6:18, 0:6] = M[0:6, 6:18].T
    M[6:18, 6:18] = P["m_q"] * np.eye(12)
    Cv = np.concatenate([m["C6"], m["Ce"].reshape(12)])
    return M, Cv


def _udot_schur(m, P):
    """Schur-complement solve of M udot = C (bending block m_q I)."""
    if not P["bending"]:
        return np.linalg.solve(m["M11"], m["C6"]), np.zeros(12)
    lp, Gy, Gz, Ce = m["lp"], m["Gy"], m["Gz"], m["Ce"]
    mq, lc = P["m_q"], P["l_c"]
    r = lc / lp                                        # coupling / m_q
    # S = M11 - B B^T / m_q,  B[:,2i] = m_q r_i Gy_i
    S = m["M11"] - mq * ((Gy.T * r ** 2) @ Gy + (Gz.T * r ** 2) @ Gz)
    rhs = m["C6"] - (r * Ce[:, 0]) @ Gy - (r * Ce[:, 1]) @ Gz
    a6 = np.linalg.solve(S, rhs)
    ae = np.empty((6, 2))
    ae[:, 0] = Ce[:, 0] / mq - r * (Gy @ a6)
    ae[:, 1] = Ce[:, 1] / mq - r * (Gz @ a6)
    return a6, ae.reshape(12)


def accelerations(t, y, P, C, method="schur"):
    """udot (18,) = [vdot, wdot, bending accelerations] (bending part 0 when bending is off)."""
    if method == "dense":
        M, Cv = mass_matrix_and_forces(t, y, P, C)
        ud = np.linalg.solve(M, Cv)
        return ud if P["bending"] else np.concatenate([ud, np.zeros(12)])
    a6, ae = _udot_schur(_mechanics(t, y, P, C), P)
    return np.concatenate([a6, ae])


def vector_field(t, y, P, C):
    y = np.asarray(y, dtype=np.float64)
    m = _mechanics(t, y, P, C)
    a6, ae = _udot_schur(m, P)
    A, rs, lp, ldot = m["A"], m["rs"], m["lp"], m["ldot"]
    v, w = y[S_V], y[S_W]
    dy = np.zeros(NS)
    dy[S_POS] = A @ v
    dy[S_EUL] = euler_rates(y[S_EUL], w)
    dy[S_V] = a6[0:3]
    dy[S_W] = a6[3:6]
    if P["bending"]:
        dy[S_Q] = y[S_QD]
        dy[S_QD] = ae

    # ---- servo electronics
    lcm, lcmd, lcmdd = leg_command(t, P, C)
    Kf, Krc, Kr, Kg = P["K_f"], P["K_rc"], P["K_r"], P["K_g"]
    delta = Kf * lcm + Krc * lcmd
    deltad = Kf * lcmd + Krc * lcmdd
    ws = P["omega_s"]
    if ws >= 1.0:
        xs, xsd = y[S_XS], y[S_XSD]
        xsdd = ws * ws * (lp - 2.0 * P["zeta_s"] / ws * xsd - xs)
        dy[S_XS] = xsd
        dy[S_XSD] = xsdd
    else:
        xs, xsd = lp, ldot
        # exact actuator acceleration (notes 4.4)
        ra = P["r_a"]
        vdot, wdot = a6[0:3], a6[3:6]
        wxr = np.cross(w, ra)
        aa = vdot + np.cross(w, v) + np.cross(wdot, ra) + np.cross(w, wxr)     # (6,3)
        rsd = (v + wxr) @ A.T
        rsdd = aa @ A.T
        xsdd = (np.sum(rsd * rsd, axis=1) + np.sum(rs * rsdd, axis=1) - ldot ** 2) / lp
    p1, p2 = y[S_P1], y[S_P2]
    a0, a1 = y[S_A0], y[S_A1]
    a0d = P["omega_pf1"] * (P["K_pf"] * (p1 - p2) - a0)
    if P["hp_form"] == "consistent":
        a1d = a0d - P["omega_pf"] * a1
    else:
        a1d = P["omega_pf"] * (a0d - a1)
    dy[S_A0] = a0d
    dy[S_A1] = a1d
    beta = P["beta"]
    if beta >= 1.0:
        e = y[S_E]
        dy[S_E] = beta * ((deltad - a1d - Kr * xsdd - Kf * xsd) / P["alpha"]
                          + (delta - a1 - Kr * xsd - Kf * xs) - e)
    else:
        e = delta - a1 - Kr * xsd - Kf * xs
    wv = P["omega_v"]
    if wv >= 1.0:
        Q0, Q0d = y[S_Q0], y[S_Q0D]
        dy[S_Q0] = Q0d
        dy[S_Q0D] = wv * wv * (Kg * e - 2.0 * P["zeta_v"] / wv * Q0d - Q0)
    else:
        Q0 = Kg * e

    # ---- hydraulics (eq 40)
    V1 = P["V_01"] + P["A_1"] * (lp - P["l_0"])
    V2 = P["V_02"] - P["A_2"] * (lp - P["l_0"])
    leak = P["C_p"] * (p1 - p2)
    dy[S_P1] = P["beta_e"] / V1 * (Q0 - 2.0 * P["K_c"] * p1 - leak - P["A_1"] * ldot)
    dy[S_P2] = P["beta_e"] / V2 * (-Q0 - 2.0 * P["K_c"] * p2 + leak + P["A_2"] * ldot)
    return dy


def rest_state(P, C, mode="command_pose"):
    """Notes 4.8 at-rest state.

    mode "command_pose" (default here): table exactly on the commanded pose at t = 0.
    mode "equilibrium": pose solved by Newton so that K_f (l_c(0) - l_p) = Q0/K_g for all legs
    (exact static closed-loop equilibrium for the command frozen at t = 0 with zero rate)."""
    E, _, _ = command(0.0, C)
    if mode == "command_pose":
        return _rest_at_pose(E, P, C)
    if mode != "equilibrium":
        raise ValueError(mode)
    lc0 = leg_command(0.0, P, C)[0]

    def resid(pose):
        y = _rest_at_pose(pose, P, C)
        return P["K_f"] * (lc0 - leg_lengths(y, P)) - y[S_Q0] / P["K_g"]

    pose = E.copy()
    for _ in range(20):
        r = resid(pose)
        if np.max(np.abs(r)) < 1e-13:
            break
        Jn = np.empty((6, 6))
        for k in range(6):
            dp = np.zeros(6)
            dp[k] = 1e-7
            Jn[:, k] = (resid(pose + dp) - resid(pose - dp)) / 2e-7
        pose = pose - np.linalg.solve(Jn, r)
    return _rest_at_pose(pose, P, C)


def _rest_at_pose(pose, P, C):
    y = np.zeros(NS)
    y[0:6] = pose
    A, rs, lp, J, Gy, Gz = _legs(y, P)
    grav = np.zeros(6)
    grav[0:3] = A.T @ np.array([P["m_T"] * P["g"], 0.0, 0.0]) + C["F_ext"] * np.sin(0.0)
    grav[3:6] = C["M_ext"] * np.sin(0.0)
    F = np.linalg.solve(J.T, -grav)                      # sum_i F_i J_i = -(gravity + ext)
    p1 = F / (P["A_1"] + P["A_2"])
    Q0 = 2.0 * (P["K_c"] + P["C_p"]) * p1
    y[S_P1] = p1
    y[S_P2] = -p1
    y[S_XS] = lp
    y[S_XSD] = 0.0
    y[S_A0] = P["K_pf"] * 2.0 * p1
    y[S_A1] = 0.0
    y[S_E] = Q0 / P["K_g"]
    y[S_Q0] = Q0
    y[S_Q0D] = 0.0
    return y

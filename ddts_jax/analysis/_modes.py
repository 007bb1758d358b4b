"""Modes of the linearised model and the undamped oil-column reference eig(K_h, M).

A mode row: natural frequency |lambda|/2 pi, damping ratio -Re lambda/|lambda|, and what
moves.  Kinetic-energy shares come from the velocity part u = (v_T, omega, qdot_e) of the
eigenvector and the mass matrix M at the equilibrium: the block-diagonal energies
1/2 u_t^H M_tt u_t (t: table translation, table rotation, bending) normalised to sum to 1
(the small cross terms between blocks are left out, so each share is in [0, 1]).  The
dominant axis is the pose component with the largest kinetic energy diag(P^T M66 P)_k
|lambda x_k|^2 (P maps pose rates to (v_T, omega)); the dominant state group is the `LAYOUT`
field with the largest summed participation factor |w_k v_k| (right eigenvector v, left
eigenvector w, w.v = 1): independent of the states' units, summing to 1 over the states.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ..model._commands import POSE_NAMES
from ._linearize import LinearModel

#: `modes.csv` columns, in order.
MODE_COLUMNS = ("frequency_hz", "damping_ratio", "real", "imag", "ke_translation",
                "ke_rotation", "ke_bending", "axis", "group")  # fmt: skip


#: what each state group (`Mode.group`, the `group` column of modes.csv) is: the `LAYOUT`
#: field of the flat state whose participation in the mode is largest.
GROUP_DESCRIPTIONS: dict[str, str] = {
    "r_I": "table c.g. position x_I, y_I, z_I",
    "euler": "table Euler angles theta, psi, phi",
    "v_T": "table c.g. velocity",
    "omega": "table body rates",
    "q_e": "actuator bending displacement",
    "qdot_e": "actuator bending rate",
    "p1": "cap-side pressure (deviation from the valve null)",
    "p2": "rod-side pressure (deviation from the valve null)",
    "x_s": "position-feedback filter output",
    "xdot_s": "position-feedback filter rate",
    "a0": "pressure-feedback lag output",
    "a1": "pressure-feedback high-pass output",
    "e": "lead-lag compensator output",
    "Q0": "servo-valve no-load flow",
    "Qdot0": "servo-valve flow rate",
}

#: units of the `modes.csv` columns (and of `Mode` fields), in `MODE_COLUMNS` order.
MODE_UNITS: dict[str, str] = {
    "frequency_hz": "Hz", "damping_ratio": "-", "real": "1/s", "imag": "1/s",
    "ke_translation": "-", "ke_rotation": "-", "ke_bending": "-", "axis": "", "group": "",
}  # fmt: skip


class Mode(NamedTuple):
    frequency_hz: float
    damping_ratio: float
    real: float
    imag: float
    ke_translation: float
    ke_rotation: float
    ke_bending: float
    axis: str
    group: str


def modes(model: LinearModel) -> list[Mode]:
    """One `Mode` per oscillatory pair (Im lambda > 0) or real eigenvalue, sorted by
    frequency."""
    from scipy.linalg import eig

    lam, wl, vec = eig(model.A, left=True, right=True)
    names = model.state_names
    idx = {n: i for i, n in enumerate(names)}
    groups = np.array(model.groups)
    vel_names = ["xdot_T", "ydot_T", "zdot_T", "w_x", "w_y", "w_z"]
    M = model.mass_matrix
    bending = M.shape[0] == 18
    if bending:
        vel_names += [f"{c}dot_e{i + 1}" for i in range(6) for c in ("y", "z")]
    iv = [idx[n] for n in vel_names]
    ipose = [idx[n] for n in POSE_NAMES]
    M6 = M[:6, :6]
    Mpose = model.pose_to_u6.T @ M6 @ model.pose_to_u6
    out = []
    tol = 1e-9 * max(1.0, np.abs(lam).max())
    for k in range(lam.size):
        l = lam[k]
        if l.imag < -tol:
            continue  # the conjugate of a listed pair
        if abs(l.imag) <= tol:
            l = complex(l.real, 0.0)
        x = vec[:, k]
        u = x[iv]
        e_t = 0.5 * np.real(np.conj(u[:3]) @ M[:3, :3] @ u[:3])
        e_r = 0.5 * np.real(np.conj(u[3:6]) @ M[3:6, 3:6] @ u[3:6])
        e_b = 0.5 * np.real(np.conj(u[6:]) @ M[6:, 6:] @ u[6:]) if bending else 0.0
        tot = e_t + e_r + e_b
        shares = (e_t / tot, e_r / tot, e_b / tot) if tot > 0 else (0.0, 0.0, 0.0)
        prate = l * x[ipose]
        axis = POSE_NAMES[int(np.argmax(np.diag(Mpose) * np.abs(prate) ** 2))]
        part = np.abs(np.conj(wl[:, k]) * x)
        gnames = list(dict.fromkeys(groups))
        gnorm = [part[groups == g].sum() for g in gnames]
        group = gnames[int(np.argmax(gnorm))]
        a = abs(l)
        zeta = -l.real / a if a > 0 else float("nan")
        nums = (a / (2 * np.pi), zeta, l.real, l.imag, *shares)
        out.append(Mode(*(float(v) for v in nums), axis, str(group)))
    out.sort(key=lambda m: (m.frequency_hz, m.real))
    return out


def is_table_resonance(m: Mode, *, min_share: float = 0.5, max_zeta: float = 0.7) -> bool:
    """An oscillatory mode whose kinetic energy is mostly table motion (translation +
    rotation >= `min_share`) and which rings (damping ratio < `max_zeta`): the table
    resonances a facility test sees (reference facility: 4.6, 9.2, 14.8, 23.6, 25.0 and
    25.4 Hz).  The heavily damped servo-made modes (2.0, 5.1-5.2 Hz), the valve (77 Hz) and
    the position filter (96 Hz) also move the table but hardly ring."""
    return m.imag > 0 and m.ke_translation + m.ke_rotation >= min_share and \
        m.damping_ratio < max_zeta


def format_modes_table(rows: list[Mode], *, fmax: float | None = 60.0,
                       oscillatory_only: bool = True) -> str:
    """The modes as a text table with units in the header: natural frequency (Hz), damping
    ratio, kinetic-energy shares (%), dominant axis, state group and what that group is.
    Table resonances (`is_table_resonance`) are marked `*`.  Rows above `fmax` Hz (None:
    all) and, with `oscillatory_only`, real modes are left out."""
    head = (f"  {'f [Hz]':>9} {'zeta [-]':>9} {'trans [%]':>9} {'rot [%]':>8} {'bend [%]':>8}"
            f"  {'axis':<6} {'group':<7} group is")  # fmt: skip
    lines = [head]
    for m in rows:
        if fmax is not None and m.frequency_hz > fmax:
            continue
        if oscillatory_only and not m.imag > 0:
            continue
        mark = "*" if is_table_resonance(m) else " "
        lines.append(f"{mark} {m.frequency_hz:9.3f} {m.damping_ratio:9.3f} "
                     f"{100 * m.ke_translation:9.0f} {100 * m.ke_rotation:8.0f} "
                     f"{100 * m.ke_bending:8.0f}  {m.axis:<6} {m.group:<7} "
                     f"{GROUP_DESCRIPTIONS.get(m.group, '')}")  # fmt: skip
    lines.append("  * table resonance: mostly table kinetic energy, damping ratio below 0.7")
    return "\n".join(lines)


def table_modes(rows: list[Mode], reference_hz, *, min_share: float = 0.5) -> list[Mode]:
    """The closed-loop continuations of given (e.g. open-loop oil-column) table modes.

    Among the oscillatory modes whose kinetic energy is mostly table motion (translation +
    rotation >= `min_share`), each reference frequency takes the nearest one (in log
    frequency) not yet taken, in the order given.  The closed loop has further, servo-made
    table modes (the reference facility: 2.0, 4.6 and 5.1-5.2 Hz, heavily damped); this picks
    the hydraulic resonances that a facility's acceptance test quotes.
    """
    cand = [m for m in rows if m.imag > 0 and m.ke_translation + m.ke_rotation >= min_share]
    out = []
    for f in np.asarray(reference_hz, dtype=float):
        free = [m for m in cand if m not in out]
        out.append(min(free, key=lambda m: abs(np.log(m.frequency_hz / f))))
    return out


def oil_column_modes(params, pose) -> tuple[np.ndarray, np.ndarray]:
    """The undamped 6x6 problem eig(K_h, M66) at `pose` (rigid actuators, valve blocked).

    K_h = sum_i k_h_i J_i^T J_i with Merritt's oil-column stiffness
    k_h = beta_e (A_1^2/V_1 + A_2^2/V_2) (`_actuator.oil_column_stiffness`) and M66 the table
    block of the mass matrix (model-notes 4.5).  Left out by construction: bending
    flexibility, the geometric stiffness of the static leg forces, leakage, damping and the
    servo.  **Returns:** (frequencies in Hz, ascending; mode shapes as columns of u6).
    """
    import jax.numpy as jnp
    from scipy.linalg import eigh

    from ..model._actuator import oil_column_stiffness
    from ..model._dynamics import table_block
    from ..model._kinematics import actuator_frames, rotation_matrix

    pose = jnp.asarray(pose, dtype=jnp.float64)
    frames = actuator_frames(params, pose[:3], rotation_matrix(pose[3:]))
    k_h = np.asarray(oil_column_stiffness(params.hydraulics, params.actuator, frames.l_p))
    J = np.asarray(frames.J)
    K = (J.T * k_h) @ J
    w2, V = eigh(K, np.asarray(table_block(params, frames)))
    return np.sqrt(w2) / (2 * np.pi), V


def open_loop(params):
    """The facility with the loop opened and the valve blocked: K_g = 0 (Q0 = 0), no valve
    leakage or piston leakage (K_c = C_p = 0): what eig(K_h, M) describes, plus damping."""
    from ..model._params import set_value

    for key in ("servo.K_g", "hydraulics.K_c", "hydraulics.C_p"):
        params = set_value(params, key, 0.0)
    return params

"""Stability margins of the actuator servo loops, broken at the valve command.

From the exact linearisation (`linearize`, x' = A x about the closed-loop equilibrium, the
command held): the valve command of actuator i is e_i = c_i^T x (the lead-lag output, eqs
26-27, `_vector_field.Derived.e`, its gradient by `jax.jacfwd`), and it enters the state
equations only through the valve, x' = ... + b_i e_i, with b_i = omega_v^2 K_g on the valve
state Qdot0_i (eq 28), or, with the valve dynamics off (omega_v < 1, Q0 = K_g e, eq 29),
b_i = K_g beta_e (1/V_1, -1/V_2) on p1_i, p2_i (eq 40).  So A = A_r + sum_i b_i c_i^T.

Two loops per actuator, each with the loop transfer L(s) = -c_i^T (sI - A_o)^-1 b_i (the
negative-feedback convention: the closed loop is 1 / (1 + L)):
- `"alone"`: every other actuator's loop broken too (their valve commands held at zero:
  A_o = A - sum_j b_j c_j^T), the actuator's own servo loop;
- `"others_closed"`: only loop i broken (A_o = A - b_i c_i^T), the loop that actuator i
  sees through the table with the other five servos working.

Margins: gain margin 1 / |L| where the phase of L crosses -180 deg (the smallest over the
crossings), phase margin 180 + angle L where |L| = 1, delay margin = phase margin /
crossover angular frequency.  The crossings are found by python-control's
`stability_margins` on the exact L(jw) on a dense grid (optional package `control`) and each
refined by `scipy.optimize.brentq` on the exact transfer function.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from ._linearize import LinearModel

LOOPS = ("alone", "others_closed")
MARGIN_COLUMNS = ("actuator", "loop", "gain_margin", "gain_margin_db", "phase_crossover_hz",
                  "phase_margin_deg", "gain_crossover_hz", "delay_margin_s")  # fmt: skip
MARGIN_UNITS = {"actuator": "", "loop": "", "gain_margin": "-", "gain_margin_db": "dB",
                "phase_crossover_hz": "Hz", "phase_margin_deg": "deg",
                "gain_crossover_hz": "Hz", "delay_margin_s": "s"}  # fmt: skip


def _need_control():
    try:
        import control
    except ImportError:
        raise ImportError("loop margins need the optional package 'control' "
                          "(python-control): pip install 'ddts-jax[control]'") from None
    return control


class ValveLoops(NamedTuple):
    """The linear model split at the six valve commands: A = A_r + b c (`b` n x 6, `c`
    6 x n), states of `model`."""

    model: LinearModel
    b: np.ndarray
    c: np.ndarray

    def open_matrix(self, i: int, loop: str) -> np.ndarray:
        """A_o of actuator i's loop (module docstring)."""
        A = self.model.A
        if loop == "alone":
            return A - self.b @ self.c
        if loop == "others_closed":
            return A - np.outer(self.b[:, i], self.c[i])
        raise ValueError(f"loop must be one of {LOOPS}, got {loop!r}")

    def loop_transfer(self, i: int, loop: str, frequency_hz) -> np.ndarray:
        """L(j 2 pi f) of actuator i's loop."""
        Ao = self.open_matrix(i, loop)
        n = Ao.shape[0]
        out = []
        for f in np.atleast_1d(np.asarray(frequency_hz, dtype=float)):
            out.append(-self.c[i] @ np.linalg.solve(2j * np.pi * f * np.eye(n) - Ao,
                                                    self.b[:, i]))  # fmt: skip
        return np.asarray(out)

    def modal_transfer(self, i: int, loop: str):
        """L as a function of frequency (Hz, vectorised) from the eigendecomposition of
        A_o (fast, for dense grids): L = -sum_k (c V)_k (V^-1 b)_k / (s - lambda_k)."""
        lam, V = np.linalg.eig(self.open_matrix(i, loop))
        cv = self.c[i] @ V
        vb = np.linalg.solve(V, self.b[:, i])

        def L(frequency_hz):
            s = 2j * np.pi * np.atleast_1d(np.asarray(frequency_hz, dtype=float))
            return -((cv * vb)[None, :] / (s[:, None] - lam[None, :])).sum(axis=1)

        return L

    def closed_matrix(self, i: int, loop: str, gain: float = 1.0) -> np.ndarray:
        """The state matrix with actuator i's loop closed again with its gain times `gain`."""
        return self.open_matrix(i, loop) + gain * np.outer(self.b[:, i], self.c[i])

    def to_control(self, i: int, loop: str):
        """L(s) of actuator i's loop as a `control.StateSpace` (needs `control`)."""
        control = _need_control()
        return control.ss(self.open_matrix(i, loop), self.b[:, [i]], -self.c[[i]],
                          np.zeros((1, 1)))  # fmt: skip


def valve_loops(params, command, t0: float = 0.0, *, friction_band: bool = True) -> ValveLoops:
    """Linearise at the equilibrium of `command` frozen at `t0` and split the model at the
    valve commands (module docstring)."""
    import jax
    import jax.numpy as jnp

    from ..model._actuator import volumes
    from ..model._state import LAYOUT, State
    from ..model._vector_field import evaluate
    from ._linearize import HeldCommand, linearize, without_friction_band

    if not friction_band:
        params = without_friction_band(params)
    model = linearize(params, command, t0)
    keep = model.keep
    held = HeldCommand(x0=jnp.asarray(model.pose_c), rate=jnp.zeros(6), acc=jnp.zeros(6),
                       external=command.frozen(t0).external)  # fmt: skip
    x_eq = jnp.asarray(model.x_eq)

    def e_of(x):
        return evaluate(t0, State.from_flat(x), params, held)[1].e

    c = np.asarray(jax.jacfwd(e_of)(x_eq))[:, keep]
    start = dict(zip([f for f, _, _ in LAYOUT],
                     np.cumsum([0] + [w for _, w, _ in LAYOUT])[:-1]))  # fmt: skip
    flat_index = np.cumsum(keep) - 1  # flat state -> index among the kept states
    b = np.zeros((keep.sum(), 6))
    sv = params.servo
    if float(sv.omega_v) >= 1.0:
        for i in range(6):
            b[flat_index[start["Qdot0"] + i], i] = float(sv.omega_v) ** 2 * float(sv.K_g)
    else:
        y = State.from_flat(x_eq)
        from ..model._kinematics import actuator_frames, rotation_matrix

        frames = actuator_frames(params, y.r_I, rotation_matrix(y.euler))
        V1, V2 = (np.asarray(v) for v in volumes(params.hydraulics, params.actuator,
                                                 frames.l_p))  # fmt: skip
        be = float(params.hydraulics.beta_e)
        for i in range(6):
            b[flat_index[start["p1"] + i], i] = float(sv.K_g) * be / V1[i]
            b[flat_index[start["p2"] + i], i] = -float(sv.K_g) * be / V2[i]
    return ValveLoops(model, b, c)


class LoopMargin(NamedTuple):
    actuator: int  # 1 .. 6
    loop: str
    gain_margin: float  # factor (inf: the phase never crosses -180 deg)
    gain_margin_db: float
    phase_crossover_hz: float
    phase_margin_deg: float  # inf: |L| never crosses 1
    gain_crossover_hz: float
    delay_margin_s: float


def _refine(fun, f0: float, span: float = 1.02) -> float:
    """A root of `fun` (of frequency, Hz) near f0, bracketed within f0 / span^k, f0 span^k."""
    from scipy.optimize import brentq

    for k in range(1, 8):
        lo, hi = f0 / span**k, f0 * span**k
        if np.sign(fun(lo)) != np.sign(fun(hi)):
            return float(brentq(fun, lo, hi, xtol=1e-12 * f0, rtol=1e-13))
    return f0


def margins_of(loops: ValveLoops, i: int, loop: str, *, fmin: float = 1e-3,
               fmax: float = 1e4, per_decade: int = 400) -> LoopMargin:
    """The margins of actuator i's loop (0-based i), see the module docstring."""
    control = _need_control()
    f = np.geomspace(fmin, fmax, int(per_decade * np.log10(fmax / fmin)) + 1)
    L = loops.modal_transfer(i, loop)(f)
    check = f[:: max(1, f.size // 8)]
    exact = loops.loop_transfer(i, loop, check)
    if not np.allclose(L[:: max(1, f.size // 8)], exact, rtol=1e-6, atol=0):
        L = loops.loop_transfer(i, loop, f)  # an ill-conditioned eigenbasis: solve directly
    w = 2 * np.pi * f
    mag, phase = np.abs(L), np.degrees(np.unwrap(np.angle(L)))
    gm, pm, _sm, wpc, wgc, _wms = control.stability_margins((mag, phase, w))

    def H(x):
        return loops.loop_transfer(i, loop, [x])[0]

    gm, pm = float(gm), float(pm)
    fpc = fgc = float("nan")
    if np.isfinite(gm) and np.isfinite(wpc):  # refine: Im L = 0 with Re L < 0
        fpc = _refine(lambda x: H(x).imag, float(wpc) / (2 * np.pi))
        gm = 1.0 / abs(H(fpc))
    if np.isfinite(pm) and np.isfinite(wgc):
        fgc = _refine(lambda x: abs(H(x)) - 1.0, float(wgc) / (2 * np.pi))
        pm = 180.0 + float(np.degrees(np.angle(H(fgc))))
        pm = (pm + 180.0) % 360.0 - 180.0
    dm = np.radians(pm) / (2 * np.pi * fgc) if np.isfinite(fgc) else float("inf")
    gm_db = 20 * np.log10(gm) if gm > 0 else float("nan")
    return LoopMargin(i + 1, loop, gm, float(gm_db), fpc, pm, fgc, float(dm))


def loop_margins(params, command, t0: float = 0.0, *, friction_band: bool = True,
                 loops: tuple[str, ...] = LOOPS) -> tuple[list[LoopMargin], ValveLoops]:
    """Margins of every actuator's loop, both kinds (`LOOPS`); needs `control`."""
    _need_control()
    vl = valve_loops(params, command, t0, friction_band=friction_band)
    return [margins_of(vl, i, kind) for kind in loops for i in range(6)], vl

"""Linearisation of the full vector field at a closed-loop equilibrium (exact, `jax.jacfwd`).

The linear model of the commanded pose u(t) -> table pose y(t) is

    xdot = A x + B0 u + B1 udot + B2 uddot,    y = C x,

because the servo sees the commanded leg rate and acceleration as well as the length (eq 22:
delta = K_f l_c + K_rc ldot_c, deltadot = K_f ldot_c + K_rc lddot_c).  Its transfer function is
G(s) = C (sI - A)^-1 (B0 + s B1 + s^2 B2).  The same system as a proper state space (the form
scipy, control and MATLAB expect) uses z = x - B2 udot - E u with E = A B2 + B1:

    zdot = A z + (A E + B0) u,    y = C z + C E u     (requires C B2 = 0, true here).

x is the flat state (`State.to_flat`) minus the equilibrium, restricted to the states that
evolve: a switched-off servo branch (omega_s < 1, beta < 1, omega_v < 1) or `bending = false`
freezes states (zero rows and zero columns of the Jacobian); they are left out.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .._errors import SimulationError
from ..model._commands import POSE_NAMES, AbstractCommand, ExternalLoad
from ..model._equilibrium import NO_EQUILIBRIUM
from ..model._kinematics import actuator_lengths
from ..model._params import Params, set_value
from ..model._state import LAYOUT, N_STATES, State
from ..model._vector_field import vector_field
from ..runtime import _export


class HeldCommand(AbstractCommand):
    """A command held at a pose with a given (constant) rate and acceleration: the point
    about which the input Jacobians B0, B1, B2 are taken (the trajectory is not
    self-consistent unless rate = acc = 0; only its value at one instant is used)."""

    x0: Float[Array, "6"]
    rate: Float[Array, "6"]
    acc: Float[Array, "6"]
    external: ExternalLoad

    def trajectory(self, t):
        return self.x0 + 0.0 * t, self.rate, self.acc


def state_names() -> list[str]:
    """Names of the 90 flat states (model-notes section 1), e.g. `x_I`, `y_e3`, `p1_2`."""
    names = list(POSE_NAMES) + ["xdot_T", "ydot_T", "zdot_T", "w_x", "w_y", "w_z"]
    for field, width, _shape in LAYOUT[4:]:
        if field in ("q_e", "qdot_e"):
            d = "dot" if field == "qdot_e" else ""
            names += [f"{c}{d}_e{i + 1}" for i in range(6) for c in ("y", "z")]
        else:
            names += [f"{field}_{i + 1}" for i in range(width)]
    assert len(names) == N_STATES
    return names


def state_groups() -> list[str]:
    """The `LAYOUT` field (state group) of each of the 90 flat states."""
    return [field for field, width, _ in LAYOUT for _ in range(width)]


def frozen_states(params: Params) -> np.ndarray:
    """Boolean mask (90,) of the states that the model options freeze (zero derivative and
    no influence): bending off -> q_e, qdot_e; omega_s < 1 -> x_s, xdot_s; beta < 1 -> e;
    omega_v < 1 -> Q0, Qdot0."""
    sv = params.servo
    off = {
        "q_e": not params.model.bending,
        "qdot_e": not params.model.bending,
        "x_s": float(sv.omega_s) < 1.0,
        "xdot_s": float(sv.omega_s) < 1.0,
        "e": float(sv.beta) < 1.0,
        "Q0": float(sv.omega_v) < 1.0,
        "Qdot0": float(sv.omega_v) < 1.0,
    }
    return np.array([off.get(g, False) for g in state_groups()])


class LinearModel(eqx.Module):
    """The linearised model at an equilibrium (host-side NumPy arrays).

    `A` (n x n), `B0`, `B1`, `B2` (n x 6: input = commanded pose), `C` (6 x n: output = table
    pose), all for the deviation from `x_eq` of the kept states `state_names`.  `B`, `D` of
    the proper state space (module docstring) are in `ss()`.
    """

    A: np.ndarray
    B0: np.ndarray
    B1: np.ndarray
    B2: np.ndarray
    C: np.ndarray
    x_eq: np.ndarray  # equilibrium flat state (all 90)
    pose_c: np.ndarray  # commanded pose of the equilibrium
    keep: np.ndarray  # mask (90,) of the kept states
    state_names: tuple[str, ...]
    groups: tuple[str, ...]
    mass_matrix: np.ndarray  # M(q) at the equilibrium (18x18, or 6x6 without bending)
    pose_to_u6: np.ndarray  # (6, 6): table velocity u6 = (v_T, omega) from pose rates
    input_names: tuple[str, ...] = tuple(f"cmd_{n}" for n in POSE_NAMES)
    output_names: tuple[str, ...] = POSE_NAMES

    def ss(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(A, B, C, D) of the proper state space with input u = commanded pose."""
        E = self.A @ self.B2 + self.B1
        CB2 = self.C @ self.B2
        if np.abs(CB2).max() > 0:
            raise ValueError("C B2 != 0: the pose output depends on the command acceleration")
        return self.A, self.A @ E + self.B0, self.C, self.C @ E

    def transfer(self, frequency_hz: np.ndarray) -> np.ndarray:
        """G(j w) = C (jwI - A)^-1 (B0 + jw B1 - w^2 B2), shape (nf, 6 outputs, 6 inputs)."""
        n = self.A.shape[0]
        out = []
        for f in np.atleast_1d(np.asarray(frequency_hz, dtype=float)):
            s = 2j * np.pi * f
            X = np.linalg.solve(s * np.eye(n) - self.A, self.B0 + s * self.B1 + s**2 * self.B2)
            out.append(self.C @ X)
        return np.asarray(out)

    def to_scipy(self):
        """A `scipy.signal.StateSpace` (continuous time)."""
        from scipy.signal import StateSpace

        return StateSpace(*self.ss())

    def to_control(self):
        """A `control.StateSpace` with state, input and output names (needs `control`)."""
        import control

        A, B, C, D = self.ss()
        return control.ss(A, B, C, D, states=list(self.state_names),
                          inputs=list(self.input_names), outputs=list(self.output_names))  # fmt: skip

    def mat_dict(self) -> dict:
        """A, B, C, D (proper form), B0, B1, B2, x_eq and the names, for `scipy.io.savemat`."""
        A, B, C, D = self.ss()
        return {
            "A": A, "B": B, "C": C, "D": D, "B0": self.B0, "B1": self.B1, "B2": self.B2,
            "x_eq": self.x_eq[self.keep], "pose_c": self.pose_c,
            "state_names": np.array(self.state_names, dtype=object),
            "input_names": np.array(self.input_names, dtype=object),
            "output_names": np.array(self.output_names, dtype=object),
        }  # fmt: skip

    def save_mat(self, path) -> None:
        """Write `mat_dict()` to a MATLAB file (atomically)."""
        import io

        from scipy.io import savemat

        from ..io import atomic_write_bytes

        buf = io.BytesIO()
        savemat(buf, self.mat_dict())
        atomic_write_bytes(path, buf.getvalue())


def without_friction_band(params: Params) -> Params:
    """The facility with F_f = 0: no coulomb friction, hence no viscous band F_f/v_bw."""
    return set_value(params, "friction.F_f", 0.0)


def _field_jacobians(params, pose_c, external, x_eq):
    """A, B0, B1, B2 (`jax.jacfwd` of the field in the state and the held command's pose,
    rate and acceleration) and the field itself at `x_eq`."""
    zero = jnp.zeros(6)

    def f(x, pose, rate, acc):
        cmd = HeldCommand(x0=pose, rate=rate, acc=acc, external=external)
        return vector_field(0.0, State.from_flat(x), (params, cmd)).to_flat()

    A, B0, B1, B2 = jax.jacfwd(f, argnums=(0, 1, 2, 3))(x_eq, pose_c, zero, zero)
    return A, B0, B1, B2, f(x_eq, pose_c, zero, zero)


def _operating_point_fn(params, command, t0, x_eq):
    """Everything `linearize` needs from JAX, as one program: the commanded pose and leg
    lengths at `t0`, the equilibrium of the command frozen there (or `x_eq`) and whether it
    was found, the Jacobians, the mass matrix, the pose-rate to body-rate map and the
    rotation matrix at the equilibrium.  One program rather than a few dozen operations
    run one by one: each of those is a small program of its own, traced, lowered and
    looked up in the compilation cache in every process (issue 20)."""
    from ..model._dynamics import mass_matrix
    from ..model._equilibrium import equilibrium
    from ..model._kinematics import actuator_frames, body_rates, rotation_matrix

    pose_c = command.pose(t0)
    F_ext, M_ext = command.external(t0)
    external = ExternalLoad(F_ext=F_ext, M_ext=M_ext, omega_F=jnp.zeros_like(t0))
    frozen = eqx.tree_at(lambda c: c.external, command.frozen(t0), external)
    if x_eq is None:
        y_eq, ok = equilibrium(params, frozen, t0)
    else:
        y_eq, ok = State.from_flat(x_eq), jnp.asarray(True)
    x = y_eq.to_flat()
    A, B0, B1, B2, f0 = _field_jacobians(params, pose_c, external, x)
    Am = rotation_matrix(y_eq.euler)
    M = mass_matrix(params, actuator_frames(params, y_eq.r_I, Am))
    H = jax.jacfwd(lambda ed: body_rates(y_eq.euler, ed))(jnp.zeros(3))
    return {"pose_c": pose_c, "l_c": actuator_lengths(params, pose_c), "x_eq": x, "ok": ok,
            "A": A, "B0": B0, "B1": B1, "B2": B2, "f0": f0, "Am": Am, "M": M, "H": H}


_operating_point = eqx.filter_jit(_operating_point_fn)


@eqx.filter_jit
def _lengths(params, pose):
    return actuator_lengths(params, pose)


#: the folder (under the compilation cache's) of the analysis programs (also the dwells')
EXPORT_FOLDER = "ddts_analysis_exports"
#: the programs above, kept on disk while the compilation cache is on (`runtime._export`):
#: a later `ddts modes` or `ddts freqresp --method linear` loads them instead of tracing
_operating_point_program = _export.on_disk(_operating_point, "_operating_point", EXPORT_FOLDER)
_lengths_program = _export.on_disk(_lengths, "_actuator_lengths", EXPORT_FOLDER)


def _stroke_reason(params: Params, l_p) -> str | None:
    l_p = np.asarray(l_p)
    lo = float(params.actuator.l_0)
    hi = lo + float(params.actuator.l_pm)
    bad = np.flatnonzero((l_p < lo) | (l_p > hi))
    if bad.size == 0:
        return None
    i = int(bad[0])
    return f"leg {i + 1} length {l_p[i]:.4f} m outside the stroke [{lo:g}, {hi:g}] m"


def stroke_violation(params: Params, pose) -> str | None:
    """None if every leg of `pose` is within [l_0, l_0 + l_pm]; else a one-line reason."""
    return _stroke_reason(params, _lengths_program(params, jnp.asarray(pose, jnp.float64)))


def commanded_stroke_violation(params: Params, command: AbstractCommand, t0=0.0) -> str | None:
    """`stroke_violation` of `command`'s pose at `t0` (one compiled program, no operations
    run one by one)."""
    pose = _commanded_pose_program(command, jnp.asarray(t0, jnp.float64))
    return stroke_violation(params, pose)


@eqx.filter_jit
def _commanded_pose(command, t0):
    return command.pose(t0)


_commanded_pose_program = _export.on_disk(_commanded_pose, "_commanded_pose", EXPORT_FOLDER)


def linearize(
    params: Params,
    command: AbstractCommand,
    t0: float = 0.0,
    *,
    friction_band: bool = True,
    x_eq: Float[Array, "90"] | None = None,
) -> LinearModel:
    """Linearise the model at the closed-loop equilibrium of `command` frozen at `t0`.

    **Arguments:**
    - `params`: the facility; `command`: its pose at `t0` (and its external load at `t0`,
      held constant) defines the operating point.
    - `friction_band`: keep the coulomb velocity band, which at rest acts as a viscous damper
      F_f / v_bw per leg (8e4 N s/m for the reference set); `False` linearises with F_f = 0.
    - `x_eq`: the flat state to linearise at, instead of the closed-loop equilibrium (e.g.
      the closed-loop equilibrium reused for the opened loop, `open_loop`, which has none
      of its own: the Jacobian is then that of the field at `x_eq`).

    **Returns:** a `LinearModel`.  Raises `ValueError` if the commanded pose is outside the
    stroke limits, `SimulationError` if no closed-loop equilibrium is found.  The JAX part
    is one compiled program (`_operating_point`: t0 and every value are its arguments, so
    another t0 or facility value does not trace it again), exported to disk while the
    compilation cache is on.
    """
    if not friction_band:
        params = without_friction_band(params)
    if x_eq is not None:
        x_eq = jnp.asarray(x_eq, dtype=jnp.float64)
    t0 = jnp.asarray(t0, dtype=jnp.float64)
    point = _operating_point_program(params, command, t0, x_eq)
    out = {k: np.asarray(v) for k, v in point.items()}
    reason = _stroke_reason(params, out["l_c"])
    if reason is not None:
        raise ValueError(f"commanded pose outside the workspace: {reason}")
    if not out["ok"]:
        raise SimulationError(NO_EQUILIBRIUM, float(t0))
    A, B0, B1, B2 = out["A"], out["B0"], out["B1"], out["B2"]
    keep = ~frozen_states(params)
    names, groups = state_names(), state_groups()
    P = np.zeros((6, 6))
    P[:3, :3], P[3:, 3:] = out["Am"].T, out["H"]
    C = np.zeros((6, N_STATES))
    C[:, :6] = np.eye(6)
    k = keep
    return LinearModel(
        A=A[np.ix_(k, k)], B0=B0[k], B1=B1[k], B2=B2[k], C=C[:, k],
        x_eq=out["x_eq"], pose_c=out["pose_c"], keep=keep,
        state_names=tuple(n for n, kk in zip(names, k) if kk),
        groups=tuple(g for g, kk in zip(groups, k) if kk),
        mass_matrix=out["M"], pose_to_u6=P,
    )  # fmt: skip

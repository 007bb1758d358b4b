"""Table motion commands (seed section 3) and the external load.

A command is an equinox Module (a pytree): a new amplitude, frequency or tabulated history
of the same kind reuses the compiled simulation.  Every command gives the commanded pose
(x_I, y_I, z_I, theta, psi, phi) and its first two time derivatives at time t; the leg
commands (eqs 17-21) are computed from those in `_kinematics.leg_commands`.
"""

from __future__ import annotations

import abc

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

Pose = Float[Array, "6"]

#: pose component names, in state order.
from ._schema import POSE_NAMES as POSE_NAMES  # noqa: E402


def _f(x) -> Array:
    return jnp.asarray(x, dtype=jnp.float64)


class ExternalLoad(eqx.Module):
    """Sinusoidal external force and moment on the table (seed F_ext, M_ext, omega_F).

    F_ext sin(omega_F t) and M_ext sin(omega_F t), in table axes, applied at the c.g.
    (the seed only names them; interpretation of model-notes section 2).
    """

    F_ext: Float[Array, "3"]
    M_ext: Float[Array, "3"]
    omega_F: Float[Array, ""]

    def __call__(self, t: ArrayLike) -> tuple[Float[Array, "3"], Float[Array, "3"]]:
        s = jnp.sin(self.omega_F * t)
        return self.F_ext * s, self.M_ext * s

    @classmethod
    def none(cls) -> ExternalLoad:
        return cls(F_ext=_f(np.zeros(3)), M_ext=_f(np.zeros(3)), omega_F=_f(0.0))


class AbstractCommand(eqx.Module):
    """Base class: `trajectory(t)` -> (pose, rate, acceleration), each of shape (6,)."""

    external: eqx.AbstractVar[ExternalLoad]

    @abc.abstractmethod
    def trajectory(self, t: ArrayLike) -> tuple[Pose, Pose, Pose]: ...

    def pose(self, t: ArrayLike) -> Pose:
        return self.trajectory(t)[0]

    def frozen(self, t0: ArrayLike) -> StaticCommand:
        """The command held at its pose of time t0 with zero rate (for equilibria)."""
        return StaticCommand(x0=self.pose(t0), external=self.external)


class SineCommand(AbstractCommand):
    """Sinusoidal position commands (eq 15): pose = x0 + delta sin(omega_c t)."""

    x0: Pose
    delta: Pose
    omega_c: Float[Array, ""]
    external: ExternalLoad

    def trajectory(self, t):
        s, c = jnp.sin(self.omega_c * t), jnp.cos(self.omega_c * t)
        w = self.omega_c
        return self.x0 + self.delta * s, self.delta * w * c, -self.delta * w**2 * s


class ConstantVelocityCommand(AbstractCommand):
    """Constant-velocity commands (eq 16): pose = x0 + rate t."""

    x0: Pose
    rate: Pose
    external: ExternalLoad

    def trajectory(self, t):
        return self.x0 + self.rate * t, self.rate, jnp.zeros_like(self.rate)


class StaticCommand(AbstractCommand):
    """A constant pose."""

    x0: Pose
    external: ExternalLoad

    def trajectory(self, t):
        zero = jnp.zeros_like(self.x0)
        return self.x0 + 0.0 * t, zero, zero


class TableCommand(AbstractCommand):
    """A tabulated pose history, interpolated by a C2 cubic spline (scipy `CubicSpline`).

    Velocity and acceleration are the spline's exact derivatives, continuous everywhere
    inside the table.  Before the first and after the last row the pose is held at the
    end value with zero rate.  `knots` are the sample times; `coeffs[k, i]` multiplies
    (t - knots[i])**(3 - k) on interval i (scipy's layout).
    """

    knots: Float[Array, " n"]
    coeffs: Float[Array, "4 n1 6"]
    external: ExternalLoad

    @classmethod
    def from_samples(
        cls, t: ArrayLike, poses: ArrayLike, external: ExternalLoad | None = None
    ) -> TableCommand:
        """Build the spline from sample times (n,) and poses (n, 6) (host side)."""
        from scipy.interpolate import CubicSpline

        t = np.asarray(t, dtype=np.float64)
        poses = np.asarray(poses, dtype=np.float64)
        if t.ndim != 1 or poses.shape != (t.size, 6):
            raise ValueError(f"need t (n,) and poses (n, 6), got {t.shape} and {poses.shape}")
        if t.size < 4:
            raise ValueError(f"a tabulated command needs at least 4 rows, got {t.size}")
        if not np.all(np.diff(t) > 0):
            raise ValueError("tabulated command times must be strictly increasing")
        spline = CubicSpline(t, poses, axis=0)
        return cls(knots=_f(t), coeffs=_f(spline.c), external=external or ExternalLoad.none())

    def trajectory(self, t):
        n = self.knots.shape[0]
        tc = jnp.clip(t, self.knots[0], self.knots[-1])
        inside = (t >= self.knots[0]) & (t <= self.knots[-1])
        i = jnp.clip(jnp.searchsorted(self.knots, tc, side="right") - 1, 0, n - 2)
        h = tc - self.knots[i]
        c3, c2, c1, c0 = (self.coeffs[k, i] for k in range(4))
        pose = ((c3 * h + c2) * h + c1) * h + c0
        rate = (3 * c3 * h + 2 * c2) * h + c1
        acc = 6 * c3 * h + 2 * c2
        return pose, jnp.where(inside, rate, 0.0), jnp.where(inside, acc, 0.0)


#: `[command] type` -> class (the test signals "chirp", "multisine", "random": `_signals.py`).
COMMAND_TYPES = {
    "sine": SineCommand,
    "constant_velocity": ConstantVelocityCommand,
    "static": StaticCommand,
    "table": TableCommand,
}


def command_type_name(command: AbstractCommand) -> str:
    """The `type` of `command` in a command file (a test signal names its own:
    `_signals.py`, `command_type`)."""
    kind = getattr(command, "command_type", None)
    if kind is not None:
        return kind
    for name, cls in COMMAND_TYPES.items():
        if isinstance(command, cls):
            return name
    raise ValueError(f"unknown command class {type(command).__name__}")

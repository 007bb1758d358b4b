"""The State pytree and its flat 90-vector interchange layout (model-notes section 1)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

#: (field, width in the flat vector, shape) in interchange order.
LAYOUT: tuple[tuple[str, int, tuple[int, ...]], ...] = (
    ("r_I", 3, (3,)),  # x_I, y_I, z_I: table c.g., inertial axes, m (x_I down)
    ("euler", 3, (3,)),  # theta, psi, phi: Euler angles, order y, z, x, rad
    ("v_T", 3, (3,)),  # c.g. velocity in table axes, m/s (Q1..Q3 rates)
    ("omega", 3, (3,)),  # body rates w_x, w_y, w_z in table axes, rad/s (Q4..Q6)
    ("q_e", 12, (6, 2)),  # bending (y_e, z_e) per actuator at x_s = l_c, m (Q7..Q18)
    ("qdot_e", 12, (6, 2)),  # their rates, m/s
    ("p1", 6, (6,)),  # cap (push) side: deviation from the valve null p_s/2, Pa
    ("p2", 6, (6,)),  # rod (pull) side: deviation from the valve null p_s/2, Pa
    ("x_s", 6, (6,)),  # position-feedback filter output, m
    ("xdot_s", 6, (6,)),  # its rate, m/s
    ("a0", 6, (6,)),  # pressure-feedback lag output, V
    ("a1", 6, (6,)),  # pressure-feedback high-pass output, V
    ("e", 6, (6,)),  # lead-lag output, V
    ("Q0", 6, (6,)),  # valve no-load flow, m^3/s
    ("Qdot0", 6, (6,)),  # its rate, m^3/s^2
)
N_STATES = sum(w for _, w, _ in LAYOUT)

#: typical magnitude of each field: the solver's absolute tolerance is rtol times this.
TYPICAL_SCALE: dict[str, float] = {
    "r_I": 1.0, "euler": 0.1, "v_T": 0.1, "omega": 0.1, "q_e": 1e-5, "qdot_e": 1e-2,
    "p1": 1e6, "p2": 1e6, "x_s": 1.0, "xdot_s": 0.1, "a0": 1e-2, "a1": 1e-2, "e": 1e-2,
    "Q0": 1e-3, "Qdot0": 1.0,
}  # fmt: skip


class State(eqx.Module):
    """The model state (90 numbers), with named fields.

    Fields may carry leading batch dimensions.  `to_flat()` / `State.from_flat(v)` convert to
    and from the flat interchange vector of model-notes section 1 (bending interleaved
    y_e1, z_e1, y_e2, ...).
    """

    r_I: Float[Array, "*b 3"]
    euler: Float[Array, "*b 3"]
    v_T: Float[Array, "*b 3"]
    omega: Float[Array, "*b 3"]
    q_e: Float[Array, "*b 6 2"]
    qdot_e: Float[Array, "*b 6 2"]
    p1: Float[Array, "*b 6"]
    p2: Float[Array, "*b 6"]
    x_s: Float[Array, "*b 6"]
    xdot_s: Float[Array, "*b 6"]
    a0: Float[Array, "*b 6"]
    a1: Float[Array, "*b 6"]
    e: Float[Array, "*b 6"]
    Q0: Float[Array, "*b 6"]
    Qdot0: Float[Array, "*b 6"]

    @property
    def pose(self) -> Float[Array, "*b 6"]:
        """(x_I, y_I, z_I, theta, psi, phi)."""
        return jnp.concatenate([self.r_I, self.euler], axis=-1)

    def to_flat(self) -> Float[Array, "*b 90"]:
        parts = []
        for name, width, shape in LAYOUT:
            x = getattr(self, name)
            parts.append(x.reshape(x.shape[: x.ndim - len(shape)] + (width,)))
        return jnp.concatenate(parts, axis=-1)

    @classmethod
    def from_flat(cls, v: Float[Array, "*b 90"]) -> State:
        v = jnp.asarray(v)
        if v.shape[-1:] != (N_STATES,):
            raise ValueError(f"a flat state has {N_STATES} entries, got shape {v.shape}")
        # one split (transposed to one concatenation), not a slice per field
        cuts = np.cumsum([width for _, width, _ in LAYOUT])[:-1]
        parts = jnp.split(v, cuts, axis=-1)
        fields = {name: x.reshape(v.shape[:-1] + shape)
                  for (name, _, shape), x in zip(LAYOUT, parts, strict=True)}  # fmt: skip
        return cls(**fields)

    @classmethod
    def zeros(cls) -> State:
        return cls.from_flat(jnp.zeros(N_STATES))

    @classmethod
    def typical_scale(cls) -> State:
        """A State whose every entry is the typical magnitude of that field."""
        return cls(**{n: jnp.full(s, TYPICAL_SCALE[n]) for n, _, s in LAYOUT})


def field_names() -> list[str]:
    return [n for n, _, _ in LAYOUT]

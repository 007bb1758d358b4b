"""Facility parameters: one equinox Module per section of the parameter file.

Every numeric value is a float64 JAX array leaf, so any parameter can be swept with
`jax.vmap` or differentiated with `jax.grad`.  The `[model]` switches select code paths and
are static fields.  File reading and writing lives in `ddts_jax.io`; this module only knows
the structure and the physical validity rules.
"""

from __future__ import annotations

from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from . import _schema
from ._schema import MODEL_CHOICES as MODEL_CHOICES
from ._schema import numeric_keys as numeric_keys

Scalar = Float[Array, ""]


def _f(x: Any) -> Array:
    return jnp.asarray(x, dtype=jnp.float64)


class ModelOptions(eqx.Module):
    """`[model]` switches (static: they select code paths, they are not swept)."""

    bending: bool = eqx.field(static=True, default=True)
    velocity_terms: str = eqx.field(static=True, default="seed")
    hp_form: str = eqx.field(static=True, default="consistent")


class Table(eqx.Module):
    """`[table]`: rigid table mass properties (seed m_T, I_xx ... I_yz) and gravity."""

    m_T: Scalar
    I_xx: Scalar
    I_yy: Scalar
    I_zz: Scalar
    I_xy: Scalar
    I_xz: Scalar
    I_yz: Scalar
    g: Scalar

    @property
    def I_T(self) -> Float[Array, "3 3"]:
        """Inertia tensor (products of inertia enter with a minus sign)."""
        return jnp.stack(
            [
                jnp.stack([self.I_xx, -self.I_xy, -self.I_xz]),
                jnp.stack([-self.I_xy, self.I_yy, -self.I_yz]),
                jnp.stack([-self.I_xz, -self.I_yz, self.I_zz]),
            ]
        )


class Geometry(eqx.Module):
    """`[geometry]`: table swivel points r_a (table axes) and floor joints (y_f, z_f)."""

    r_a: Float[Array, "6 3"]
    y_f: Float[Array, "6"]
    z_f: Float[Array, "6"]

    @property
    def floor_joints(self) -> Float[Array, "6 3"]:
        """Floor swivel joints (0, y_f, z_f) in inertial axes."""
        return jnp.stack([jnp.zeros_like(self.y_f), self.y_f, self.z_f], axis=-1)


class Actuator(eqx.Module):
    """`[actuator]`: geometry, mass and flexibility of each actuator (eqs 30-36)."""

    l_0: Scalar
    l_pm: Scalar
    l_c: Scalar
    l_r: Scalar
    EI_r: Scalar
    m_p: Scalar
    I_Ac: Scalar
    zeta_e: Scalar


class Hydraulics(eqx.Module):
    """`[hydraulics]`: oil, areas, volumes, valve and leakage coefficients (eqs 37-40)."""

    beta_e: Scalar
    A_1: Scalar
    A_2: Scalar
    V_01: Scalar
    V_02: Scalar
    K_c: Scalar
    C_p: Scalar
    p_s: Scalar | None = None  # optional supply pressure (not in the model's equations)


class Friction(eqx.Module):
    """`[friction]`: viscous damping and coulomb friction with its velocity band (41-43)."""

    B_p: Scalar
    F_f: Scalar
    v_bw: Scalar


class Servo(eqx.Module):
    """`[servo]`: gains and filter corners of the servo electronics (eqs 22-29).

    The optional elements switch off exactly as the seed says: `beta < 1` (lead-lag),
    `omega_v < 1` (valve dynamics), `omega_s < 1` (position-feedback filter).  The tests
    are done with `jnp.where`, so a `vmap`ped batch may mix switched-on and -off members.
    """

    K_f: Scalar
    K_rc: Scalar
    K_r: Scalar
    K_g: Scalar
    K_pf: Scalar
    omega_pf1: Scalar
    omega_pf: Scalar
    alpha: Scalar
    beta: Scalar
    omega_v: Scalar
    zeta_v: Scalar
    omega_s: Scalar
    zeta_s: Scalar


class Params(eqx.Module):
    """The whole facility: one sub-module per parameter-file section."""

    model: ModelOptions
    table: Table
    geometry: Geometry
    actuator: Actuator
    hydraulics: Hydraulics
    friction: Friction
    servo: Servo


#: section name -> Module class, in file order.
SECTIONS: dict[str, type[eqx.Module]] = {
    "model": ModelOptions,
    "table": Table,
    "geometry": Geometry,
    "actuator": Actuator,
    "hydraulics": Hydraulics,
    "friction": Friction,
    "servo": Servo,
}


def section_keys(section: str) -> list[str]:
    """Key names of one section, in file order (the optional ones excluded)."""
    return list(_schema.MODEL_KEYS if section == "model" else _schema.NUMERIC_KEYS[section])


def get_value(params: Params, key: str) -> Array:
    """The value of a dotted numeric key (`"hydraulics.beta_e"`)."""
    section, name = _schema.split_key(key)
    return getattr(getattr(params, section), name)


def set_value(params: Params, key: str, value: Any) -> Params:
    """A copy of `params` with one dotted numeric key replaced (works under `jit`/`grad`)."""
    section, name = _schema.split_key(key)
    old = get_value(params, key)
    new = jnp.asarray(value, dtype=jnp.float64)
    if new.shape != old.shape:
        raise ValueError(f"{key}: expected shape {old.shape}, got {new.shape}")
    return eqx.tree_at(lambda p: getattr(getattr(p, section), name), params, new)


def params_from_dict(data: dict[str, dict[str, Any]], source: str = "<dict>") -> Params:
    """Build `Params` from a nested `{section: {key: value}}` mapping, checked by
    `_schema.check_params_dict` (raises `ParameterError` naming `source`, key and value)."""
    require_float64()
    checked = _schema.check_params_dict(data, source)
    built = {}
    for section, cls in SECTIONS.items():
        values = checked[section]
        if section != "model":
            values = {k: _f(v) for k, v in values.items()}
        built[section] = cls(**values)
    return Params(**built)


def params_to_dict(params: Params) -> dict[str, dict[str, Any]]:
    """The nested `{section: {key: value}}` mapping of plain Python values (for TOML)."""
    out: dict[str, dict[str, Any]] = {}
    for section in SECTIONS:
        module = getattr(params, section)
        out[section] = {}
        keys = section_keys(section) + list(_schema.OPTIONAL_KEYS.get(section, {}))
        for key in keys:
            value = getattr(module, key)
            if value is None:
                continue
            if section != "model":
                value = np.asarray(value, dtype=np.float64).tolist()
            out[section][key] = value
    return out


def validate_params(params: Params, source: str = "<params>") -> None:
    """Check that concrete parameter values are physically possible (`_schema.check_physical`:
    the rules are listed there); raises `ParameterError` naming the first offending key."""
    _schema.check_physical(params_to_dict(params), source)


def require_float64() -> None:
    """Raise a clear error unless JAX's 64-bit mode is on (the model needs float64)."""
    import jax

    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            "ddts_jax needs float64 (pressures ~1e6 Pa next to lengths ~1e-6 m), and JAX's "
            "64-bit mode is off: call jax.config.update('jax_enable_x64', True) (or set "
            "JAX_ENABLE_X64=1) before creating any array; the ddts command line does this itself"
        )

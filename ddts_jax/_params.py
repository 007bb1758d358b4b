"""Facility parameters: one equinox Module per section of the parameter file.

Every numeric value is a float64 JAX array leaf, so any parameter can be swept with
`jax.vmap` or differentiated with `jax.grad`.  The `[model]` switches select code paths and
are static fields.  File reading and writing lives in `ddts_jax.io`; this module only knows
the structure and the physical validity rules.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._errors import ParameterError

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

#: shapes of the non-scalar numeric keys.
SHAPES: dict[str, tuple[int, ...]] = {
    "geometry.r_a": (6, 3),
    "geometry.y_f": (6,),
    "geometry.z_f": (6,),
}

MODEL_CHOICES: dict[str, tuple[Any, ...]] = {
    "bending": (True, False),
    "velocity_terms": ("seed", "full"),
    "hp_form": ("consistent", "seed_literal"),
}


def section_keys(section: str) -> list[str]:
    """Key names of one section, in declaration order."""
    return [f.name for f in dataclasses.fields(SECTIONS[section])]


def numeric_keys() -> list[str]:
    """All dotted numeric keys, e.g. `"hydraulics.beta_e"`."""
    return [f"{s}.{k}" for s in SECTIONS if s != "model" for k in section_keys(s)]


def _split(key: str) -> tuple[str, str]:
    try:
        section, name = key.split(".")
    except ValueError:
        raise KeyError(f"parameter key {key!r} is not of the form 'section.key'") from None
    if section not in SECTIONS or section == "model" or name not in section_keys(section):
        raise KeyError(f"unknown parameter key {key!r}")
    return section, name


def get_value(params: Params, key: str) -> Array:
    """The value of a dotted numeric key (`"hydraulics.beta_e"`)."""
    section, name = _split(key)
    return getattr(getattr(params, section), name)


def set_value(params: Params, key: str, value: Any) -> Params:
    """A copy of `params` with one dotted numeric key replaced (works under `jit`/`grad`)."""
    section, name = _split(key)
    old = get_value(params, key)
    new = jnp.asarray(value, dtype=jnp.float64)
    if new.shape != old.shape:
        raise ValueError(f"{key}: expected shape {old.shape}, got {new.shape}")
    return eqx.tree_at(lambda p: getattr(getattr(p, section), name), params, new)


def params_from_dict(data: dict[str, dict[str, Any]], source: str = "<dict>") -> Params:
    """Build and validate `Params` from a nested `{section: {key: value}}` mapping.

    Raises `ParameterError` (naming `source`, the key and the value) for an unknown or
    missing section or key, a wrong type or shape, a non-finite or physically impossible
    value, or an unknown model option.
    """
    if not isinstance(data, dict):
        raise ParameterError(source, None, data, "expected a table of sections")
    for section in data:
        if section not in SECTIONS:
            raise ParameterError(source, section, None, f"unknown section [{section}]")
    built: dict[str, Any] = {}
    for section, cls in SECTIONS.items():
        if section not in data:
            raise ParameterError(source, section, None, f"missing section [{section}]")
        table = data[section]
        if not isinstance(table, dict):
            raise ParameterError(source, section, table, "expected a table")
        keys = section_keys(section)
        for key in table:
            if key not in keys:
                raise ParameterError(source, f"{section}.{key}", table[key], "unknown key")
        values = {}
        for key in keys:
            dotted = f"{section}.{key}"
            if key not in table:
                raise ParameterError(source, dotted, None, "missing key")
            raw = table[key]
            if section == "model":
                if raw not in MODEL_CHOICES[key] or type(raw) is not type(MODEL_CHOICES[key][0]):
                    choices = ", ".join(repr(c) for c in MODEL_CHOICES[key])
                    raise ParameterError(source, dotted, raw, f"must be one of {choices}")
                values[key] = raw
            else:
                values[key] = _f(_numeric(source, dotted, raw, SHAPES.get(dotted, ())))
        built[section] = cls(**values)
    params = Params(**built)
    validate_params(params, source)
    return params


def _numeric(source: str, key: str, raw: Any, shape: tuple[int, ...]) -> np.ndarray:
    def bad(what: str) -> ParameterError:
        return ParameterError(source, key, raw, what)

    def is_number(x: Any) -> bool:
        return isinstance(x, (int, float)) and not isinstance(x, bool)

    if shape == ():
        if not is_number(raw):
            return _raise(bad("expected a number"))
        arr = np.asarray(float(raw))
    else:
        try:
            arr = np.asarray(raw, dtype=object)
        except Exception:  # ragged nesting
            return _raise(bad(f"expected an array of shape {shape}"))
        if arr.shape != shape:
            got = "ragged" if arr.dtype == object and arr.ndim < len(shape) else arr.shape
            return _raise(bad(f"expected an array of shape {shape}, got shape {got}"))
        for index in np.ndindex(arr.shape):
            if not is_number(arr[index]):
                where = f"{key}[{']['.join(str(i) for i in index)}]"
                raise ParameterError(source, where, arr[index], "expected a number")
        arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        return _raise(bad("must be finite"))
    return arr


def _raise(err: Exception):
    raise err


def params_to_dict(params: Params) -> dict[str, dict[str, Any]]:
    """The nested `{section: {key: value}}` mapping of plain Python values (for TOML)."""
    out: dict[str, dict[str, Any]] = {}
    for section in SECTIONS:
        module = getattr(params, section)
        out[section] = {}
        for key in section_keys(section):
            value = getattr(module, key)
            if section != "model":
                value = np.asarray(value, dtype=np.float64).tolist()
            out[section][key] = value
    return out


def validate_params(params: Params, source: str = "<params>") -> None:
    """Check that concrete parameter values are physically possible.

    Raises `ParameterError` naming the first offending key and its value.  The rules: masses,
    areas, volumes, stiffness and the oil bulk modulus positive; the table inertia tensor
    positive definite; A_2 < A_1; 0 < l_c < l_0 (the rod-seal station lies inside the
    shortest leg) and l_0 + l_pm - l_c < l_r (the rod reaches the seal at full stroke);
    the rod-side volume positive over the whole stroke; the 18x18 mass matrix positive
    definite over the stroke (I_A - m_q l_c^2 > 0); coefficients, gains, damping ratios and
    filter corners non-negative, with K_f, K_g, omega_pf1, alpha and v_bw positive.
    """
    for key, choices in MODEL_CHOICES.items():  # also for Params built in Python
        value = getattr(params.model, key)
        if value not in choices:
            options = ", ".join(repr(c) for c in choices)
            raise ParameterError(source, f"model.{key}", value, f"must be one of {options}")
    v = {k: np.asarray(get_value(params, k), dtype=np.float64) for k in numeric_keys()}
    for key, value in v.items():
        if not np.all(np.isfinite(value)):
            raise ParameterError(source, key, value.tolist(), "must be finite")

    def need(cond: bool, key: str, what: str) -> None:
        if not cond:
            value = v[key]
            raise ParameterError(source, key, value.tolist() if value.ndim else float(value), what)

    positive = [
        "table.m_T", "actuator.l_0", "actuator.l_pm", "actuator.l_c", "actuator.l_r",
        "actuator.EI_r", "actuator.m_p", "hydraulics.beta_e", "hydraulics.A_1",
        "hydraulics.A_2", "hydraulics.V_01", "hydraulics.V_02", "friction.v_bw",
        "servo.K_f", "servo.K_g", "servo.omega_pf1", "servo.alpha",
    ]  # fmt: skip
    for key in positive:
        need(v[key] > 0, key, "must be positive")
    non_negative = [
        "table.g", "actuator.I_Ac", "actuator.zeta_e", "hydraulics.K_c", "hydraulics.C_p",
        "friction.B_p", "friction.F_f", "servo.K_pf", "servo.omega_pf", "servo.beta",
        "servo.omega_v", "servo.zeta_v", "servo.omega_s", "servo.zeta_s",
    ]  # fmt: skip
    for key in non_negative:
        need(v[key] >= 0, key, "must not be negative")
    eig = np.linalg.eigvalsh(np.asarray(params.table.I_T))
    if not np.all(eig > 0):
        names = ("I_xx", "I_yy", "I_zz", "I_xy", "I_xz", "I_yz")
        values = {n: float(v[f"table.{n}"]) for n in names}
        raise ParameterError(source, "table.I_xx ... I_yz", values,
                             f"inertia tensor not positive definite (smallest eigenvalue "
                             f"{eig.min():.6g} kg m^2)")  # fmt: skip
    need(v["hydraulics.A_2"] < v["hydraulics.A_1"], "hydraulics.A_2",
         f"must be smaller than hydraulics.A_1 = {float(v['hydraulics.A_1'])}")  # fmt: skip
    l_0, l_pm, l_c, l_r = (v[f"actuator.{k}"] for k in ("l_0", "l_pm", "l_c", "l_r"))
    need(l_c < l_0, "actuator.l_c",
         f"must be smaller than actuator.l_0 = {float(l_0)} (seal inside the shortest leg)")
    need(l_0 + l_pm - l_c < l_r, "actuator.l_r",
         f"must exceed l_0 + l_pm - l_c = {float(l_0 + l_pm - l_c)} (rod reaches the seal)")
    need(v["hydraulics.V_02"] - v["hydraulics.A_2"] * l_pm > 0, "hydraulics.V_02",
         f"must exceed A_2 * l_pm = {float(v['hydraulics.A_2'] * l_pm)} (rod-side volume "
         "at full stroke)")  # fmt: skip
    m_p, I_Ac = v["actuator.m_p"], v["actuator.I_Ac"]
    l_star = np.clip(l_r / 2, l_0, l_0 + l_pm)  # where I_A(l_p) is smallest in the stroke
    I_A_min = I_Ac + m_p * l_r**2 / 12 + m_p * (l_star - l_r / 2) ** 2
    m_q = I_Ac / l_c**2 + m_p / 2
    need(I_A_min - m_q * l_c**2 > 0, "actuator.I_Ac",
         "mass matrix not positive definite: I_A - m_q l_c^2 <= 0 somewhere in the stroke")

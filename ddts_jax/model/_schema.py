"""The parameter- and command-file schema: every key with its unit and meaning, and the
checks of a file's values.  Plain Python and NumPy only (no JAX), so that the command line
can reject a bad file at once, before JAX is imported, and `ddts params` can list the keys.

The JAX side (`_params.py`, `io/_toml.py`) builds the equinox Modules from the values these
checks return.  Seed equation numbers are given with each key in `docs/model.md`.
"""

from __future__ import annotations

import difflib
import io
import os
import tomllib
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .._errors import ParameterError
from . import _signal_schema as _sig


class Key(NamedTuple):
    """One key of a file: its unit (SI; electronics signals in volts), meaning and shape."""

    unit: str
    meaning: str
    shape: tuple[int, ...] = ()


#: `[model]` switches and their choices (the first is the default in the reference file).
MODEL_CHOICES: dict[str, tuple[Any, ...]] = {
    "bending": (True, False),
    "velocity_terms": ("seed", "full"),
    "hp_form": ("consistent", "seed_literal"),
}

MODEL_KEYS: dict[str, Key] = {
    "bending": Key("-", "include the 12 actuator bending DOF (eqs 30-36)"),
    "velocity_terms": Key("-", '"seed": the seed\'s simplified velocity terms (eqs 80/81); '
                               '"full": the exact Lagrangian terms'),
    "hp_form": Key("-", 'pressure-feedback high-pass (eq 25b): "consistent" or the printed '
                        '"seed_literal" form'),
}  # fmt: skip

#: numeric sections: key -> Key, in file order.
NUMERIC_KEYS: dict[str, dict[str, Key]] = {
    "table": {
        "m_T": Key("kg", "table mass incl. mounted docking hardware"),
        "I_xx": Key("kg m^2", "moment of inertia about x_T (vertical, down)"),
        "I_yy": Key("kg m^2", "moment of inertia about y_T"),
        "I_zz": Key("kg m^2", "moment of inertia about z_T"),
        "I_xy": Key("kg m^2", "product of inertia int(x y dm) (tensor entry -I_xy)"),
        "I_xz": Key("kg m^2", "product of inertia int(x z dm) (tensor entry -I_xz)"),
        "I_yz": Key("kg m^2", "product of inertia int(y z dm) (tensor entry -I_yz)"),
        "g": Key("m/s^2", "gravitational acceleration along +x_I (down)"),
    },
    "geometry": {
        "r_a": Key("m", "table swivel points in table axes, one row (x, y, z) per actuator",
                   (6, 3)),  # fmt: skip
        "y_f": Key("m", "floor swivel joints, inertial y_I per actuator", (6,)),
        "z_f": Key("m", "floor swivel joints, inertial z_I per actuator", (6,)),
    },
    "actuator": {
        "l_0": Key("m", "retracted length between swivel joints"),
        "l_pm": Key("m", "maximum stroke (legs live in [l_0, l_0 + l_pm])"),
        "l_c": Key("m", "floor swivel to rod-seal centre line at the cylinder end"),
        "l_r": Key("m", "piston-rod length (piston to table swivel)"),
        "EI_r": Key("N m^2", "rod bending stiffness (EI)_r"),
        "m_p": Key("kg", "driven mass (piston + rod)"),
        "I_Ac": Key("kg m^2", "cylinder structure inertia about the floor pivot (excl. m_p)"),
        "zeta_e": Key("-", "damping ratio of actuator bending"),
    },
    "hydraulics": {
        "beta_e": Key("Pa", "effective bulk modulus of the oil"),
        "A_1": Key("m^2", "push (cap-side) piston area"),
        "A_2": Key("m^2", "pull (rod-side) piston area"),
        "V_01": Key("m^3", "cap-side volume at zero stroke (l_p = l_0)"),
        "V_02": Key("m^3", "rod-side volume at zero stroke"),
        "K_c": Key("m^3/(s Pa)", "valve flow-pressure coefficient"),
        "C_p": Key("m^3/(s Pa)", "leakage coefficient across the piston"),
    },
    "friction": {
        "B_p": Key("N s/m", "viscous damping coefficient of an actuator"),
        "F_f": Key("N", "coulomb friction force of an actuator (seals)"),
        "v_bw": Key("m/s", "velocity band of the coulomb friction"),
    },
    "servo": {
        "K_f": Key("V/m", "displacement feedback and command gain"),
        "K_rc": Key("V s/m", "velocity command gain (feed-forward)"),
        "K_r": Key("V s/m", "velocity feedback gain"),
        "K_g": Key("m^3/(s V)", "electronics + valve forward-loop gain"),
        "K_pf": Key("V/Pa", "pressure feedback gain"),
        "omega_pf1": Key("rad/s", "break frequency of the pressure-feedback first-order lag"),
        "omega_pf": Key("rad/s", "break frequency of the pressure-feedback high-pass"),
        "alpha": Key("rad/s", "lead-lag zero corner frequency"),
        "beta": Key("rad/s", "lead-lag pole corner frequency; beta < 1 switches the network off"),
        "omega_v": Key("rad/s", "servo-valve natural frequency; < 1 switches valve dynamics off"),
        "zeta_v": Key("-", "servo-valve damping ratio"),
        "omega_s": Key("rad/s", "position-feedback filter frequency; < 1 switches it off"),
        "zeta_s": Key("-", "position-feedback filter damping ratio"),
    },
}

#: optional keys: not part of the model's equations, reported when given.
OPTIONAL_KEYS: dict[str, dict[str, Key]] = {
    "hydraulics": {
        "p_s": Key("Pa", "supply pressure (optional): p1, p2 are deviations from the valve "
                         "null pressure p_s/2; with p_s the absolute chamber pressures are "
                         "reported and checked against [0, p_s]"),
    },
}  # fmt: skip

SECTION_ORDER = ("model", "table", "geometry", "actuator", "hydraulics", "friction", "servo")

#: commands
POSE_NAMES = ("x_I", "y_I", "z_I", "theta", "psi", "phi")
POSE_UNITS = ("m", "m", "m", "rad", "rad", "rad")
X0_KEYS = ("x_I0", "y_I0", "z_I0", "theta_0", "psi_0", "phi_0")
DELTA_KEYS = tuple(f"delta_{n}" for n in POSE_NAMES)
RATE_KEYS = ("delta_xdot_I", "delta_ydot_I", "delta_zdot_I",
             "delta_thetadot", "delta_psidot", "delta_phidot")  # fmt: skip
COMMAND_TYPES = ("sine", "constant_velocity", "static", "table", *_sig.SIGNAL_TYPES)
COMMAND_KEYS: dict[str, Key] = {
    "type": Key("-", 'one of "sine" (eq 15), "constant_velocity" (eq 16), "static", "table", '
                     '"chirp", "multisine", "random" (test signals, _signal_schema.py)'),
    "omega_c": Key("rad/s", "sine command frequency"),
    "file": Key("-", "table: CSV pose history (t, x_I, ..., phi), relative to the file"),
    **{k: Key(u, f"initial (centre) {n} of the table c.g.")
       for k, n, u in zip(X0_KEYS, POSE_NAMES, POSE_UNITS)},
    **{k: Key(u, f"sine amplitude of {n}") for k, n, u in zip(DELTA_KEYS, POSE_NAMES, POSE_UNITS)},
    **{k: Key(f"{u}/s", f"constant-velocity rate of {n}")
       for k, n, u in zip(RATE_KEYS, POSE_NAMES, POSE_UNITS)},
    **{k: Key(*spec) for k, spec in _sig.SIGNAL_KEYS.items()},
}  # fmt: skip
REQUIRED = {
    "sine": ("omega_c", *X0_KEYS, *DELTA_KEYS),
    "constant_velocity": (*X0_KEYS, *RATE_KEYS),
    "static": X0_KEYS,
    "table": ("file",),
    **{k: (*X0_KEYS, *keys) for k, keys in _sig.SIGNAL_REQUIRED.items()},
}
EXTERNAL_KEYS: dict[str, Key] = {
    "F_ext": Key("N", "amplitude of the sinusoidal external force, table axes at the c.g.", (3,)),
    "M_ext": Key("N m", "amplitude of the sinusoidal external moment, table axes", (3,)),
    "omega_F": Key("rad/s", "frequency of the external force and moment"),
}


# --- names -------------------------------------------------------------------------------


def did_you_mean(name: str, choices) -> str:
    """`" (did you mean 'x'?)"` for the closest of `choices`, or `""`."""
    close = difflib.get_close_matches(name, list(choices), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


def numeric_keys() -> list[str]:
    """All dotted numeric keys of the model, e.g. `"hydraulics.beta_e"`."""
    return [f"{s}.{k}" for s, keys in NUMERIC_KEYS.items() for k in keys]


def split_key(key: str) -> tuple[str, str]:
    """`"section.name"` -> (section, name) for a numeric model key; `KeyError` with a
    suggestion otherwise."""
    section, sep, name = key.partition(".")
    if not sep or "." in name:
        raise KeyError(f"parameter key {key!r} is not of the form 'section.key'"
                       f"{did_you_mean(key, numeric_keys())}")  # fmt: skip
    if section not in NUMERIC_KEYS or name not in NUMERIC_KEYS[section]:
        raise KeyError(f"unknown parameter key {key!r}{did_you_mean(key, numeric_keys())}")
    return section, name


def _unknown(source: str, key: str, value: Any, known, what: str = "unknown key"):
    name = key.rpartition(".")[2]
    return ParameterError(source, key, value, f"{what}{did_you_mean(name, known)}")


# --- files -------------------------------------------------------------------------------


def read_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file raises `ParameterError`."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ParameterError(str(path), None, None, "file not found") from None
    except IsADirectoryError:
        raise ParameterError(str(path), None, None, "is a directory, not a file") from None
    except NotADirectoryError:
        raise ParameterError(str(path), None, None, "a folder on the path is a file") from None
    except PermissionError:
        raise ParameterError(str(path), None, None, "permission denied") from None
    except tomllib.TOMLDecodeError as err:
        raise ParameterError(str(path), None, None, f"malformed TOML: {err}") from None
    except UnicodeDecodeError:
        raise ParameterError(str(path), None, None, "not a text (UTF-8) file") from None


def _is_number(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _numeric(source: str, key: str, raw: Any, shape: tuple[int, ...]) -> np.ndarray:
    if shape == ():
        if not _is_number(raw):
            raise ParameterError(source, key, raw, "expected a number")
        arr = np.asarray(float(raw))
    else:
        try:
            arr = np.asarray(raw, dtype=object)
        except Exception:  # ragged nesting
            raise ParameterError(source, key, raw, f"expected an array of shape {shape}") from None
        if arr.shape != shape:
            got = "ragged" if arr.dtype == object and arr.ndim < len(shape) else arr.shape
            what = f"expected an array of shape {shape}, got shape {got}"
            raise ParameterError(source, key, raw, what)
        for index in np.ndindex(arr.shape):
            if not _is_number(arr[index]):
                where = f"{key}[{']['.join(str(i) for i in index)}]"
                raise ParameterError(source, where, arr[index], "expected a number")
        arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise ParameterError(source, key, raw, "must be finite")
    return arr


def check_params_dict(data: Any, source: str = "<dict>") -> dict[str, dict[str, Any]]:
    """Check a nested `{section: {key: value}}` facility mapping; return it with every
    numeric value as a float64 NumPy array (model switches as given, optional keys only
    when present).

    Raises `ParameterError` (naming `source`, the key and the value, with a suggestion for
    a misspelt name) for an unknown or missing section or key, a wrong type or shape, a
    non-finite or physically impossible value (`check_physical`), or an unknown option.
    """
    if not isinstance(data, dict):
        raise ParameterError(source, None, data, "expected a table of sections")
    for section in data:
        if section not in SECTION_ORDER:
            raise _unknown(source, section, None, SECTION_ORDER,
                           f"unknown section [{section}]")  # fmt: skip
    out: dict[str, dict[str, Any]] = {}
    for section in SECTION_ORDER:
        if section not in data:
            raise ParameterError(source, section, None, f"missing section [{section}]")
        table = data[section]
        if not isinstance(table, dict):
            raise ParameterError(source, section, table, "expected a table")
        required = MODEL_KEYS if section == "model" else NUMERIC_KEYS[section]
        optional = OPTIONAL_KEYS.get(section, {})
        for key in table:
            if key not in required and key not in optional:
                raise _unknown(source, f"{section}.{key}", table[key], [*required, *optional])
        values: dict[str, Any] = {}
        for key in required:
            dotted = f"{section}.{key}"
            if key not in table:
                raise ParameterError(source, dotted, None, "missing key")
            raw = table[key]
            if section == "model":
                choices = MODEL_CHOICES[key]
                if raw not in choices or type(raw) is not type(choices[0]):
                    options = ", ".join(repr(c) for c in choices)
                    raise ParameterError(source, dotted, raw, f"must be one of {options}")
                values[key] = raw
            else:
                values[key] = _numeric(source, dotted, raw, required[key].shape)
        for key in optional:
            if key in table:
                values[key] = _numeric(source, f"{section}.{key}", table[key], optional[key].shape)
        out[section] = values
    check_physical(out, source)
    return out


def check_physical(values: dict[str, dict[str, Any]], source: str = "<params>") -> None:
    """Check that concrete parameter values are physically possible.

    Raises `ParameterError` naming the first offending key and its value.  The rules: masses,
    areas, volumes, stiffness and the oil bulk modulus positive; the table inertia tensor
    positive definite; A_2 < A_1; 0 < l_c < l_0 (the rod-seal station lies inside the
    shortest leg) and l_0 + l_pm - l_c < l_r (the rod reaches the seal at full stroke);
    the rod-side volume positive over the whole stroke; the 18x18 mass matrix positive
    definite over the stroke (I_A - m_q l_c^2 > 0); coefficients, gains, damping ratios and
    filter corners non-negative, with K_f, K_g, omega_pf1, alpha and v_bw positive; a
    supply pressure, when given, positive.

    Keep every rule an elementwise condition that must hold for all elements (`np.all`):
    the sweep checks a whole chunk at once by passing arrays for its varied keys
    (`sweep._chunk.ChunkRunner._invalid`; tests/test_sweep.py compares it with the
    sample-by-sample check).
    """
    for key, choices in MODEL_CHOICES.items():
        value = values["model"][key]
        if value not in choices:
            options = ", ".join(repr(c) for c in choices)
            raise ParameterError(source, f"model.{key}", value, f"must be one of {options}")
    v = {f"{s}.{k}": np.asarray(x, dtype=np.float64)
         for s, sec in values.items() if s != "model" for k, x in sec.items()}  # fmt: skip
    for key, value in v.items():
        if not np.all(np.isfinite(value)):
            raise ParameterError(source, key, value.tolist(), "must be finite")

    def need(cond, key: str, what: str) -> None:
        if not np.all(cond):
            value = v[key]
            raise ParameterError(source, key, value.tolist() if value.ndim else float(value), what)

    positive = [
        "table.m_T", "actuator.l_0", "actuator.l_pm", "actuator.l_c", "actuator.l_r",
        "actuator.EI_r", "actuator.m_p", "hydraulics.beta_e", "hydraulics.A_1",
        "hydraulics.A_2", "hydraulics.V_01", "hydraulics.V_02", "friction.v_bw",
        "servo.K_f", "servo.K_g", "servo.omega_pf1", "servo.alpha",
    ]  # fmt: skip
    if "hydraulics.p_s" in v:
        positive.append("hydraulics.p_s")
    for key in positive:
        need(v[key] > 0, key, "must be positive")
    non_negative = [
        "table.g", "actuator.I_Ac", "actuator.zeta_e", "hydraulics.K_c", "hydraulics.C_p",
        "friction.B_p", "friction.F_f", "servo.K_pf", "servo.omega_pf", "servo.beta",
        "servo.omega_v", "servo.zeta_v", "servo.omega_s", "servo.zeta_s",
    ]  # fmt: skip
    for key in non_negative:
        need(v[key] >= 0, key, "must not be negative")
    names = ("I_xx", "I_yy", "I_zz", "I_xy", "I_xz", "I_yz")
    I_xx, I_yy, I_zz, I_xy, I_xz, I_yz = (float(v[f"table.{n}"]) for n in names)
    I_T = np.array([[I_xx, -I_xy, -I_xz], [-I_xy, I_yy, -I_yz], [-I_xz, -I_yz, I_zz]])
    eig = np.linalg.eigvalsh(I_T)
    if not np.all(eig > 0):
        raise ParameterError(source, "table.I_xx ... I_yz",
                             {n: float(v[f"table.{n}"]) for n in names},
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


def check_params_file(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """`check_params_dict` of a facility file (no JAX)."""
    return check_params_dict(read_toml(path), str(path))


# --- commands ----------------------------------------------------------------------------


def _number(source: str, key: str, raw: Any) -> float:
    if not _is_number(raw):
        raise ParameterError(source, key, raw, "expected a number")
    if not np.isfinite(raw):
        raise ParameterError(source, key, raw, "must be finite")
    return float(raw)


def _vector3(source: str, key: str, raw: Any) -> list[float]:
    if not isinstance(raw, list) or len(raw) != 3:
        raise ParameterError(source, key, raw, "expected a list of 3 numbers")
    return [_number(source, key, x) for x in raw]


class CheckedCommand(NamedTuple):
    """A checked command file: its type, numbers, external load and (type "table") the
    samples of its pose table."""

    kind: str
    numbers: dict[str, float]
    F_ext: list[float]
    M_ext: list[float]
    omega_F: float
    table: tuple[np.ndarray, np.ndarray] | None
    signal: dict[str, Any] | None = None  # a test signal's values (`_signal_schema`)


def check_command_dict(
    data: Any, source: str = "<dict>", base_dir: str | os.PathLike = "."
) -> CheckedCommand:
    """Check the `{command: ..., external: ...}` mapping of a command file (reading the
    pose table of a `table` command); raises `ParameterError`."""
    if not isinstance(data, dict):
        raise ParameterError(source, None, data, "expected a table of sections")
    for section in data:
        if section not in ("command", "external"):
            raise _unknown(source, section, None, ("command", "external"),
                           f"unknown section [{section}]")  # fmt: skip
    if "command" not in data or not isinstance(data["command"], dict):
        raise ParameterError(source, "command", None, "missing section [command]")
    cmd = data["command"]
    kind = cmd.get("type")
    if kind is None:
        raise ParameterError(source, "command.type", None, "missing key")
    if kind not in COMMAND_TYPES:
        choices = ", ".join(repr(k) for k in COMMAND_TYPES)
        hint = did_you_mean(kind, COMMAND_TYPES) if isinstance(kind, str) else ""
        raise ParameterError(source, "command.type", kind,
                             f"unknown command type (one of {choices}){hint}")  # fmt: skip
    for key in cmd:
        if key not in COMMAND_KEYS:
            raise _unknown(source, f"command.{key}", cmd[key], COMMAND_KEYS)
    for key in REQUIRED[kind]:
        if key not in cmd:
            raise ParameterError(source, f"command.{key}", None,
                                 f"missing key (needed by type {kind!r})")  # fmt: skip
    num = {k: _number(source, f"command.{k}", cmd[k]) for k in cmd
           if k not in ("type", "file", *_sig.STRING_CHOICES)}  # fmt: skip
    signal = _sig.check_signal(source, kind, cmd, num) if kind in _sig.SIGNAL_TYPES else None
    if "omega_c" in num and num["omega_c"] < 0:
        raise ParameterError(source, "command.omega_c", num["omega_c"],
                             "frequency must not be negative")  # fmt: skip
    ext = data.get("external", {})
    if not isinstance(ext, dict):
        raise ParameterError(source, "external", ext, "expected a table")
    for key in ext:
        if key not in EXTERNAL_KEYS:
            raise _unknown(source, f"external.{key}", ext[key], EXTERNAL_KEYS)
    F_ext = _vector3(source, "external.F_ext", ext.get("F_ext", [0.0, 0.0, 0.0]))
    M_ext = _vector3(source, "external.M_ext", ext.get("M_ext", [0.0, 0.0, 0.0]))
    omega_F = _number(source, "external.omega_F", ext.get("omega_F", 0.0))
    if omega_F < 0:
        raise ParameterError(source, "external.omega_F", omega_F,
                             "frequency must not be negative")  # fmt: skip
    table = None
    if kind == "table":
        file = cmd["file"]
        if not isinstance(file, str):
            raise ParameterError(source, "command.file", file, "expected a file name")
        table = read_pose_table(Path(base_dir) / file)
    return CheckedCommand(kind, num, F_ext, M_ext, omega_F, table, signal)


def check_command_file(path: str | os.PathLike) -> CheckedCommand:
    """`check_command_dict` of a command file (no JAX)."""
    path = Path(path)
    return check_command_dict(read_toml(path), str(path), path.parent)


def check_table_samples(source: str, t: np.ndarray, poses: np.ndarray) -> None:
    """File-boundary checks for a tabulated command (raises `ParameterError`)."""
    if t.size < 4:
        raise ParameterError(source, "t", t.size, "a tabulated command needs at least 4 rows")
    bad = np.flatnonzero(~(np.diff(t) > 0))
    if bad.size:
        i = int(bad[0]) + 1
        raise ParameterError(source, f"t (line {i + 2})", float(t[i]),
                             "time must be strictly increasing")  # fmt: skip
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(poses))):
        raise ParameterError(source, "pose", None, "non-finite value in the table")


def read_pose_table(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a tabulated pose history: CSV with a header t, x_I, y_I, z_I, theta, psi, phi."""
    source = str(path)
    try:
        with open(path, encoding="utf-8") as fh:
            header = [h.strip() for h in fh.readline().strip().split(",")]
            body = fh.read()
        if not body.strip():
            raise ParameterError(source, None, None,
                                 "the table has no data rows (needs at least 4)")  # fmt: skip
        rows = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=np.float64)
    except FileNotFoundError:
        raise ParameterError(source, None, None, "file not found") from None
    except (ValueError, UnicodeDecodeError) as err:
        raise ParameterError(source, None, None, f"malformed CSV: {err}") from None
    need = ("t", *POSE_NAMES)
    for name in need:
        if name not in header:
            unknown = [h for h in header if h not in need]  # suggest only absent names
            raise ParameterError(source, name, None, f"missing column{did_you_mean(name, unknown)}")
    if rows.shape[1] != len(header):
        what = f"rows have {rows.shape[1]} values, header has {len(header)}"
        raise ParameterError(source, None, None, what)
    cols = [header.index(n) for n in need]
    t, poses = rows[:, cols[0]], rows[:, cols[1:]]
    check_table_samples(source, t, poses)
    return t, poses

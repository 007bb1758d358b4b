"""Parameter and command files (TOML), host side.

The format is defined by `shared/params/ddts_reference.toml` and `command_*.toml`; copies of
the reference facility and the sine command ship inside the package as the defaults.
Writes are atomic (temporary file, then rename).
"""

from __future__ import annotations

import io
import os
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
import tomli_w

from ._atomic import atomic_write_bytes
from .._commands import (
    COMMAND_TYPES,
    POSE_NAMES,
    AbstractCommand,
    ConstantVelocityCommand,
    ExternalLoad,
    SineCommand,
    StaticCommand,
    TableCommand,
    check_table_samples,
    command_type_name,
)
from .._errors import ParameterError
from .._params import Params, params_from_dict, params_to_dict

DEFAULT_PARAMS = "ddts_reference.toml"
DEFAULT_COMMAND = "command_sine.toml"

X0_KEYS = ("x_I0", "y_I0", "z_I0", "theta_0", "psi_0", "phi_0")
DELTA_KEYS = tuple(f"delta_{n}" for n in POSE_NAMES)
RATE_KEYS = ("delta_xdot_I", "delta_ydot_I", "delta_zdot_I",
             "delta_thetadot", "delta_psidot", "delta_phidot")  # fmt: skip
COMMAND_KEYS = ("type", "omega_c", "file", *X0_KEYS, *DELTA_KEYS, *RATE_KEYS)
REQUIRED = {
    "sine": ("omega_c", *X0_KEYS, *DELTA_KEYS),
    "constant_velocity": (*X0_KEYS, *RATE_KEYS),
    "static": X0_KEYS,
    "table": ("file",),
}
EXTERNAL_KEYS = ("F_ext", "M_ext", "omega_F")


def _data_path(name: str) -> Path:
    return Path(str(resources.files("ddts_jax").joinpath("data", name)))


def read_toml(path: str | os.PathLike) -> dict[str, Any]:
    """Parse a TOML file; a missing or malformed file raises `ParameterError`."""
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ParameterError(str(path), None, None, "file not found") from None
    except IsADirectoryError:
        raise ParameterError(str(path), None, None, "is a directory, not a file") from None
    except PermissionError:
        raise ParameterError(str(path), None, None, "permission denied") from None
    except tomllib.TOMLDecodeError as err:
        raise ParameterError(str(path), None, None, f"malformed TOML: {err}") from None
    except UnicodeDecodeError:
        raise ParameterError(str(path), None, None, "not a text (UTF-8) file") from None


def load_params(path: str | os.PathLike | None = None) -> Params:
    """Load a facility parameter file; `None` loads the embedded reference facility.

    Raises `ParameterError` naming the file, key and value for any bad input.
    """
    path = _data_path(DEFAULT_PARAMS) if path is None else Path(path)
    return params_from_dict(read_toml(path), str(path))


def save_params(params: Params, path: str | os.PathLike) -> None:
    """Write `params` as a parameter file (`load_params` of it gives identical values)."""
    header = (
        "# DDTS facility parameters written by ddts_jax (format: ddts_reference.toml).\n"
        "# SI units; electronics signals in volts.\n\n"
    )
    atomic_write_bytes(path, (header + tomli_w.dumps(params_to_dict(params))).encode())


def _number(source: str, key: str, raw: Any) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)):
        raise ParameterError(source, key, raw, "expected a number")
    if not np.isfinite(raw):
        raise ParameterError(source, key, raw, "must be finite")
    return float(raw)


def _vector3(source: str, key: str, raw: Any) -> list[float]:
    if not isinstance(raw, list) or len(raw) != 3:
        raise ParameterError(source, key, raw, "expected a list of 3 numbers")
    return [_number(source, key, x) for x in raw]


def command_from_dict(
    data: dict[str, Any], source: str = "<dict>", base_dir: str | os.PathLike = "."
) -> AbstractCommand:
    """Build a command from the `{command: ..., external: ...}` mapping of a command file."""
    for section in data:
        if section not in ("command", "external"):
            raise ParameterError(source, section, None, f"unknown section [{section}]")
    if "command" not in data or not isinstance(data["command"], dict):
        raise ParameterError(source, "command", None, "missing section [command]")
    cmd = data["command"]
    kind = cmd.get("type")
    if kind is None:
        raise ParameterError(source, "command.type", None, "missing key")
    if kind not in COMMAND_TYPES:
        choices = ", ".join(repr(k) for k in COMMAND_TYPES)
        raise ParameterError(source, "command.type", kind, f"unknown command type (one of {choices})")
    for key in cmd:
        if key not in COMMAND_KEYS:
            raise ParameterError(source, f"command.{key}", cmd[key], "unknown key")
    for key in REQUIRED[kind]:
        if key not in cmd:
            raise ParameterError(source, f"command.{key}", None, f"missing key (needed by type {kind!r})")
    num = {k: _number(source, f"command.{k}", cmd[k]) for k in cmd if k not in ("type", "file")}
    if "omega_c" in num and num["omega_c"] < 0:
        raise ParameterError(source, "command.omega_c", num["omega_c"], "frequency must not be negative")

    ext = data.get("external", {})
    if not isinstance(ext, dict):
        raise ParameterError(source, "external", ext, "expected a table")
    for key in ext:
        if key not in EXTERNAL_KEYS:
            raise ParameterError(source, f"external.{key}", ext[key], "unknown key")
    F_ext = _vector3(source, "external.F_ext", ext.get("F_ext", [0.0, 0.0, 0.0]))
    M_ext = _vector3(source, "external.M_ext", ext.get("M_ext", [0.0, 0.0, 0.0]))
    omega_F = _number(source, "external.omega_F", ext.get("omega_F", 0.0))
    if omega_F < 0:
        raise ParameterError(source, "external.omega_F", omega_F, "frequency must not be negative")
    f = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    external = ExternalLoad(F_ext=f(F_ext), M_ext=f(M_ext), omega_F=f(omega_F))

    if kind == "table":
        file = cmd["file"]
        if not isinstance(file, str):
            raise ParameterError(source, "command.file", file, "expected a file name")
        csv = Path(base_dir) / file
        t, poses = read_pose_table(csv)
        return TableCommand.from_samples(t, poses, external)
    x0 = f([num[k] for k in X0_KEYS])
    if kind == "sine":
        return SineCommand(
            x0=x0, delta=f([num[k] for k in DELTA_KEYS]), omega_c=f(num["omega_c"]),
            external=external,
        )
    if kind == "constant_velocity":
        return ConstantVelocityCommand(x0=x0, rate=f([num[k] for k in RATE_KEYS]), external=external)
    return StaticCommand(x0=x0, external=external)


def read_pose_table(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a tabulated pose history: CSV with a header t, x_I, y_I, z_I, theta, psi, phi."""
    source = str(path)
    try:
        with open(path, encoding="utf-8") as fh:
            header = [h.strip() for h in fh.readline().strip().split(",")]
            body = fh.read()
        if not body.strip():
            raise ParameterError(source, None, None, "the table has no data rows (needs at least 4)")
        rows = np.loadtxt(io.StringIO(body), delimiter=",", ndmin=2, dtype=np.float64)
    except FileNotFoundError:
        raise ParameterError(source, None, None, "file not found") from None
    except (ValueError, UnicodeDecodeError) as err:
        raise ParameterError(source, None, None, f"malformed CSV: {err}") from None
    need = ("t", *POSE_NAMES)
    for name in need:
        if name not in header:
            raise ParameterError(source, name, None, "missing column")
    if rows.shape[1] != len(header):
        raise ParameterError(source, None, None, f"rows have {rows.shape[1]} values, header has {len(header)}")
    cols = [header.index(n) for n in need]
    t, poses = rows[:, cols[0]], rows[:, cols[1:]]
    check_table_samples(source, t, poses)
    return t, poses


def load_command(path: str | os.PathLike | None = None) -> AbstractCommand:
    """Load a command file; `None` loads the embedded sine command.

    Kinds: `sine` (eq 15), `constant_velocity` (eq 16), `static`, `table` (CSV pose history
    named by the key `file`, relative to the command file).  Raises `ParameterError`.
    """
    path = _data_path(DEFAULT_COMMAND) if path is None else Path(path)
    return command_from_dict(read_toml(path), str(path), path.parent)


def command_to_dict(command: AbstractCommand, table_file: str | None = None) -> dict[str, Any]:
    """The command-file mapping of `command` (a `table` command needs `table_file`)."""
    kind = command_type_name(command)
    out: dict[str, Any] = {"type": kind}
    tolist = lambda a: np.asarray(a, dtype=np.float64).tolist()  # noqa: E731
    if kind == "table":
        if table_file is None:
            raise ValueError("saving a table command needs the name of its CSV file")
        out["file"] = table_file
    else:
        out.update(dict(zip(X0_KEYS, tolist(command.x0))))
        if kind == "sine":
            out["omega_c"] = float(command.omega_c)
            out.update(dict(zip(DELTA_KEYS, tolist(command.delta))))
        elif kind == "constant_velocity":
            out.update(dict(zip(RATE_KEYS, tolist(command.rate))))
    ext = command.external
    return {
        "command": out,
        "external": {"F_ext": tolist(ext.F_ext), "M_ext": tolist(ext.M_ext),
                     "omega_F": float(ext.omega_F)},  # fmt: skip
    }


def save_command(command: AbstractCommand, path: str | os.PathLike) -> None:
    """Write a command file.  A `table` command also writes its samples as `<name>.csv`."""
    path = Path(path)
    table_file = None
    if isinstance(command, TableCommand):
        table_file = path.with_suffix(".csv").name
        t = np.asarray(command.knots)
        poses = np.stack([np.asarray(command.pose(ti)) for ti in t])
        lines = ["t," + ",".join(POSE_NAMES)]
        lines += [",".join(repr(float(x)) for x in (ti, *row)) for ti, row in zip(t, poses)]
        atomic_write_bytes(path.with_suffix(".csv"), ("\n".join(lines) + "\n").encode())
    text = "# DDTS command written by ddts_jax (format: command_sine.toml).\n\n"
    text += tomli_w.dumps(command_to_dict(command, table_file))
    atomic_write_bytes(path, text.encode())



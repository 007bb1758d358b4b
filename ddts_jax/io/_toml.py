"""Parameter and command files (TOML), host side.

The format is defined by `shared/params/ddts_reference.toml` and `command_*.toml`; copies of
the reference facility and the sine command ship inside the package as the defaults.
Writes are atomic (temporary file, then rename).
"""

from __future__ import annotations

import os
from importlib import resources
from pathlib import Path
from typing import Any

import jax.numpy as jnp
import numpy as np
import tomli_w

from ..model._commands import (
    AbstractCommand,
    ConstantVelocityCommand,
    ExternalLoad,
    SineCommand,
    StaticCommand,
    TableCommand,
    command_type_name,
)
from ..model._params import Params, params_from_dict, params_to_dict, require_float64
from ..model._schema import (
    DELTA_KEYS,
    POSE_NAMES,
    RATE_KEYS,
    X0_KEYS,
    check_command_dict,
)
from ..model._schema import read_pose_table as read_pose_table
from ..model._schema import read_toml as read_toml
from ._atomic import atomic_write_bytes

DEFAULT_PARAMS = "ddts_reference.toml"
DEFAULT_COMMAND = "command_sine.toml"


def _data_path(name: str) -> Path:
    return Path(str(resources.files("ddts_jax").joinpath("data", name)))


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


def command_from_dict(
    data: dict[str, Any], source: str = "<dict>", base_dir: str | os.PathLike = "."
) -> AbstractCommand:
    """Build a command from the `{command: ..., external: ...}` mapping of a command file
    (checked by `_schema.check_command_dict`; raises `ParameterError`)."""
    require_float64()
    c = check_command_dict(data, source, base_dir)
    f = lambda x: jnp.asarray(x, dtype=jnp.float64)  # noqa: E731
    external = ExternalLoad(F_ext=f(c.F_ext), M_ext=f(c.M_ext), omega_F=f(c.omega_F))
    num = c.numbers
    if c.signal is not None:
        from ..model._signals import signal_from_values

        return signal_from_values(c.kind, f([num[k] for k in X0_KEYS]), c.signal, external)
    if c.kind == "table":
        return TableCommand.from_samples(*c.table, external)
    x0 = f([num[k] for k in X0_KEYS])
    if c.kind == "sine":
        return SineCommand(
            x0=x0, delta=f([num[k] for k in DELTA_KEYS]), omega_c=f(num["omega_c"]),
            external=external,
        )  # fmt: skip
    if c.kind == "constant_velocity":
        rate = f([num[k] for k in RATE_KEYS])
        return ConstantVelocityCommand(x0=x0, rate=rate, external=external)
    return StaticCommand(x0=x0, external=external)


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
    elif kind in ("chirp", "multisine", "random"):
        from ..model._signals import signal_to_values

        out.update(dict(zip(X0_KEYS, tolist(command.x0))))
        out.update(signal_to_values(command))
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



"""`ddts params`: list every key of the parameter and command files (unit, value, meaning),
and write the embedded reference files to edit.  Needs no JAX (except to report the lines
and crest factor of a multisine or random command file)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ._common import EXIT_OK, BadInput, Subcommand, bytes_writer, check_output_path, write_outputs

_EPILOG = """\
examples:
  ddts params                         every facility key: value in the reference facility,
                                      unit, meaning
  ddts params beta_e servo            only keys containing 'beta_e' or 'servo'
  ddts params --params my.toml        the values of my.toml (checked first)
  ddts params --command-keys          the keys of a command file (values of the embedded
                                      sine command, or of --command FILE)
  ddts params --write my.toml         write the reference facility, with its comments, to edit
  ddts params --write cmd.toml --command-keys
                                      write the embedded sine command instead

exit status: 0 success, 2 bad input (unknown file, bad file, existing --write target)
"""


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("filter", nargs="*", metavar="TEXT",
                   help="show only keys containing any TEXT (default: all keys)")
    p.add_argument("--params", metavar="FILE", type=Path, default=None,
                   help="show the values of this facility file (default: the embedded "
                        "reference facility)")
    p.add_argument("--command", metavar="FILE", type=Path, default=None,
                   help="with --command-keys: show the values of this command file "
                        "(default: the embedded sine command)")
    p.add_argument("--command-keys", action="store_true",
                   help="list the keys of a command file instead of a facility file")
    p.add_argument("--write", metavar="FILE.toml", type=Path, default=None,
                   help="write the embedded reference facility (or, with --command-keys, the "
                        "embedded sine command) with its comments to FILE.toml; refuses to "
                        "overwrite unless --force (default: no file written)")
    p.add_argument("--force", action="store_true",
                   help="let --write overwrite an existing file")


def _format(value) -> str:
    if isinstance(value, (bool, str)):
        return repr(value).lower() if isinstance(value, bool) else f'"{value}"'
    try:
        import numpy as np

        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return str(value)
    if arr.ndim == 0:
        return f"{float(arr):.6g}"
    return f"[{arr.size} values, {arr.min():.4g} .. {arr.max():.4g}]"


def _rows(args: argparse.Namespace):
    from importlib import resources

    from ..model import (
        COMMAND_KEYS,
        EXTERNAL_KEYS,
        MODEL_KEYS,
        NUMERIC_KEYS,
        OPTIONAL_KEYS,
        Key,
        check_command_file,
        check_params_file,
        read_toml,
    )

    data = Path(str(resources.files("ddts_jax").joinpath("data")))
    if args.command_keys:
        path = args.command or data / "command_sine.toml"
        checked = check_command_file(path)
        raw = read_toml(path)
        values = {**raw.get("command", {}),
                  **{f"external.{k}": v for k, v in raw.get("external", {}).items()}}
        values.setdefault("external.F_ext", checked.F_ext)
        values.setdefault("external.M_ext", checked.M_ext)
        values.setdefault("external.omega_F", checked.omega_F)
        rows = [(f"command.{k}", values.get(k), spec) for k, spec in COMMAND_KEYS.items()]
        rows += [(f"external.{k}", values.get(f"external.{k}"), spec)
                 for k, spec in EXTERNAL_KEYS.items()]  # fmt: skip
        if checked.kind in ("multisine", "random"):  # its lines, RMS and crest factor
            from ..io import load_command

            rows.append(("# signal", load_command(path).describe(), Key("", "")))
        return path, rows
    path = args.params or data / "ddts_reference.toml"
    values = check_params_file(path)
    rows = [(f"model.{k}", values["model"][k], spec) for k, spec in MODEL_KEYS.items()]
    for section, keys in NUMERIC_KEYS.items():
        opt = OPTIONAL_KEYS.get(section, {})
        for k, spec in {**keys, **opt}.items():
            rows.append((f"{section}.{k}", values[section].get(k), spec))
    return path, rows


def _suggest(filters, keys) -> str:
    """` (did you mean 'beta_e'?)` for the key name (or section) closest to one of
    `filters`, or `""`."""
    from ..model import did_you_mean

    names = sorted({part for key in keys for part in key.split(".")} | set(keys))
    for text in filters:
        hint = did_you_mean(text, names)
        if hint:
            return hint
    return ""


def _run(args: argparse.Namespace) -> int:
    from importlib import resources

    if args.write is not None:
        check_output_path(args.write, "output file", (".toml",))
        if args.write.exists() and not args.force:
            raise BadInput(f"output file {args.write}: exists (use --force to overwrite)")
        name = "command_sine.toml" if args.command_keys else "ddts_reference.toml"
        text = resources.files("ddts_jax").joinpath("data", name).read_bytes()
        write_outputs([(args.write, bytes_writer(text))])
        return EXIT_OK

    path, rows = _rows(args)
    rows_all = rows
    if args.filter:
        rows = [r for r in rows if any(f in r[0] for f in args.filter)]
        if not rows:
            raise BadInput(f"no key contains {' or '.join(map(repr, args.filter))}"
                           + _suggest(args.filter, [r[0] for r in rows_all]))
    print(f"# {path}")
    width = max(len(r[0]) for r in rows)
    print(f"{'key':<{width}}  {'value':>22}  {'unit':<10}  meaning")
    for key, value, spec in rows:
        if key == "# signal":
            print(f"# {value}")
            continue
        shown = "(not given)" if value is None else _format(value)
        print(f"{key:<{width}}  {shown:>22}  {spec.unit:<10}  {spec.meaning}")
    return EXIT_OK


SUBCOMMAND = Subcommand(
    name="params",
    help="list the parameter and command keys (unit, value, meaning); write a file to edit",
    description="The keys of the facility parameter file (or, with --command-keys, of a command\n"
    "file), each with its value, SI unit and meaning; --write copies the embedded reference\n"
    "file, comments included, to a file to edit.",
    epilog=_EPILOG,
    add_arguments=_add_arguments,
    run=_run,
)

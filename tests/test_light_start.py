"""A light start and a side-effect-free import: `ddts --help`, every verb's `--help`,
`ddts params` and argument/file errors answer without importing JAX; `import ddts_jax`
imports nothing heavy and changes no global JAX setting; the library never imports the
CLI; `ddts params` lists and writes the files; misspelt keys get a suggestion."""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

import ddts_jax
from ddts_jax.cli import VERBS, main

PACKAGE = Path(ddts_jax.__file__).resolve().parent
EMBEDDED = PACKAGE / "data" / "ddts_reference.toml"


def _python(code: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=300, env=env)  # fmt: skip


def _no_jax_after(argv: list[str], rc: int) -> str:
    """Run `main(argv)` in a fresh interpreter; assert the exit status and that JAX (and
    numpy-heavy parts of the library) were never imported; return stderr."""
    code = (
        "import sys\n"
        "from ddts_jax.cli import main\n"
        f"rc = main({argv!r})\n"
        "heavy = sorted(m for m in sys.modules if m.split('.')[0] in "
        "('jax', 'jaxlib', 'diffrax', 'equinox', 'matplotlib', 'pyarrow', 'scipy'))\n"
        "print('RC', rc, 'HEAVY', heavy)\n"
    )
    p = _python(code)
    assert p.returncode == 0, p.stderr
    line = p.stdout.strip().splitlines()[-1]
    assert line == f"RC {rc} HEAVY []", (argv, line[:300])
    return p.stderr


@pytest.mark.parametrize("verb", [None, *VERBS])
def test_help_needs_no_jax(verb):
    _no_jax_after(["--help"] if verb is None else [verb, "--help"], 0)


def test_file_and_argument_errors_need_no_jax(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(EMBEDDED.read_text().replace("beta_e = 7.0e8", "beta_ee = 7.0e8"))
    err = _no_jax_after(["simulate", "--params", str(bad)], 2)
    assert "hydraulics.beta_ee" in err and "did you mean 'beta_e'?" in err, err
    _no_jax_after(["simulate", "--t1", "-1"], 2)
    _no_jax_after(["simulate", "--out", str(tmp_path / "a.txt")], 2)
    _no_jax_after(["modes", "--command", str(tmp_path / "missing.toml")], 2)
    _no_jax_after(["params", "--params", str(bad)], 2)
    sweep = ["sweep", "--t1", "1", "--vary", "hydraulics.beta_e=grid:7e8", "--out",
             str(tmp_path / "s.parquet")]
    for accuracy in (["--accuracy", "0"], ["--accuracy", "1e-9"],
                     ["--accuracy", "1e-6", "--shared-step"]):
        _no_jax_after(sweep + accuracy, 2)


def test_import_is_light_and_changes_no_setting():
    p = _python(
        "import sys\n"
        "import ddts_jax\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in ('jax', 'diffrax')))\n"
        "simulate = ddts_jax.simulate\n"  # the core: jax and diffrax, nothing else heavy
        "import jax\n"
        "print(jax.config.jax_enable_x64)\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in "
        "('matplotlib', 'pyarrow', 'h5py', 'optax', 'ddts_jax.sweep')"
        " or m.startswith(('ddts_jax.sweep', 'ddts_jax.identify', 'ddts_jax.analysis'))))\n"
        "try:\n"
        "    ddts_jax.load_params()\n"
        "except RuntimeError as err:\n"
        "    print('ERR', err)\n"
    )
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert lines[0] == "[]"  # import ddts_jax imports no JAX
    assert lines[1] == "False"  # ... and does not turn on x64 for the caller
    assert lines[2] == "[]", lines[2]  # the core loads no sweep/identify/analysis/plots/files
    assert lines[3].startswith("ERR ddts_jax needs float64") and "jax_enable_x64" in lines[3]


def test_no_library_module_imports_the_cli():
    offenders = []
    for path in PACKAGE.rglob("*.py"):
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] == "cli" or rel.name == "__main__.py":
            continue
        depth = len(rel.parts) - 1  # package depth of the module
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:  # resolve the relative import against ddts_jax
                    base = list(rel.parts[:-1])[: max(depth - (node.level - 1), 0)]
                    names = [".".join(["ddts_jax", *base, node.module or ""]).rstrip(".")]
                    names += [f"{names[0]}.{a.name}" for a in node.names]
                else:
                    names = [node.module or ""]
            if any(n == "ddts_jax.cli" or n.startswith("ddts_jax.cli.") for n in names):
                offenders.append(f"{rel}:{node.lineno}")
    assert not offenders, offenders


# --- ddts params -------------------------------------------------------------------------


def test_params_lists_every_key_with_unit_and_value(capsys):
    assert main(["params"]) == 0
    out = capsys.readouterr().out
    for key in ddts_jax.numeric_keys():
        assert key in out, key
    line = next(x for x in out.splitlines() if x.startswith("hydraulics.beta_e "))
    assert "7e+08" in line and " Pa " in line and "bulk modulus" in line
    assert "hydraulics.p_s" in out and "(not given)" in out  # the optional supply pressure


def test_params_filter_and_command_keys(capsys):
    assert main(["params", "K_g", "omega_v"]) == 0
    lines = capsys.readouterr().out.splitlines()[2:]
    assert [x.split()[0] for x in lines] == ["servo.K_g", "servo.omega_v"]
    assert main(["params", "--command-keys", "omega"]) == 0
    out = capsys.readouterr().out
    assert "command.omega_c" in out and "3.14159" in out and "rad/s" in out
    assert main(["params", "no_such_key"]) == 2
    assert "no key contains 'no_such_key'" in capsys.readouterr().err


def test_params_write_copies_the_reference_with_comments(tmp_path, capsys):
    out = tmp_path / "mine.toml"
    assert main(["params", "--write", str(out)]) == 0
    assert out.read_text() == EMBEDDED.read_text()  # comments and layout kept
    assert tomllib.loads(out.read_text())["hydraulics"]["beta_e"] == 7.0e8
    assert main(["params", "--write", str(out), "--command-keys"]) == 2  # no silent overwrite
    assert "exists (use --force" in capsys.readouterr().err
    assert main(["params", "--write", str(out), "--command-keys", "--force"]) == 0
    assert "[command]" in out.read_text()
    assert ddts_jax.load_command(out).omega_c == pytest.approx(3.14159265358979)


# --- suggestions and argument names ------------------------------------------------------


def test_unknown_keys_get_a_suggestion(tmp_path):
    bad = tmp_path / "cmd.toml"
    bad.write_text('[command]\ntype = "sine"\nomega = 1.0\n')
    with pytest.raises(ddts_jax.ParameterError, match=r"command.omega .*did you mean 'omega_c'"):
        ddts_jax.load_command(bad)
    bad.write_text('[command]\ntype = "sin"\n')
    with pytest.raises(ddts_jax.ParameterError, match=r"did you mean 'sine'"):
        ddts_jax.load_command(bad)
    with pytest.raises(KeyError, match=r"did you mean 'hydraulics.beta_e'"):
        ddts_jax.set_value(ddts_jax.load_params(), "hydraulic.beta_e", 1.0)


def test_library_errors_name_arguments_and_the_cli_names_flags():
    err = ddts_jax.InputError(argument="max_steps", value=0, what="must be a positive integer")
    assert str(err) == "max_steps = 0: must be a positive integer"
    assert err.cli_message() == "--max-steps 0: must be a positive integer"
    assert ddts_jax.InputError("plain").cli_message() == "plain"


def test_every_option_says_what_it_does_and_its_default():
    import argparse

    from ddts_jax.cli import build_parser

    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, verb in sub.choices.items():
        for action in verb._actions:
            if not action.option_strings or action.dest == "help":
                continue
            text = action.help or ""
            flag = isinstance(action, argparse._StoreTrueAction)
            if not text or not (flag or action.required or "default" in text):
                missing.append(f"{name} {action.option_strings[0]}")
    assert not missing, missing


def test_identification_errors_name_python_arguments(params):
    from ddts_jax.cli import FLAGS
    from ddts_jax.identify import identify

    with pytest.raises(ddts_jax.InputError) as info:
        identify([], params, ["hydraulics.beta_e"], optimizer="bfgs")
    assert str(info.value).startswith("optimizer = 'bfgs': use one of")
    assert info.value.cli_message(FLAGS).startswith("--optimizer bfgs: use one of")
    with pytest.raises(ddts_jax.InputError) as info:
        identify([], params, ["hydraulics.beta_e"], max_iter=0)
    assert info.value.cli_message(FLAGS) == "--max-iter 0: must be at least 1"
    from ddts_jax.identify import build_problem

    with pytest.raises(ddts_jax.InputError) as info:
        build_problem([], params, ["hydraulics.betae"])
    assert info.value.argument == "keys"
    assert info.value.cli_message(FLAGS).startswith("--fit hydraulics.betae: unknown parameter")
    assert "did you mean 'hydraulics.beta_e'" in str(info.value)


def test_cli_stderr_has_no_xla_log_noise(tmp_path):
    """A warm `ddts simulate` (entries loaded from the compilation cache) prints only its
    own lines on stderr: XLA's C++ log about cached entries is quieted."""
    env = {k: v for k, v in os.environ.items() if k != "TF_CPP_MIN_LOG_LEVEL"}
    env["DDTS_CACHE_DIR"] = str(tmp_path / "cache")
    argv = [sys.executable, "-m", "ddts_jax", "simulate", "--t1", "0.05", "--rate", "100"]
    for _ in range(2):  # cold (writes the cache), then warm (loads it)
        p = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=600)
        assert p.returncode == 0, p.stderr
    lines = p.stderr.strip().splitlines()
    assert lines and all(line.startswith("ddts: ") for line in lines), p.stderr[:500]

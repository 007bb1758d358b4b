"""Parameter and command files: exact round trips and one clear error per kind of bad input.

Bad files are written under tmp_path by editing the text of the shipped
ddts_jax/data/ddts_reference.toml and command_sine.toml.
"""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import jax
import numpy as np
import pytest

import ddts_jax
from ddts_jax import ParameterError
from ddts_jax.model._params import ModelOptions

DATA = Path(__file__).resolve().parent / "data"
PKG_DATA = Path(str(resources.files("ddts_jax").joinpath("data")))
REF_TEXT = (PKG_DATA / "ddts_reference.toml").read_text()
SINE_TEXT = (PKG_DATA / "command_sine.toml").read_text()
FRICTION_BLOCK = REF_TEXT[REF_TEXT.index("[friction]") : REF_TEXT.index("[servo]")]
R_A_BLOCK = REF_TEXT[REF_TEXT.index("r_a = [[") : REF_TEXT.index("-1.3523]]") + len("-1.3523]]")]


def _assert_same(a, b):
    """Same tree structure (incl. static fields) and every leaf bitwise equal."""
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    assert ta == tb
    assert type(a) is type(b)
    for x, y in zip(la, lb, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype == np.float64
        assert x.shape == y.shape
        assert x.tobytes() == y.tobytes()


def _edit(text: str, old: str, new: str) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


# ---------------------------------------------------------------- round trips
@pytest.mark.parametrize("source", [None, DATA / "ddts_branches_off.toml"])
def test_params_round_trip(tmp_path, source):
    p = ddts_jax.load_params(source)
    path = tmp_path / "p.toml"
    ddts_jax.save_params(p, path)
    q = ddts_jax.load_params(path)
    _assert_same(p, q)
    # and a second generation writes the same text
    ddts_jax.save_params(q, tmp_path / "q.toml")
    assert (tmp_path / "q.toml").read_text() == path.read_text()


def test_params_round_trip_awkward_values_and_options(tmp_path, params):
    """Values that are not short decimals, and the other model switches."""
    rng = np.random.default_rng(7)
    p = params
    for key in ddts_jax.numeric_keys():
        v = np.asarray(ddts_jax.get_value(p, key))
        p = ddts_jax.set_value(p, key, v * (1 + 1e-9 * rng.uniform(0.1, 1.0, v.shape)))
    p = ddts_jax.set_value(p, "servo.K_r", 1.0 / 3.0)
    p = ddts_jax.set_value(p, "hydraulics.C_p", 1.234567890123e-300)
    p = dataclasses.replace(
        p, model=ModelOptions(bending=False, velocity_terms="seed", hp_form="seed_literal")
    )
    ddts_jax.validate_params(p)
    ddts_jax.save_params(p, tmp_path / "p.toml")
    q = ddts_jax.load_params(tmp_path / "p.toml")
    _assert_same(p, q)
    assert q.model.bending is False and q.model.hp_form == "seed_literal"


def _commands():
    f = lambda x: jax.numpy.asarray(x, dtype=np.float64)  # noqa: E731
    ext = ddts_jax.ExternalLoad(
        F_ext=f([100.0, -2.5, 1 / 3]), M_ext=f([0.0, 7.0, -1e-7]), omega_F=f(6.1)
    )
    return {
        "sine": ddts_jax.load_command(),
        "constant_velocity": ddts_jax.load_command(DATA / "command_constant_velocity.toml"),
        "static": ddts_jax.StaticCommand(
            x0=f([-2.7, 0.01, 0.1 / 3, 0.0, 1e-3, -0.02]), external=ext
        ),
        "sine_external": dataclasses.replace(ddts_jax.load_command(), external=ext),
    }


@pytest.mark.parametrize("kind", ["sine", "constant_velocity", "static", "sine_external"])
def test_command_round_trip(tmp_path, kind):
    c = _commands()[kind]
    ddts_jax.save_command(c, tmp_path / "c.toml")
    _assert_same(c, ddts_jax.load_command(tmp_path / "c.toml"))


def _table_samples(n=25):
    t = np.linspace(0.0, 1.2, n) ** 1.1  # uneven spacing, not short decimals
    w = 2 * np.pi * 0.9
    cols = [-2.69 + 0.03 * np.sin(w * t), 0.01 * np.cos(w * t), 0.02 * t**2,
            0.01 * np.sin(2 * w * t), -0.015 * t, 0.02 * np.sin(w * t + 0.4)]  # fmt: skip
    poses = np.stack(cols, axis=1)
    return t, poses


def test_table_command_round_trip_via_csv(tmp_path):
    t, poses = _table_samples()
    c = ddts_jax.TableCommand.from_samples(t, poses)
    ddts_jax.save_command(c, tmp_path / "tab.toml")
    assert (tmp_path / "tab.csv").exists()
    d = ddts_jax.load_command(tmp_path / "tab.toml")
    assert isinstance(d, ddts_jax.TableCommand)
    np.testing.assert_array_equal(np.asarray(d.knots), t)
    # the spline reproduces the samples; the written CSV holds them
    np.testing.assert_allclose(np.asarray(jax.vmap(d.pose)(d.knots)), poses, rtol=0, atol=1e-14)
    _assert_same(c, d)


def test_table_command_csv_read(tmp_path):
    """A hand-written CSV (columns in another order, extra column) is read by name."""
    t, poses = _table_samples(8)
    cols = ["phi", "t", "extra", "x_I", "y_I", "z_I", "theta", "psi"]
    data = {
        "t": t,
        "extra": np.zeros_like(t),
        **dict(zip(ddts_jax.POSE_NAMES, poses.T, strict=True)),
    }
    lines = [",".join(cols)] + [
        ",".join(repr(float(data[c][i])) for c in cols) for i in range(len(t))
    ]
    (tmp_path / "h.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "h.toml").write_text('[command]\ntype = "table"\nfile = "h.csv"\n')
    d = ddts_jax.load_command(tmp_path / "h.toml")
    _assert_same(d, ddts_jax.TableCommand.from_samples(t, poses))


# ---------------------------------------------------------------- bad parameter files
BAD_PARAMS = {
    # id: (old text, new text, key in the message, value text in the message or None)
    "unknown_section": ("[servo]", "[bogus]\nx = 1.0\n\n[servo]", "bogus", None),
    "unknown_key": ("g    = 9.80665", "m_X = 12.5\ng    = 9.80665", "table.m_X", "12.5"),
    "missing_key": ("I_yy = 7200.0", "", "table.I_yy", None),
    "missing_section": (FRICTION_BLOCK, "", "friction", None),
    "string_for_number": ("m_T  = 9000.0", 'm_T  = "9000"', "table.m_T", "'9000'"),
    "bool_for_number": ("m_T  = 9000.0", "m_T  = true", "table.m_T", "True"),
    "array_for_number": ("beta_e = 7.0e8", "beta_e = [7.0e8]", "hydraulics.beta_e", "700000000.0"),
    "r_a_five_rows": ("       [0.25,  0.3623, -1.3523]]", "]", "geometry.r_a", "got shape (5, 3)"),
    "r_a_ragged": ("[0.25,  0.9899, -0.9899],", "[0.25,  0.9899],", "geometry.r_a", "0.9899"),
    "r_a_scalar": (R_A_BLOCK, "r_a = 1.0", "geometry.r_a", "1.0"),
    "r_a_transposed": (
        R_A_BLOCK,
        "r_a = [[0.25, 0.25, 0.25, 0.25, 0.25, 0.25], [1.0, 1.0, 1.0, 1.0, 1.0, 1.0], "
        "[0.0, 0.0, 0.0, 0.0, 0.0, 0.0]]",
        "geometry.r_a",
        "0.25",
    ),  # fmt: skip
    "r_a_string_entry": (
        "[0.25, -1.3523, -0.3623]",
        '[0.25, "x", -0.3623]',
        "geometry.r_a[4][1]",
        "'x'",
    ),
    "r_a_bool_entry": (
        "[[0.25,  0.9899, -0.9899]",
        "[[0.25,  true, -0.9899]",
        "geometry.r_a",
        "True",
    ),
    "y_f_short": ("y_f = [2.3182, 2.3182, ", "y_f = [2.3182, ", "geometry.y_f", "2.3182"),
    "nan": ("beta_e = 7.0e8", "beta_e = nan", "hydraulics.beta_e", "nan"),
    "inf": ("m_T  = 9000.0", "m_T  = inf", "table.m_T", "inf"),
    "minus_inf": ("K_g   = 0.0495", "K_g   = -inf", "servo.K_g", "-inf"),
    "inf_in_array": ("z_f = [-0.6212,", "z_f = [-inf,", "geometry.z_f", "inf"),
    "negative_mass": ("m_T  = 9000.0", "m_T  = -9000.0", "table.m_T", "-9000.0"),
    "negative_rod_mass": ("m_p   = 115.0", "m_p   = -115.0", "actuator.m_p", "-115.0"),
    "zero_bulk_modulus": ("beta_e = 7.0e8", "beta_e = 0.0", "hydraulics.beta_e", "0.0"),
    "negative_K_c": ("K_c   = 2.0e-10", "K_c   = -2.0e-10", "hydraulics.K_c", "-2e-10"),
    "inertia_not_pd": ("I_xy = 40.0", "I_xy = 9000.0", "table.I_xx ... I_yz", "9000.0"),
    "inertia_negative": ("I_zz = 7000.0", "I_zz = -7000.0", "table.I_", None),
    "A2_above_A1": ("A_2   = 0.01414", "A_2   = 0.03", "hydraulics.A_2", "0.03"),
    "A2_equal_A1": ("A_2   = 0.01414", "A_2   = 0.02545", "hydraulics.A_2", "0.02545"),
    "l_c_full_stroke": ("l_c   = 1.9", "l_c   = 3.4", "actuator.l_c", "3.4"),
    "l_c_beyond_stroke": ("l_c   = 1.9", "l_c   = 3.6", "actuator.l_c", "3.6"),
    "l_c_at_l_0": ("l_c   = 1.9", "l_c   = 2.2", "actuator.l_c", "2.2"),
    "rod_too_short": ("l_r   = 1.7", "l_r   = 1.4", "actuator.l_r", "1.4"),
    "velocity_terms_bogus": (
        'velocity_terms = "seed"',
        'velocity_terms = "some"',
        "model.velocity_terms",
        "'some'",
    ),
    "bending_int": ("bending = true", "bending = 1", "model.bending", "1"),
    "hp_form_bogus": (
        'hp_form = "consistent"',
        'hp_form = "literal"',
        "model.hp_form",
        "'literal'",
    ),
}


@pytest.mark.parametrize("case", list(BAD_PARAMS))
def test_bad_parameter_file(tmp_path, case):
    old, new, key, value = BAD_PARAMS[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(_edit(REF_TEXT, old, new))
    with pytest.raises(ParameterError) as info:
        ddts_jax.load_params(path)
    msg = str(info.value)
    assert str(path) in msg
    assert key in msg
    assert info.value.key is not None and info.value.key.startswith(key)
    rest = msg[len(str(path)) :]
    if value is not None:
        assert value in rest, msg
    assert "\n" not in msg  # one line


def test_velocity_terms_full_loads(tmp_path):
    """"full" (model-notes 4.7) is implemented; a bogus value is rejected (velocity_terms_bogus)."""
    path = tmp_path / "full.toml"
    path.write_text(_edit(REF_TEXT, 'velocity_terms = "seed"', 'velocity_terms = "full"'))
    assert ddts_jax.load_params(path).model.velocity_terms == "full"
    path.write_text(_edit(REF_TEXT, 'velocity_terms = "seed"', 'velocity_terms = "exact"'))
    with pytest.raises(ParameterError, match="must be one of") as info:
        ddts_jax.load_params(path)
    assert "model.velocity_terms" in str(info.value) and "'exact'" in str(info.value)


def test_malformed_toml(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(_edit(REF_TEXT, "[hydraulics]", "[hydraulics"))
    with pytest.raises(ParameterError, match="malformed TOML") as info:
        ddts_jax.load_params(path)
    assert str(path) in str(info.value)
    path.write_text(_edit(REF_TEXT, "m_T  = 9000.0", "m_T  = = 9000.0"))
    with pytest.raises(ParameterError, match="malformed TOML"):
        ddts_jax.load_params(path)
    path.write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(ParameterError):
        ddts_jax.load_params(path)


def test_missing_and_directory(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ParameterError, match="not found") as info:
        ddts_jax.load_params(path)
    assert str(path) in str(info.value)
    with pytest.raises(ParameterError, match="not found"):
        ddts_jax.load_command(path)
    with pytest.raises(ParameterError):
        ddts_jax.load_params(tmp_path)


# ---------------------------------------------------------------- bad command files
BAD_COMMANDS = {
    "unknown_type": ('type    = "sine"', 'type    = "square"', "command.type", "'square'"),
    "missing_type": ('type    = "sine"', "", "command.type", None),
    "missing_key": ("omega_c = 3.14159265358979", "", "command.omega_c", None),
    "missing_x0": ("x_I0    = -2.69", "", "command.x_I0", None),
    "negative_omega_c": ("omega_c = 3.14159265358979", "omega_c = -3.0", "command.omega_c", "-3.0"),
    "string_omega_c": (
        "omega_c = 3.14159265358979",
        'omega_c = "fast"',
        "command.omega_c",
        "'fast'",
    ),
    "nan_delta": ("delta_x_I   = 0.05", "delta_x_I   = nan", "command.delta_x_I", "nan"),
    "unknown_key": (
        "delta_z_I   = 0.0",
        "delta_z_I   = 0.0\nwobble = 1.0",
        "command.wobble",
        "1.0",
    ),
    "unknown_section": ("[external]", "[extra]\na = 1\n[external]", "extra", None),
    "F_ext_two": (
        "F_ext   = [0.0, 0.0, 0.0]",
        "F_ext   = [0.0, 0.0]",
        "external.F_ext",
        "[0.0, 0.0]",
    ),
    "negative_omega_F": ("omega_F = 0.0 ", "omega_F = -1.0 ", "external.omega_F", "-1.0"),
}


@pytest.mark.parametrize("case", list(BAD_COMMANDS))
def test_bad_command_file(tmp_path, case):
    old, new, key, value = BAD_COMMANDS[case]
    path = tmp_path / f"{case}.toml"
    path.write_text(_edit(SINE_TEXT, old, new))
    with pytest.raises(ParameterError) as info:
        ddts_jax.load_command(path)
    msg = str(info.value)
    assert str(path) in msg and key in msg, msg
    if value is not None:
        assert value in msg, msg


def _write_table(tmp_path, rows, header="t,x_I,y_I,z_I,theta,psi,phi"):
    csv = tmp_path / "tab.csv"
    csv.write_text(header + "\n" + "\n".join(",".join(str(x) for x in r) for r in rows) + "\n")
    (tmp_path / "tab.toml").write_text('[command]\ntype = "table"\nfile = "tab.csv"\n')
    return csv


def _rows(times):
    return [[t, -2.69 + 0.01 * t, 0.0, 0.0, 0.0, 0.0, 0.0] for t in times]


@pytest.mark.parametrize(
    "case, rows, header, key, value",
    [
        ("too_few_rows", _rows([0.0, 0.1, 0.2]), None, "t", "3"),
        ("time_repeated", _rows([0.0, 0.1, 0.1, 0.2, 0.3]), None, "t (line 4)", "0.1"),
        ("time_decreasing", _rows([0.0, 0.1, 0.2, 0.15, 0.3]), None, "t (line 5)", "0.15"),
        (
            "missing_column",
            [r[:-1] for r in _rows([0, 0.1, 0.2, 0.3])],
            "t,x_I,y_I,z_I,theta,psi",
            "phi",
            None,
        ),  # fmt: skip
        ("nan_pose", [r[:6] + ["nan"] for r in _rows([0, 0.1, 0.2, 0.3])], None, "pose", None),
        ("text_cell", [r[:6] + ["x"] for r in _rows([0, 0.1, 0.2, 0.3])], None, None, None),
        ("short_row", _rows([0, 0.1, 0.2, 0.3])[:3] + [[0.3, 1.0]], None, None, None),
    ],
)
def test_bad_table_command(tmp_path, case, rows, header, key, value):
    csv = _write_table(tmp_path, rows, header or "t,x_I,y_I,z_I,theta,psi,phi")
    with pytest.raises(ParameterError) as info:
        ddts_jax.load_command(tmp_path / "tab.toml")
    msg = str(info.value)
    assert str(csv) in msg, msg
    if key is not None:
        assert info.value.key == key and key in msg, msg
    if value is not None:
        assert f"= {value}" in msg, msg


def test_table_command_missing_csv(tmp_path):
    (tmp_path / "tab.toml").write_text('[command]\ntype = "table"\nfile = "gone.csv"\n')
    with pytest.raises(ParameterError, match="not found") as info:
        ddts_jax.load_command(tmp_path / "tab.toml")
    assert "gone.csv" in str(info.value)


def test_integer_values_accepted(tmp_path):
    """TOML integers are numbers too (9000 and 9000.0 load the same float64)."""
    path = tmp_path / "int.toml"
    path.write_text(_edit(REF_TEXT, "m_T  = 9000.0", "m_T  = 9000"))
    p = ddts_jax.load_params(path)
    _assert_same(p, ddts_jax.load_params())


def test_empty_table_csv(tmp_path):
    csv = _write_table(tmp_path, [])
    with pytest.raises(ParameterError, match="no data rows") as info:
        ddts_jax.load_command(tmp_path / "tab.toml")
    assert str(csv) in str(info.value)

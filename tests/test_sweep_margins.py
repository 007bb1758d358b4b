"""Loop-margin sweep metrics (`SweepSpec(margins=True)`, `ddts sweep --margins`; issue 23
item 3): the columns against `loop_margins` on each sample's own facility, their physics in
K_g, NaN for samples not simulated, resume, and the command line."""

import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

import ddts_jax as ddts
from ddts_jax.analysis._margins import loop_margins
from ddts_jax.cli import main
from ddts_jax.sweep import SweepError, SweepSpec, run_sweep, summary
from ddts_jax.sweep._margin_metrics import MARGIN_METRICS

pytest.importorskip("control")

# the same compile settings in every sweep of this file (one chunk function)
T1, RATE, CHUNK = 0.05, 100.0, 2
K_G = (0.04, 0.0495, 0.06, -0.01)  # the last one is not a facility: not simulated


def _spec(params, command, margins=True, grid=K_G):
    return SweepSpec(params, command, T1, {"servo.K_g": "grid:" + ",".join(map(repr, grid))},
                     settle=0.0, rate=RATE, chunk=CHUNK, margins=margins)  # fmt: skip


@pytest.fixture(scope="module")
def swept(tmp_path_factory, params, command):
    """A margins sweep interrupted after its first chunk, refused to resume as a sweep
    without margins, then resumed to the end."""
    out = tmp_path_factory.mktemp("margins") / "m.parquet"
    spec = _spec(params, command)

    def stop(index):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_sweep(spec, out, progress=False, on_chunk=stop)
    parts = out.with_name(out.name + ".parts")
    assert len(list(parts.glob("chunk_*.parquet"))) == 1
    with pytest.raises(SweepError, match="margins True -> '\\(none\\)'"):
        run_sweep(_spec(params, command, margins=False), out, progress=False)
    table = run_sweep(spec, out, progress=False)
    assert not parts.exists()
    return spec, out, table


def test_margin_columns_equal_loop_margins_of_each_sample(swept, params, command):
    spec, _, table = swept
    names = table.column_names
    assert names[names.index("max_bending") + 1 : names.index("n_steps")] == list(MARGIN_METRICS)
    assert table.column("status").to_pylist()[:3] == ["ok"] * 3
    for i, kg in enumerate(K_G[:3]):
        rows, _ = loop_margins(ddts.set_value(params, "servo.K_g", kg), command, 0.0)
        expect = {}
        for suffix, loops in (("", ("alone", "others_closed")), ("_alone", ("alone",)),
                              ("_others_closed", ("others_closed",))):  # fmt: skip
            sel = [r for r in rows if r.loop in loops]
            expect["min_gain_margin" + suffix] = min(r.gain_margin for r in sel)
            expect["min_phase_margin" + suffix] = min(r.phase_margin_deg for r in sel)
        for name, value in expect.items():
            assert table.column(name)[i].as_py() == pytest.approx(value, rel=1e-9, abs=0), name
    # the sample that is not a facility has no margins (nor any other metric)
    assert table.column("status")[3].as_py().startswith("invalid parameters")
    for name in MARGIN_METRICS:
        assert np.isnan(table.column(name)[3].as_py())
    text = summary(table, spec)
    assert "min_gain_margin " in text and "min_phase_margin_others_closed" in text
    line = next(t for t in text.splitlines() if t.startswith("min_phase_margin "))
    assert line.split()[1] == "deg"


def test_gain_margin_of_the_alone_loop_scales_as_one_over_K_g(swept):
    """K_g enters the state equations only through the valve input b_i = omega_v^2 K_g
    (eq 28; _margins.py): the opened `alone` matrix A - b c has no K_g, so L_alone is linear
    in K_g and its gain margin goes as 1 / K_g.  Only the operating point moves with K_g (the
    leakage droop, e = Q0 / K_g at the equilibrium, model-notes): hence 1e-4, not round-off.
    A larger K_g raises the gain crossover towards the valve's phase lag: the phase margin
    falls, in both loops."""
    _, _, table = swept
    kg = np.asarray(K_G[:3])
    gm = np.asarray(table.column("min_gain_margin_alone").to_pylist()[:3])
    np.testing.assert_allclose(gm * kg, gm[1] * kg[1], rtol=1e-4)
    assert np.all(gm > 1)
    for name in ("min_phase_margin_alone", "min_phase_margin_others_closed"):
        pm = np.asarray(table.column(name).to_pylist()[:3])
        assert np.all(np.diff(pm) < -1.0) and np.all((0 < pm) & (pm < 180)), name
    both = np.asarray(table.column("min_phase_margin").to_pylist()[:3])
    low = np.minimum(table.column("min_phase_margin_alone").to_pylist()[:3],
                     table.column("min_phase_margin_others_closed").to_pylist()[:3])  # fmt: skip
    np.testing.assert_array_equal(both, low)


def test_finished_margins_sweep_rerun_returns_its_file(swept, params, command):
    """A finished margins sweep rerun returns its file (nothing computed: the same bytes);
    without margins it is refused."""
    spec, out, table = swept
    before = out.read_bytes()
    again = run_sweep(spec, out, progress=False)
    assert out.read_bytes() == before and again.column_names == table.column_names
    for name in MARGIN_METRICS:  # (NaN in the last row: compared as equal)
        np.testing.assert_array_equal(again.column(name).to_numpy(), table.column(name).to_numpy())
    with pytest.raises(SweepError, match="holds a different sweep \\(margins True"):
        run_sweep(_spec(params, command, margins=False), out, progress=False)


def test_without_python_control_a_margins_spec_is_refused(monkeypatch, params, command):
    monkeypatch.setitem(sys.modules, "control", None)
    with pytest.raises(SweepError, match="margins = True: loop margins need the optional "
                       "package 'control'"):  # fmt: skip
        _spec(params, command)
    _spec(params, command, margins=False)  # an ordinary sweep does not need it


def test_user_metric_named_like_a_margin_is_refused(params, command):
    with pytest.raises(SweepError, match="min_gain_margin"):
        SweepSpec(params, command, T1, {"servo.K_g": "grid:0.04"}, settle=0.0,
                  metrics={"min_gain_margin": lambda sol: sol.t_end})  # fmt: skip


def test_cli_sweep_margins(tmp_path, capsys, monkeypatch):
    out, png = tmp_path / "m.parquet", tmp_path / "m.png"
    argv = ["sweep", "--t1", str(T1), "--settle", "0", "--rate", str(RATE), "--chunk",
            str(CHUNK), "--no-progress", "--vary", "servo.K_g=grid:0.04,0.06", "--out", str(out)]
    assert main(argv + ["--margins", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = capsys.readouterr().out
    assert "2 samples, 2 ok, 0 failed" in text and "min_gain_margin_alone" in text
    table = pq.read_table(out)
    assert set(MARGIN_METRICS) <= set(table.column_names)
    gm = np.asarray(table.column("min_gain_margin_alone").to_pylist())
    assert gm[0] == pytest.approx(gm[1] * 0.06 / 0.04, rel=1e-4)
    # the same output without --margins: another sweep, refused in one line
    before = out.read_bytes()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "margins True" in err and err.count("\n") == 1 and out.read_bytes() == before
    # without python-control: one line, exit 2, before anything is computed or written
    monkeypatch.setitem(sys.modules, "control", None)
    out2 = tmp_path / "m2.parquet"
    assert main(argv[:-1] + [str(out2), "--margins"]) == 2
    err = capsys.readouterr().err
    assert "--margins needs the optional package 'control'" in err and err.count("\n") == 1
    assert not out2.exists() and not out2.with_name(out2.name + ".parts").exists()

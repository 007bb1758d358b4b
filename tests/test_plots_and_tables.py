"""Figures and printed tables a new user reads: units on every axis, no legend over a curve,
no piled-up labels, and tables with units.  Synthetic inputs (no simulation) except where a
figure needs a `Solution`; each figure is also written as PNG to `tmp_path` for a look."""

from __future__ import annotations

import types

import numpy as np
import pyarrow as pa
import pytest

from ddts_jax.plots import FIGURE_SUFFIXES, figure_bytes, save_figure
from ddts_jax.sweep._plots import plot_sweep
from ddts_jax.sweep._run import summary
from ddts_jax.sweep._spec import BUILTIN_METRICS

KEYS = ("hydraulics.beta_e", "friction.F_f")


def _sweep_table(n=64, seed=0):
    rng = np.random.default_rng(seed)
    cols = {"sample": np.arange(n), "hydraulics.beta_e": rng.uniform(4e8, 9e8, n),
            "friction.F_f": rng.uniform(200, 800, n)}  # fmt: skip
    for m in BUILTIN_METRICS:
        cols[m] = rng.uniform(1e-4, 2e-3, n)
    cols["max_abs_dp"] = rng.uniform(2e6, 3e6, n)
    cols["min_stroke_margin"] = rng.uniform(0.2, 0.3, n)
    cols["n_steps"] = rng.integers(500, 800, n)
    cols["t_end"] = np.full(n, 2.0)
    status = np.array(["ok"] * n, dtype=object)
    status[[3, 9]] = "stroke limit exceeded"
    cols["status"] = status.tolist()
    return pa.table(cols)


def _all_text_boxes(fig):
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = []
    for ax in fig.axes:
        for t in [ax.xaxis.label, ax.yaxis.label, ax.title, *ax.texts]:
            if t.get_visible() and t.get_text():
                boxes.append((t.get_text(), t.get_window_extent(r)))
    return boxes


def _overlaps(boxes):
    out = []
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            if boxes[i][1].overlaps(boxes[j][1]):
                out.append((boxes[i][0], boxes[j][0]))
    return out


def test_figure_bytes_by_suffix(tmp_path):
    from matplotlib.figure import Figure

    fig = Figure()
    fig.add_subplot().plot([0, 1], [0, 1])
    magic = {".png": b"\x89PNG", ".pdf": b"%PDF", ".svg": b"<?xml"}
    for suf in FIGURE_SUFFIXES:
        data = figure_bytes(fig, suf)
        assert data.startswith(magic[suf]), suf
        assert figure_bytes(fig, suf.upper().lstrip(".")) == data  # deterministic, any case
        save_figure(fig, tmp_path / f"f{suf}")
        assert (tmp_path / f"f{suf}").read_bytes() == data
    from ddts_jax.cli._common import PLOT_SUFFIXES

    assert PLOT_SUFFIXES == FIGURE_SUFFIXES  # the CLI's list (no matplotlib import) agrees
    with pytest.raises(ValueError,
                       match=r"unknown figure format '.jpg'; use one of .png, .pdf, .svg"):
        figure_bytes(fig, ".jpg")


def test_sweep_plot_is_readable(tmp_path):
    table = _sweep_table()
    fig = plot_sweep(table, KEYS)
    (tmp_path / "sweep.png").write_bytes(figure_bytes(fig, ".png"))
    assert len(fig.axes) == 4 * 3  # four metrics x (histogram + two keys), not 12 x 4
    ylabels = [ax.get_ylabel() for ax in fig.axes if ax.get_ylabel()]
    assert ylabels == ["max_leg_error\n[mm]", "rms_leg_error\n[mm]", "max_abs_dp\n[MPa]",
                       "min_stroke_margin\n[mm]"]  # fmt: skip
    xlabels = [ax.get_xlabel() for ax in fig.axes if ax.get_xlabel()]
    assert xlabels == ["samples [-]", "hydraulics.beta_e [Pa]", "friction.F_f [N]"]
    assert _overlaps(_all_text_boxes(fig)) == []
    # values are in display units: the dp scatter is in MPa
    dp_row = fig.axes[2 * 3 + 1]
    y = dp_row.get_lines()[0].get_ydata()
    assert 2.0 <= y.min() and y.max() <= 3.0


def test_sweep_summary_has_units():
    table = _sweep_table()
    spec = types.SimpleNamespace(keys=KEYS, accuracy=None)
    text = summary(table, spec)
    lines = text.splitlines()
    assert lines[0] == "64 samples, 62 ok, 2 failed"
    assert lines[1].startswith("  hydraulics.beta_e: ") and lines[1].endswith(" Pa")
    assert lines[2].startswith("  friction.F_f: ") and lines[2].endswith(" N")
    assert lines[3].split()[:3] == ["metric", "unit", "min"]
    row = next(line for line in lines if line.startswith("max_abs_dp"))
    assert row.split()[1] == "MPa" and 2.0 <= float(row.split()[2]) < 3.0
    row = next(line for line in lines if line.startswith("max_leg_error"))
    assert row.split()[1] == "mm" and 0.1 <= float(row.split()[2]) <= 2.0
    row = next(line for line in lines if line.startswith("max_pose_error_theta"))
    assert row.split()[1] == "mrad"
    assert "2 x stroke limit exceeded (samples 3, 9)" in text


@pytest.fixture(scope="module")
def rows():
    """The reference facility's modes (as `ddts modes` computes them), rebuilt cheaply:
    linearize once per module."""
    import ddts_jax
    from ddts_jax.analysis import linearize, modes

    return modes(linearize(ddts_jax.load_params(), ddts_jax.load_command()))


def test_modes_plot_puts_table_modes_forward_without_piled_labels(rows, tmp_path):
    from ddts_jax.analysis._plots import plot_modes

    fig = plot_modes(rows)
    (tmp_path / "modes.png").write_bytes(figure_bytes(fig, ".png"))
    ax = fig.axes[0]
    labels = [t.get_text() for t in ax.texts]
    assert labels == ["z_I / y_I  4.60 Hz", "z_I / y_I  9.22 Hz", "phi  14.76 Hz",
                      "x_I  23.55 Hz", "theta / psi  25.05 / 25.36 Hz"]  # fmt: skip
    assert _overlaps(_all_text_boxes(fig)) == []
    assert ax.get_xlabel().endswith("[Hz]") and ax.get_ylabel().endswith("[-]")
    assert fig.axes[1].get_xlabel().endswith("[Hz]") and fig.axes[1].get_ylabel().endswith("[Hz]")
    legend = fig.legends[0]
    texts = [t.get_text() for t in legend.get_texts()]
    assert "actuator bending (q_e)" in texts and "Qdot0: servo-valve flow rate" in texts


def test_modes_table_has_units_and_marks_table_resonances(rows):
    from ddts_jax.analysis import GROUP_DESCRIPTIONS, format_modes_table

    text = format_modes_table(rows)
    head = text.splitlines()[0]
    assert "f [Hz]" in head and "zeta [-]" in head and "trans [%]" in head
    marked = [line for line in text.splitlines() if line.startswith("*")]
    assert [float(line.split()[1]) for line in marked] == pytest.approx(
        [4.602, 4.603, 9.216, 9.217, 14.764, 23.550, 25.047, 25.362], abs=2e-3)
    assert all(GROUP_DESCRIPTIONS[m.group] for m in rows)


def test_simulate_plot_has_tracking_error_panel_and_no_legend_over_curves(tmp_path):
    import ddts_jax
    from ddts_jax.plots import plot_solution

    sol = ddts_jax.simulate(ddts_jax.load_params(), ddts_jax.load_command(), 0.3, rate=200.0)
    fig = plot_solution(sol, title="t")
    (tmp_path / "run.png").write_bytes(figure_bytes(fig, ".png"))
    ylabels = [ax.get_ylabel() for ax in fig.axes]
    assert "tracking error\nl_p - l_c [mm]" in ylabels
    assert all("[" in y for y in ylabels)  # units on every axis
    assert all(ax.get_legend() is None for ax in fig.axes) and len(fig.legends) == 1
    err_ax = fig.axes[ylabels.index("tracking error\nl_p - l_c [mm]")]
    np.testing.assert_allclose(err_ax.get_lines()[2].get_ydata(),
                               (np.asarray(sol.l_p) - np.asarray(sol.l_c))[:, 2] * 1e3)
    # the figure legend sits below every panel
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    leg = fig.legends[0].get_window_extent(r)
    assert all(leg.y1 <= ax.get_tightbbox(r).y0 + 1 for ax in fig.axes)

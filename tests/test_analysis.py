"""Analysis: linearisation, modes, frequency response, workspace (ddts_jax.analysis).

Each result is checked against something computed another way: the Jacobian against finite
differences, the DC gain against the implicit derivative of the equilibrium, the proper state
space against the transfer function with input derivatives (and scipy.signal), the open-loop
table modes against the undamped problem eig(K_h, M) of Merritt's oil-column stiffness, the
modes and eigenvalues against the independent implementation's numbers (model-notes section
5, in tests/data/reference_values.toml at the precision printed there), the workspace against
scipy's rotations and the independent NumPy port, and the linear frequency response against
nonlinear sine dwells (tests/test_freqresp_dwell.py has the batched engine against the adaptive
solve and the linear limit).
"""

from __future__ import annotations

import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import ddts_jax
from ddts_jax.analysis import (
    BODE_AXES,
    bandwidth,
    bandwidth_text,
    frequency_response,
    frozen_states,
    linearize,
    modes,
    oil_column_modes,
    open_loop,
    table_modes,
    workspace,
)
from ddts_jax.analysis._freqresp import Bode, fit_sinusoid
from ddts_jax.analysis._linearize import HeldCommand
from ddts_jax.model._params import ModelOptions
from ddts_jax.model._state import State


@pytest.fixture(scope="module")
def lin(params, command):
    return linearize(params, command)


@pytest.fixture(scope="module")
def rows(lin):
    return modes(lin)


def test_equilibrium_is_a_rest_point_and_jacobian_matches_finite_differences(params, lin):
    """jacfwd against central differences of the flat field, each state perturbed by 1e-6
    of its typical magnitude (columns of all 15 groups)."""
    cmd = ddts_jax.StaticCommand(x0=jnp.asarray(lin.pose_c), external=ddts_jax.ExternalLoad.none())

    @jax.jit
    def f(x):
        return ddts_jax.vector_field(0.0, State.from_flat(x), (params, cmd)).to_flat()

    x0 = jnp.asarray(lin.x_eq)
    scale = np.asarray(State.typical_scale().to_flat())
    f0 = np.asarray(f(x0))
    assert np.all(np.abs(f0) <= 1e-7 * scale * 1e3)  # rest point (relative to magnitudes)
    cols = [0, 3, 7, 10, 13, 26, 37, 44, 50, 55, 62, 68, 74, 80, 86]
    keep_idx = np.flatnonzero(lin.keep)
    for c in cols:
        h = 1e-6 * scale[c]
        e = np.zeros(90)
        e[c] = h
        fd = (np.asarray(f(x0 + e)) - np.asarray(f(x0 - e))) / (2 * h)
        col = lin.A[:, int(np.flatnonzero(keep_idx == c)[0])]
        ref = fd[lin.keep]
        err = np.abs(col - ref) / (np.abs(ref) + 1e-6 * np.abs(ref).max())
        assert err.max() < 1e-4, (c, err.max())


def test_input_jacobians_and_dc_gain(params, lin):
    """B0, B1, B2 against finite differences in the command's pose, rate and acceleration;
    the DC gain -C A^-1 B0 against the implicit derivative of the equilibrium pose in the
    commanded pose (jacfwd through the Newton solve of `initial_state`)."""
    x0 = jnp.asarray(lin.x_eq)
    zero = np.zeros(6)

    @jax.jit
    def fj(pose, rate, acc):
        cmd = HeldCommand(x0=pose, rate=rate, acc=acc, external=ddts_jax.ExternalLoad.none())
        return ddts_jax.vector_field(0.0, State.from_flat(x0), (params, cmd)).to_flat()

    def f(*args):
        return np.asarray(fj(*(jnp.asarray(a) for a in args)))

    for which, B, h in ((0, lin.B0, 1e-6), (1, lin.B1, 1e-5), (2, lin.B2, 1e-4)):
        for k in (0, 1, 4):
            args_p = [np.array(lin.pose_c), zero.copy(), zero.copy()]
            args_m = [np.array(lin.pose_c), zero.copy(), zero.copy()]
            args_p[which][k] += h
            args_m[which][k] -= h
            fd = ((f(*args_p) - f(*args_m)) / (2 * h))[lin.keep]
            np.testing.assert_allclose(B[:, k], fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    assert np.abs(lin.B1).max() > 0 and np.abs(lin.B2).max() > 0  # rate and acc enter (eq 22)

    G0 = -lin.C @ np.linalg.solve(lin.A, lin.B0)

    def eq_pose(pose_c):
        cmd = ddts_jax.StaticCommand(x0=pose_c, external=ddts_jax.ExternalLoad.none())
        return ddts_jax.initial_state(params, cmd).pose

    dpose = np.asarray(jax.jacfwd(eq_pose)(jnp.asarray(lin.pose_c)))
    np.testing.assert_allclose(G0, dpose, atol=1e-8)
    np.testing.assert_allclose(np.diag(G0), 1.0, atol=1e-2)  # the table follows the command


def test_proper_state_space_equals_transfer_with_input_derivatives(lin):
    from scipy.signal import freqresp

    A, B, C, D = lin.ss()
    f = np.array([0.3, 3.0, 20.0, 70.0])
    G = lin.transfer(f)
    n = A.shape[0]
    for i, fi in enumerate(f):
        s = 2j * np.pi * fi
        G2 = C @ np.linalg.solve(s * np.eye(n) - A, B) + D
        np.testing.assert_allclose(G2, G[i], rtol=1e-8, atol=1e-10)
    sys_ = lin.to_scipy()
    for k in (0, 3):  # scipy's freqresp of the SISO channel (input k -> output k)
        from scipy.signal import StateSpace

        siso = StateSpace(sys_.A, sys_.B[:, [k]], sys_.C[[k]], sys_.D[[k]][:, [k]])
        # scipy goes through a polynomial transfer function (ill-conditioned for 90 states):
        # up to 20 Hz it agrees to 1e-5
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            _, H = freqresp(siso, w=2 * np.pi * f[:3])
        np.testing.assert_allclose(H, G[:3, k, k], rtol=1e-5)


def test_mode_table_is_complete_and_consistent(lin, rows):
    n_osc = sum(m.imag > 0 for m in rows)
    n_real = sum(m.imag == 0 for m in rows)
    assert 2 * n_osc + n_real == lin.A.shape[0] == 90
    f = [m.frequency_hz for m in rows]
    assert f == sorted(f)
    for m in rows:
        assert abs(m.ke_translation + m.ke_rotation + m.ke_bending - 1) < 1e-9
        assert np.isclose(m.frequency_hz, np.hypot(m.real, m.imag) / (2 * np.pi))
        assert m.real < 0  # the closed loop is stable
        assert m.axis in BODE_AXES
    # 12 bending modes near the bending frequency of l_p = 2.8 m (model-notes: 47.8 Hz)
    bend = [m for m in rows if m.ke_bending > 0.9]
    assert len(bend) == 12
    assert all(abs(m.frequency_hz - 47.8) < 1.5 for m in bend)


def test_closed_loop_table_modes_match_reference(params, lin, rows, ref):
    f_ol, _ = oil_column_modes(params, lin.x_eq[:6])
    tm = table_modes(rows, f_ol)
    got = np.array([m.frequency_hz for m in tm])
    z = np.array([m.damping_ratio for m in tm])
    print("closed-loop table modes", np.round(got, 4).tolist(), "Hz, zeta", np.round(z, 4).tolist())
    ref["closed_loop_table_modes"].check(got)
    assert [m.axis for m in tm][2:] == ["phi", "x_I", "theta", "psi"]
    assert {m.axis for m in tm[:2]} == {"y_I", "z_I"}
    ref["closed_loop_table_damping_range"].check([z.min(), z.max()])


def test_valve_modes_and_largest_eigenvalue_match_reference(lin, rows, ref):
    """The six closed-loop valve modes (dominated by the valve-flow states) and the fastest
    eigenvalue of the Jacobian at y0 (which sets the explicit solver's step)."""
    valve = [m for m in rows if m.group in ("Q0", "Qdot0") and m.imag > 0]
    f = np.array([m.frequency_hz for m in valve])
    z = np.array([m.damping_ratio for m in valve])
    lam = np.abs(np.linalg.eigvals(lin.A)).max()
    print(f"valve modes {np.round(f, 3).tolist()} Hz, zeta {np.round(z, 4).tolist()}; "
          f"max |lambda| = {lam:.3f} 1/s")
    assert len(valve) == 6
    ref["valve_mode_frequency"].check(f)
    ref["valve_mode_damping"].check(z)
    ref["largest_eigenvalue_magnitude"].check(lam)


def test_open_loop_modes_match_oil_column_problem(params, command, lin, ref):
    """Loop opened, valve blocked, no leakage, no friction band, rigid actuators: the table
    modes of the 90-state Jacobian against model-notes 5 (at the printed 0.01 Hz) and against
    eig(K_h, M66) (the difference: geometric stiffness of the static leg forces and the
    viscous damping B_p)."""
    f_km, _ = oil_column_modes(params, lin.x_eq[:6])
    rigid = eqx.tree_at(lambda q: q.model, params, ModelOptions(bending=False))
    x_eq = linearize(rigid, command).x_eq
    ol = linearize(open_loop(rigid), command, friction_band=False, x_eq=x_eq)
    tm = table_modes(modes(ol), f_km)
    got = np.array([m.frequency_hz for m in tm])
    print("open-loop table modes", np.round(got, 4).tolist(), "Hz; eig(K_h, M66)",
          np.round(f_km, 4).tolist())
    ref["open_loop_table_modes"].check(got)
    np.testing.assert_allclose(got, f_km, rtol=2e-3)
    assert all(m.damping_ratio < 0.01 for m in tm)  # only B_p left
    # with the friction band the same modes are much more damped
    ol_band = linearize(open_loop(rigid), command, friction_band=True, x_eq=x_eq)
    tm_band = table_modes(modes(ol_band), f_km)
    assert all(mb.damping_ratio > 10 * m.damping_ratio for m, mb in zip(tm, tm_band))
    # bending off: its 24 states are left out
    assert ol.A.shape == (66, 66)


def test_switched_off_branches_are_left_out(branches_off, command):
    """The frozen states have zero rows and zero columns in the full Jacobian."""
    mask = frozen_states(branches_off)
    assert mask.sum() == 6 * 5  # x_s, xdot_s, e, Q0, Qdot0
    lin = linearize(branches_off, command)
    assert lin.A.shape == (60, 60)
    assert not any(n.startswith(("x_s", "e_", "Q0", "Qdot0")) for n in lin.state_names)
    assert all(m.real < 0 for m in modes(lin))


def test_mat_export_and_control(lin, tmp_path):
    from scipy.io import loadmat

    path = tmp_path / "lin.mat"
    lin.save_mat(path)
    d = loadmat(path)
    A, B, C, D = lin.ss()
    for k, v in dict(A=A, B=B, C=C, D=D, B0=lin.B0).items():
        np.testing.assert_array_equal(d[k], v)
    names = [str(np.ravel(s)[0]) for s in np.ravel(d["state_names"])]
    assert names[:6] == list(BODE_AXES) and len(names) == 90
    control = pytest.importorskip("control")
    sysc = lin.to_control()
    assert isinstance(sysc, control.StateSpace)
    G = lin.transfer([5.0])[0]
    np.testing.assert_allclose(sysc(2j * np.pi * 5.0), G, rtol=1e-8, atol=1e-12)


def test_bandwidth_of_known_transfer_functions():
    f = np.geomspace(0.1, 100, 2001)
    s = 2j * np.pi * f
    wn, z = 2 * np.pi * 10.0, 0.7
    H = wn**2 / (s**2 + 2 * z * wn * s + wn**2)
    b = Bode("linear", "x_I", f, np.tile(H[:, None], (1, 6)))
    f3, f90 = bandwidth(b)
    # second order: phase -90 at wn; -3 dB where |H|^2 = 10^-0.3 (root of a quadratic in w^2:
    # (1 - r)^2 + (2 z)^2 r = 10^0.3, r = (w/wn)^2)
    a = 10**0.3
    r = np.roots([1.0, 4 * z**2 - 2, 1 - a]).real.max()
    exact = 10.0 * np.sqrt(r)
    assert abs(f90 - 10.0) < 1e-3 and abs(f3 - exact) < 1e-3
    b1 = Bode("linear", "x_I", f, np.tile((1 / (1 + s / (2 * np.pi * 5)))[:, None], (1, 6)))
    f3, f90 = bandwidth(b1)
    assert abs(f3 - 5.0 * np.sqrt(10**0.3 - 1)) < 1e-3 and np.isnan(f90)


def test_fit_sinusoid_recovers_amplitude_and_phase():
    t = np.linspace(2.0, 4.0, 801)
    y = 0.3 * np.sin(2 * np.pi * 3 * t - 0.7) + 0.01 + 1e-3 * t
    c = fit_sinusoid(t, y[:, None], 3.0)[0]
    assert abs(abs(c) - 0.3) < 1e-10 and abs(np.angle(c) + 0.7) < 1e-10


def test_dwell_matches_linear_response(params, command):
    """Three frequencies around the heave resonance, one batched solve, 1 mm heave without
    the friction band (with it the dwell is amplitude dependent): complex response within
    2e-3 of the linear one (geometric nonlinearity ~ amplitude / leg length)."""
    f = np.array([4.0, 16.0, 24.0])
    lin = frequency_response(params, command, "x_I", 1e-3, f, friction_band=False)
    dw = frequency_response(params, command, "x_I", 1e-3, f, method="dwell",
                            friction_band=False, settle=0.5, periods=4)  # fmt: skip
    np.testing.assert_allclose(dw.response[:, 0], lin.response[:, 0], atol=2e-3)
    assert np.abs(lin.response[:, 0]).max() > 1.3  # the resonance (~23.6 Hz) is in there
    assert np.all(np.abs(dw.response[:, 1:]) < 1e-3)  # heave barely couples into the rest


def test_workspace_reachability_and_static_forces(params, command):
    """Leg lengths from scipy's rotations, reachability from those lengths, the static forces
    by the force and moment balance, and the pressures against the independent NumPy port
    (benchmarks/baselines/numpy_model.py, written from the model notes) at each pose."""
    import sys
    from pathlib import Path

    from scipy.spatial.transform import Rotation

    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "benchmarks" / "baselines"))
    import numpy_model as npm

    center = np.asarray(command.pose(0.0))
    far = center + np.array([0.0, 1.5, 0.0, 0.0, 0.0, 0.0])
    tilt = center + np.array([0.1, 0.0, 0.2, 0.1, 0.0, -0.05])
    ws = workspace(params, np.stack([center, far, tilt]))
    assert ws.reachable.tolist() == [True, False, True]
    m_T, g = float(params.table.m_T), float(params.table.g)
    r_a, floor = np.asarray(params.geometry.r_a), np.asarray(params.geometry.floor_joints)
    lo, hi = float(params.actuator.l_0), float(params.actuator.l_0 + params.actuator.l_pm)
    hyd = params.hydraulics
    P = npm.load_facility(root / "ddts_jax" / "data" / "ddts_reference.toml")
    C = npm.load_command(root / "ddts_jax" / "data" / "command_sine.toml")
    for k, (pose, F) in enumerate(zip(ws.poses, ws.force)):
        A = Rotation.from_euler("YZX", pose[3:]).as_matrix()
        top = pose[:3] + r_a @ A.T
        l_p = np.linalg.norm(top - floor, axis=1)
        np.testing.assert_allclose(ws.l_p[k], l_p, rtol=1e-14)
        assert ws.margin[k] == pytest.approx(min((l_p - lo).min(), (hi - l_p).min()), abs=1e-13)
        assert ws.reachable[k] == bool(np.all((lo <= l_p) & (l_p <= hi)))
        # the leg forces hold the table: sum F_i (unit leg vector) = -m_T g along x_I, no moment
        e = (top - floor) / l_p[:, None]
        np.testing.assert_allclose((F[:, None] * e).sum(0), [-m_T * g, 0, 0], atol=1e-6)
        moment = np.cross(top - pose[:3], F[:, None] * e).sum(0)
        np.testing.assert_allclose(moment, 0.0, atol=1e-6)
        # eq 41 at rest (no friction): F = A_1 p1 - A_2 p2
        F_41 = float(hyd.A_1) * ws.p1[k] - float(hyd.A_2) * ws.p2[k]
        np.testing.assert_allclose(F, F_41, rtol=1e-13)
        # the independent port's rest state at this pose (p1, p2 at 36:42, 42:48)
        y = npm._rest_at_pose(pose, P, C)
        np.testing.assert_allclose(ws.p1[k], y[36:42], rtol=1e-10)
        np.testing.assert_allclose(ws.p2[k], y[42:48], rtol=1e-10)
    assert np.all(ws.force[0] > 0)  # F_p > 0 pushes: the legs hold the table up


@pytest.fixture(scope="module")
def bode_n4_n30(params, command, lin):  # lin: the jitted Jacobians are compiled once
    return [frequency_response(params, command, "x_I", 1e-3, np.geomspace(0.5, 50.0, n))
            for n in (4, 30)]  # fmt: skip


def test_linear_bandwidth_does_not_depend_on_the_number_of_frequencies(bode_n4_n30):
    """The -3 dB and 90-degree frequencies of the linear response are roots of the transfer
    function, not interpolations on the output grid: n = 4 and n = 30 agree to 1e-6."""
    (f3_4, f90_4), (f3_30, f90_30) = (bandwidth(b) for b in bode_n4_n30)
    assert abs(f3_4 / f3_30 - 1) < 1e-6 and abs(f90_4 / f90_30 - 1) < 1e-6
    # docs/analysis.md table (x_I, linear): 27.9 Hz and 19.1 Hz
    assert abs(f3_30 - 27.9) < 0.05 and abs(f90_30 - 19.1) < 0.05
    # the old interpolation on 4 points was far off: the grid mattered
    g = bode_n4_n30[0]._replace(model=None)
    assert abs(bandwidth(g)[0] / f3_30 - 1) > 1e-2
    assert "root of the linear transfer function" in bandwidth_text(bode_n4_n30[0])
    assert "interpolated between the 4 linear frequencies" in bandwidth_text(g)


def test_linear_bandwidth_against_python_control(bode_n4_n30):
    """Independent evaluation: python-control on the exported proper state space (A, B, C, D,
    not the B0/B1/B2 form `transfer` uses): its own bandwidth root (relative to its DC gain,
    so the drop is shifted by the DC gain to mean -3 dB absolute), and its phase at f90."""
    control = pytest.importorskip("control")
    b = bode_n4_n30[1]
    f3, f90 = bandwidth(b)
    siso = b.model.to_control()[0, 0]
    dc_db = 20 * np.log10(abs(control.dcgain(siso)))
    ref3 = control.bandwidth(siso, dbdrop=-3.0 - dc_db) / (2 * np.pi)
    assert abs(f3 / ref3 - 1) < 1e-6
    # phase: control's response on its own grid up to f90, unwrapped, ends at -90 degrees and
    # crosses it nowhere before
    w = 2 * np.pi * np.geomspace(0.5, f90, 4000)
    resp = control.frequency_response(siso, w)
    phase = np.degrees(np.unwrap(np.angle(np.ravel(resp.complex))))
    assert abs(phase[-1] + 90.0) < 1e-6 and np.all(phase[:-1] > -90.0)
    gain = 20 * np.log10(np.abs(np.ravel(control.frequency_response(
        siso, 2 * np.pi * np.geomspace(0.5, f3, 4000)).complex)))  # fmt: skip
    assert abs(gain[-1] + 3.0) < 1e-6 and np.all(gain[:-1] > -3.0)


def test_bode_plot_draws_the_linear_curve_densely(bode_n4_n30, tmp_path):
    """The plotted linear curve is the same whatever n; the legend lists only visible
    curves (the x_I cross-couplings are below -135 dB: not listed)."""
    from ddts_jax.analysis._plots import plot_bode
    from ddts_jax.plots import figure_bytes

    figs = [plot_bode([b]) for b in bode_n4_n30]
    lines = [f.axes[0].get_lines()[0].get_xydata() for f in figs]
    np.testing.assert_array_equal(lines[0], lines[1])
    assert lines[0].shape[0] > 500
    labels = figs[0].axes[0].get_legend_handles_labels()[1]
    assert labels == ["x_I (linear)", "-3 dB / -90 deg point (linear)"]
    (tmp_path / "bode_n4.png").write_bytes(figure_bytes(figs[0], ".png"))

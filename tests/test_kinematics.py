"""Kinematics (seed eqs 3-4, 14, 17-21, 111-114) against independent references.

References: scipy's Rotation for eq 4, the definition of the body rate (A^T dA/dt = [w x]),
and central finite differences of the leg lengths for every velocity/acceleration formula.
"""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

import ddts_jax
from ddts_jax.model._kinematics import (
    actuator_frames,
    body_accelerations,
    body_rates,
    euler_rates,
    leg_commands,
    rotation_matrix,
)

DATA = Path(__file__).resolve().parent / "data"

_rot = jax.jit(rotation_matrix)
_euler_rates = jax.jit(euler_rates)
_body_rates = jax.jit(body_rates)
_body_acc = jax.jit(body_accelerations)
_lengths = jax.jit(ddts_jax.actuator_lengths)
_frames = jax.jit(actuator_frames)
_leg_commands = jax.jit(leg_commands)


def _pose_fn(command):
    return jax.jit(lambda t: command.trajectory(t))


def _skew(w):
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _random_euler(rng, n, psi_max=1.3):
    """(theta, psi, phi) with psi away from the eq-3 singularity psi = +-pi/2."""
    E = rng.uniform(-np.pi, np.pi, size=(n, 3))
    E[:, 1] = rng.uniform(-psi_max, psi_max, size=n)
    return E


# ---------------------------------------------------------------- eq 4
def test_rotation_matrix_matches_scipy_seeded():
    rng = np.random.default_rng(4)
    E = rng.uniform(-2 * np.pi, 2 * np.pi, size=(200, 3))
    for e in E:
        ref = Rotation.from_euler("YZX", e).as_matrix()
        np.testing.assert_allclose(np.asarray(_rot(jnp.asarray(e))), ref, rtol=0, atol=1e-14)


@settings(max_examples=60, deadline=None)
@given(
    st.floats(-10, 10, allow_nan=False),
    st.floats(-10, 10, allow_nan=False),
    st.floats(-10, 10, allow_nan=False),
)
def test_rotation_matrix_matches_scipy_hypothesis(theta, psi, phi):
    e = np.array([theta, psi, phi])
    ref = Rotation.from_euler("YZX", e).as_matrix()
    np.testing.assert_allclose(np.asarray(_rot(jnp.asarray(e))), ref, rtol=0, atol=1e-13)


def test_rotation_matrix_is_table_to_inertial():
    """A r_T gives inertial components: a pure theta rotation about y maps x_T into the
    x-z plane with Ry(theta) = [[c, 0, s], [0, 1, 0], [-s, 0, c]]."""
    th = 0.3
    A = np.asarray(_rot(jnp.array([th, 0.0, 0.0])))
    np.testing.assert_allclose(A @ [1.0, 0, 0], [np.cos(th), 0, -np.sin(th)], atol=1e-15)


# ---------------------------------------------------------------- eqs 3 and 18
def test_body_rates_inverts_euler_rates():
    rng = np.random.default_rng(3)
    E = _random_euler(rng, 100)
    W = rng.normal(size=(100, 3))
    for e, w in zip(E, W, strict=True):
        Ed = _euler_rates(jnp.asarray(e), jnp.asarray(w))
        np.testing.assert_allclose(np.asarray(_body_rates(jnp.asarray(e), Ed)), w, atol=1e-12)
        w2 = _body_rates(jnp.asarray(e), jnp.asarray(w))  # treat w as Euler rates
        np.testing.assert_allclose(
            np.asarray(_euler_rates(jnp.asarray(e), w2)), w, rtol=1e-12, atol=1e-11
        )


def test_body_rates_is_skew_of_A_transpose_Adot():
    """[omega x] = A^T dA/dt, dA/dt by a central difference along the Euler rates."""
    rng = np.random.default_rng(18)
    E = _random_euler(rng, 50)
    Ed = rng.normal(size=(50, 3))
    h = 1e-6
    for e, ed in zip(E, Ed, strict=True):
        A = np.asarray(_rot(jnp.asarray(e)))
        Adot = (
            np.asarray(_rot(jnp.asarray(e + h * ed))) - np.asarray(_rot(jnp.asarray(e - h * ed)))
        ) / (2 * h)
        S = A.T @ Adot
        w = np.asarray(_body_rates(jnp.asarray(e), jnp.asarray(ed)))
        np.testing.assert_allclose(S, _skew(w), atol=2e-8)


def test_body_accelerations_against_finite_difference():
    """d/dt body_rates(E(t), Edot(t)) along E(t) = E0 + E1 t + E2 t^2/2 + E3 t^3/6."""
    rng = np.random.default_rng(19)
    h = 1e-5
    for _ in range(30):
        E0 = _random_euler(rng, 1)[0]
        E1, E2, E3 = rng.normal(size=(3, 3))

        def w_at(t, E0=E0, E1=E1, E2=E2, E3=E3):
            E = E0 + E1 * t + E2 * t**2 / 2 + E3 * t**3 / 6
            Ed = E1 + E2 * t + E3 * t**2 / 2
            return np.asarray(_body_rates(jnp.asarray(E), jnp.asarray(Ed)))

        fd = (w_at(h) - w_at(-h)) / (2 * h)
        got = np.asarray(_body_acc(jnp.asarray(E0), jnp.asarray(E1), jnp.asarray(E2)))
        np.testing.assert_allclose(got, fd, rtol=1e-7, atol=1e-8)


# ---------------------------------------------------------------- eqs 17-21
def _check_leg_commands(params, command, times, h=1e-3, tol=1e-6):
    """Fourth-order central differences (truncation ~h^4, round-off ~1e-13/h^2)."""
    traj = _pose_fn(command)
    lengths = lambda t: np.asarray(_lengths(params, traj(t)[0]))  # noqa: E731
    for t in times:
        pose, rate, acc = traj(t)
        l_c, ldot, lddot = (np.asarray(x) for x in _leg_commands(params, pose, rate, acc))
        l2m, l1m, l0, l1p, l2p = (lengths(t + k * h) for k in (-2, -1, 0, 1, 2))
        np.testing.assert_allclose(l_c, l0, rtol=0, atol=1e-14)
        fd1 = (l2m - 8 * l1m + 8 * l1p - l2p) / (12 * h)
        fd2 = (-l2m + 16 * l1m - 30 * l0 + 16 * l1p - l2p) / (12 * h**2)
        scale1 = max(np.max(np.abs(fd1)), 1e-3)
        scale2 = max(np.max(np.abs(fd2)), 1e-3)
        # round-off of the stencils: sum|coefficients| * eps * l / (12 h^k)
        eps_l = np.finfo(float).eps * np.max(np.abs(l0))
        noise1, noise2 = 18 * eps_l / (12 * h), 64 * eps_l / (12 * h**2)
        np.testing.assert_allclose(ldot, fd1, rtol=0, atol=tol * scale1 + noise1)
        np.testing.assert_allclose(lddot, fd2, rtol=0, atol=tol * scale2 + noise2)


def test_leg_commands_sine(params, command):
    assert isinstance(command, ddts_jax.SineCommand)
    _check_leg_commands(params, command, [0.0, 0.13, 0.5, 0.77, 1.3])


def test_leg_commands_sine_large_rotations(params):
    """A sine command with all six components and large angles (exercises eq 18 fully)."""
    cmd = ddts_jax.SineCommand(
        x0=jnp.array([-2.69, 0.02, -0.01, 0.1, -0.15, 0.2]),
        delta=jnp.array([0.05, 0.04, 0.03, 0.2, 0.25, 0.3]),
        omega_c=jnp.asarray(2.0),
        external=ddts_jax.ExternalLoad.none(),
    )
    _check_leg_commands(params, cmd, [0.0, 0.4, 1.1, 2.3])


def test_leg_commands_constant_velocity(params):
    cmd = ddts_jax.load_command(DATA / "command_constant_velocity.toml")
    assert isinstance(cmd, ddts_jax.ConstantVelocityCommand)
    _check_leg_commands(params, cmd, [0.0, 0.5, 2.0, 5.0])


def test_leg_commands_table_command(params):
    t = np.linspace(0.0, 2.0, 81)
    w = 2 * np.pi * 0.7
    poses = np.stack(
        [
            -2.69 + 0.04 * np.sin(w * t),
            0.02 * np.sin(0.5 * w * t + 0.3),
            0.01 * np.cos(w * t),
            0.03 * np.sin(w * t + 1.0),
            0.02 * np.sin(1.5 * w * t),
            -0.025 * np.cos(0.8 * w * t),
        ],
        axis=1,
    )
    cmd = ddts_jax.TableCommand.from_samples(t, poses)
    # knots every 0.025 s; the spline's third derivative jumps there: keep t +- 2h inside
    # one interval, where the pose is a cubic
    _check_leg_commands(params, cmd, [0.3123, 0.8061, 1.4137, 1.9112], h=1e-3)
    # the spline follows the analytic history
    traj = _pose_fn(cmd)
    tm = 0.81
    ref = np.array([-2.69 + 0.04 * np.sin(w * tm), 0.02 * np.sin(0.5 * w * tm + 0.3),
                    0.01 * np.cos(w * tm), 0.03 * np.sin(w * tm + 1.0),
                    0.02 * np.sin(1.5 * w * tm), -0.025 * np.cos(0.8 * w * tm)])  # fmt: skip
    np.testing.assert_allclose(np.asarray(traj(tm)[0]), ref, atol=1e-6)


# ---------------------------------------------------------------- eqs 5-14, 111-114
def _poses(rng, n):
    P = np.zeros((n, 6))
    P[:, 0] = -2.69 + rng.uniform(-0.3, 0.3, n)
    P[:, 1:3] = rng.uniform(-0.3, 0.3, (n, 2))
    P[:, 3:] = rng.uniform(-0.25, 0.25, (n, 3))
    return P


def test_leg_rate_rows_against_finite_difference(params):
    """ldot_p = J u6 (eqs 111-112) vs d/dt of eqs 113-114 with rdot_I = A v, Edot(omega)."""
    rng = np.random.default_rng(111)
    h = 1e-6
    for pose in _poses(rng, 25):
        v, w = rng.normal(scale=0.2, size=(2, 3))
        A = _rot(jnp.asarray(pose[3:]))
        fr = _frames(params, jnp.asarray(pose[:3]), A)
        ldot = np.asarray(fr.J) @ np.concatenate([v, w])
        pdot = np.concatenate(
            [np.asarray(A) @ v, np.asarray(_euler_rates(jnp.asarray(pose[3:]), jnp.asarray(w)))]
        )
        fd = (
            np.asarray(_lengths(params, pose + h * pdot))
            - np.asarray(_lengths(params, pose - h * pdot))
        ) / (2 * h)
        np.testing.assert_allclose(ldot, fd, rtol=0, atol=1e-8)


def test_frames_orthonormal_and_oriented(params):
    rng = np.random.default_rng(14)
    for pose in _poses(rng, 25):
        A = np.asarray(_rot(jnp.asarray(pose[3:])))
        fr = _frames(params, jnp.asarray(pose[:3]), jnp.asarray(A))
        T = np.asarray(fr.T)
        r_s = np.asarray(fr.r_s)
        l_p = np.asarray(fr.l_p)
        for i in range(6):
            np.testing.assert_allclose(T[i] @ T[i].T, np.eye(3), atol=1e-14)
            assert np.linalg.det(T[i]) == pytest.approx(1.0, abs=1e-13)
            # row 1 (actuator x axis, in table axes) along r_s, floor -> table
            np.testing.assert_allclose(A @ T[i, 0], r_s[i] / l_p[i], atol=1e-14)
            # y_s horizontal (no x_I component), z_s "up" (negative x_I component)
            assert abs((A @ T[i, 1])[0]) < 1e-14
            assert (A @ T[i, 2])[0] < 0
        # r_s = r_I + A r_a - floor joint, l_p = |r_s|
        ref = (
            pose[:3]
            + np.asarray(params.geometry.r_a) @ A.T
            - np.asarray(params.geometry.floor_joints)
        )
        np.testing.assert_allclose(r_s, ref, atol=1e-14)
        np.testing.assert_allclose(l_p, np.linalg.norm(ref, axis=1), atol=1e-14)
        # J, Gy, Gz rows = [T_ik ; r_a x T_ik]
        r_a = np.asarray(params.geometry.r_a)
        for G, k in ((fr.J, 0), (fr.Gy, 1), (fr.Gz, 2)):
            G = np.asarray(G)
            np.testing.assert_allclose(G[:, :3], T[:, k], atol=1e-15)
            np.testing.assert_allclose(G[:, 3:], np.cross(r_a, T[:, k]), atol=1e-14)


def test_actuator_lengths_batch_equals_single(params):
    rng = np.random.default_rng(20)
    P = _poses(rng, 12)
    single = np.stack([np.asarray(_lengths(params, p)) for p in P])
    batch = np.asarray(ddts_jax.actuator_lengths(params, P))
    np.testing.assert_array_equal(batch.shape, (12, 6))
    np.testing.assert_allclose(batch, single, rtol=0, atol=1e-15)
    batch2 = np.asarray(ddts_jax.actuator_lengths(params, P.reshape(3, 4, 6)))
    assert batch2.shape == (3, 4, 6)
    np.testing.assert_allclose(batch2.reshape(12, 6), single, rtol=0, atol=1e-15)
    with pytest.raises(ValueError):
        ddts_jax.actuator_lengths(params, np.zeros(5))


def test_table_command_held_outside_its_range(params):
    """Before the first / after the last row: end pose, zero rate -> zero leg rates."""
    t = np.linspace(0.5, 1.5, 11)
    poses = np.zeros((11, 6))
    poses[:, 0] = -2.69 + 0.02 * t
    poses[:, 4] = 0.01 * t**2
    cmd = ddts_jax.TableCommand.from_samples(t, poses)
    traj = _pose_fn(cmd)
    for tq, row in ((0.0, 0), (3.0, -1)):
        pose, rate, acc = traj(tq)
        np.testing.assert_allclose(np.asarray(pose), poses[row], atol=1e-15)
        np.testing.assert_array_equal(np.asarray(rate), 0.0)
        np.testing.assert_array_equal(np.asarray(acc), 0.0)
        _, ldot, lddot = _leg_commands(params, pose, rate, acc)
        np.testing.assert_array_equal(np.asarray(ldot), 0.0)
        np.testing.assert_array_equal(np.asarray(lddot), 0.0)

"""The fixed-step loops' Runge-Kutta step (`ddts_jax.solving._rk.rk_step`: diffrax's own
`solver.step` with the FSAL stage carried) on a linear ODE with a closed-form solution
y(t) = expm(M t) y0: one step equal to a NumPy evaluation of the tableau (solution, embedded
error estimate, FSAL derivative) and its dense output to diffrax's interpolant, orders of
convergence measured by step halving against the exact solution, the classical RK4 as a
diffrax solver in `diffeqsolve`; the stage-loop kinds (`for_adjoint`): the same step in each,
forward and reverse derivatives equal to the NumPy step's linear map, and, on the model's
vector field, primal values that stay bit-identical under `jax.vjp` (what diffrax's
checkpointed recomputation needs)."""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

from ddts_jax.solving._rk import RK4, SOLVERS, dense_weights, for_adjoint, rk_step, stage_table

# a damped oscillator and a decaying pair: eigenvalues -0.5 +- 3j, -1, -2 (not normal)
M = np.array([[-0.5, 3.0, 0.2, 0.0], [-3.0, -0.5, 0.0, 0.1], [0.0, 0.0, -1.0, 0.7],
              [0.0, 0.0, 0.0, -2.0]])  # fmt: skip
Y0 = np.array([1.0, -0.3, 0.5, 2.0])
M_ = jnp.asarray(M)


def f(t, y):
    return M_ @ y + 0.0 * t


def exact(t):
    return scipy.linalg.expm(M * t) @ Y0


def diffrax_step(solver, t0, h, y0):
    term = diffrax.ODETerm(lambda t, y, args: f(t, y))
    state = solver.init(term, t0, t0 + h, y0, None)
    y1, y_err, dense, state, _ = solver.step(term, t0, t0 + h, y0, None, state, made_jump=False)
    return y1, y_err, dense, state


@pytest.mark.parametrize("method", ["tsit5", "rk4"])
def test_one_step_is_the_tableau(method):
    solver = SOLVERS[method]
    t0, h = 0.3, 0.05
    y0 = jnp.asarray(Y0)
    theta = jnp.asarray([0.0, 0.13, 0.5, 0.77, 1.0])
    ours = jax.jit(lambda y: rk_step(solver, f, t0, h, y, f(t0, y), theta))(y0)
    _, y_err, dense, _ = jax.jit(lambda y: diffrax_step(solver, t0, h, y))(y0)
    assert np.max(np.abs(y_err)) > 1e-12  # a real estimate, not zero
    # a plain NumPy evaluation of the Butcher tableau (stage by stage)
    tab = stage_table(solver)
    ks = []
    for i in range(tab.S):
        ks.append(M @ (Y0 + h * sum(tab.a[i, j] * ks[j] for j in range(i))))
    np.testing.assert_allclose(ours.y1, Y0 + h * sum(b * k for b, k in zip(tab.b, ks)),
                               rtol=1e-15, atol=1e-16)  # fmt: skip
    # the estimate is a difference of terms of size h |k| ~ 0.2: equal to their rounding
    np.testing.assert_allclose(ours.y_error, h * sum(e * k for e, k in zip(tab.e, ks)),
                               rtol=1e-12, atol=1e-16)  # fmt: skip
    np.testing.assert_allclose(ours.f1, ks[-1], rtol=1e-15, atol=1e-15)
    # the dense output (`dense_weights`) against diffrax's interpolant of the same step
    interp = solver.interpolation_cls(t0=t0, t1=t0 + h, **dense)
    want = jax.vmap(interp.evaluate)(t0 + theta * h)
    np.testing.assert_allclose(ours.y_theta, want, rtol=1e-14, atol=1e-15)
    np.testing.assert_allclose(ours.y_theta[-1], ours.y1, rtol=1e-14)
    np.testing.assert_allclose(ours.y_theta[0], y0, rtol=0, atol=1e-16)


def _solve(solver, h, T=1.0):
    n = round(T / h)

    def body(carry, k):
        y, fy = carry
        s = rk_step(solver, f, k * h, h, y, fy)
        return (s.y1, s.f1), None

    y0 = jnp.asarray(Y0)
    (y, _), _ = jax.lax.scan(body, (y0, f(0.0, y0)), jnp.arange(n))
    return np.asarray(y)


# Tsit5's sixth-order terms are small (tuned): its asymptotic range starts near h = 0.025
@pytest.mark.parametrize(("method", "order", "h"), [("tsit5", 5, 0.025), ("rk4", 4, 0.05)])
def test_order_of_convergence(method, order, h):
    solver = SOLVERS[method]
    hs = [h, h / 2, h / 4]
    errs = [np.max(np.abs(_solve(solver, h) - exact(1.0))) for h in hs]
    rates = np.log2(np.asarray(errs[:-1]) / np.asarray(errs[1:]))
    assert np.all(np.abs(rates - order) < 0.25), (errs, rates)


@pytest.mark.parametrize(("method", "order"), [("tsit5", 4), ("rk4", 3)])
def test_error_estimate_is_the_embedded_solutions_local_error(method, order):
    """y1 - y_error is the embedded solution: its local error against the exact one step
    shrinks as h^(order + 1), and the estimate is that true local error to within y1's."""
    solver = SOLVERS[method]
    y0 = jnp.asarray(Y0)
    hs = [0.04, 0.02, 0.01]
    loc = []
    for h in hs:
        s = rk_step(solver, f, 0.0, h, y0, f(0.0, y0))
        true = exact(h)
        emb_err = np.asarray(s.y1 - s.y_error) - true
        loc.append(np.max(np.abs(emb_err)))
        # the estimate y1 - embedded is the embedded solution's true local error (less y1's,
        # a fifth of it or less at these steps)
        assert np.max(np.abs(np.asarray(s.y_error) + emb_err)) <= 0.2 * loc[-1]
        assert np.max(np.abs(np.asarray(s.y1) - true)) < 0.2 * loc[-1]
    rates = np.log2(np.asarray(loc[:-1]) / np.asarray(loc[1:]))
    assert np.all(np.abs(rates - (order + 1)) < 0.3), (loc, rates)


def test_dense_weights_end_at_the_solution_weights():
    for solver in SOLVERS.values():
        w = np.asarray(dense_weights(solver, [0.0, 1.0]))
        np.testing.assert_allclose(w[0], 0.0, atol=1e-15)
        np.testing.assert_allclose(w[1], np.asarray(solver.tableau.b_sol), rtol=2e-15,
                                   atol=1e-15)  # fmt: skip


def test_rk4_in_diffeqsolve():
    """`RK4` is a diffrax solver: `diffeqsolve` at a constant step converges at order 4 to the
    exact solution and takes the same steps as `rk_step`."""
    term = diffrax.ODETerm(lambda t, y, args: f(t, y))
    errs = []
    for h in (0.1, 0.05):
        sol = diffrax.diffeqsolve(term, RK4(), 0.0, 1.0, h, jnp.asarray(Y0))
        y = np.asarray(sol.ys[-1])
        np.testing.assert_allclose(y, _solve(SOLVERS["rk4"], h), rtol=1e-13)
        errs.append(np.max(np.abs(y - exact(1.0))))
    assert abs(np.log2(errs[0] / errs[1]) - 4) < 0.25, errs


def _numpy_step_map(solver, h):
    """The linear map y0 -> y1 of one step of `solver`'s tableau on y' = M y, by NumPy."""
    tab = stage_table(solver)
    cols = []
    for y0 in np.eye(len(Y0)):
        ks = []
        for i in range(tab.S):
            ks.append(M @ (y0 + h * sum(tab.a[i, j] * ks[j] for j in range(i))))
        cols.append(y0 + h * sum(b * k for b, k in zip(tab.b, ks)))
    return np.stack(cols, axis=1)


ADJOINTS = {"reverse": diffrax.RecursiveCheckpointAdjoint(), "forward": diffrax.ForwardMode(),
            "direct": diffrax.DirectAdjoint()}  # fmt: skip


@pytest.mark.parametrize("kind", list(ADJOINTS))
def test_stage_loop_kinds_give_the_same_step_and_its_derivatives(kind):
    """Each kind of stage loop (`for_adjoint`) takes the same step, and the derivatives its
    adjoint supports (reverse: `jax.jacrev`; forward: `jax.jacfwd`; direct: both) are the
    NumPy tableau's linear map, over two steps (the FSAL stage carried)."""
    solver = for_adjoint(SOLVERS["tsit5"], ADJOINTS[kind])
    h = 0.05

    def two_steps(y):
        s = rk_step(solver, f, 0.0, h, y, f(0.0, y))
        return rk_step(solver, f, h, h, s.y1, s.f1).y1

    want = np.linalg.matrix_power(_numpy_step_map(SOLVERS["tsit5"], h), 2)
    np.testing.assert_allclose(jax.jit(two_steps)(jnp.asarray(Y0)), want @ Y0, rtol=1e-14)
    modes = {"reverse": [jax.jacrev], "forward": [jax.jacfwd],
             "direct": [jax.jacrev, jax.jacfwd]}[kind]  # fmt: skip
    for jac in modes:
        np.testing.assert_allclose(jax.jit(jac(two_steps))(jnp.asarray(Y0)), want, rtol=1e-13,
                                   atol=1e-15)  # fmt: skip


def test_for_adjoint_refuses_other_adjoints():
    with pytest.raises(ValueError, match="ForwardMode"):
        for_adjoint(SOLVERS["tsit5"], diffrax.BacksolveAdjoint())


def test_primal_values_stay_bit_identical_under_vjp(params, command):
    """On the model's (scaled) vector field, one step's solution and error estimate are the
    same bits evaluated plainly and as the primal of `jax.vjp`: diffrax's checkpointed
    adjoint recomputes steps in the backward pass and relies on it (a stage loop whose
    values moved in the last bits there gave wrong gradients at rtol 1e-9:
    experiments/exp7_shared_step_rk.py)."""
    from ddts_jax.model._equilibrium import initial_state
    from ddts_jax.model._state import State
    from ddts_jax.model._vector_field import vector_field

    scale = State.typical_scale().to_flat()

    def field(t, y):
        return vector_field(t, State.from_flat(y * scale), (params, command)).to_flat() / scale

    Y = initial_state(params, command, 0.0).to_flat() / scale
    solver = SOLVERS["tsit5"]

    def step(y):
        s = rk_step(solver, field, 0.01, 2e-3, y, field(0.01, y))
        return s.y1, s.y_error

    plain = jax.jit(step)(Y)
    primal = jax.jit(lambda y: jax.vjp(step, y)[0])(Y)
    for a, b in zip(plain, primal, strict=True):
        assert np.array_equal(np.asarray(a), np.asarray(b))

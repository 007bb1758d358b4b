"""The settings of ddts_jax's own processes (`ddts_jax/runtime/_workers.py`), shown in effect: the
project's XLA flags are read even behind a user's stray `XLA_FLAGS` token, single-kernel loops
appear in the compiled text of the `ddts simulate` process and only there, a `main` called
from Python and the library change nothing of the caller's process, and a forward solve
compiled with single-kernel loops agrees with the default compilation to the solver's
accuracy (a fixed-step solve, whose arithmetic does not depend on step control, to
rounding)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np

from ddts_jax.cli import build_parser
from ddts_jax.runtime._workers import (
    SINGLE_KERNEL_LOOPS,
    WORKER_XLA_FLAGS,
    own_process_environment,
    xla_flags_first,
)

#: a user's XLA_FLAGS with a token XLA does not parse (this project's own before issue 21):
#: every flag after the token is silently ignored
STRAY = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"


def _python(code: str, xla_flags: str | None = None, env: dict | None = None) -> str:
    base = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "EQX_ON_ERROR")}
    base["JAX_ENABLE_X64"] = "1"
    if xla_flags is not None:
        base["XLA_FLAGS"] = xla_flags
    base.update(env or {})
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=600, env=base)  # fmt: skip
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout.strip().splitlines()[-1]


# a while loop over 1.6 MB of buffers: one kernel (`small_call`) only with the loop setting
_LOOP = """
import jax, jax.numpy as jnp
f = lambda x: jax.lax.fori_loop(0, 100, lambda i, x: jnp.sin(x) * 1.0001 + 0.1, x)
print("small_call" in jax.jit(f).lower(jnp.ones(200_000)).compile().as_text())
"""


def test_loop_setting_in_effect_only_when_read_before_a_stray_token():
    assert _python(_LOOP, xla_flags="") == "False"
    assert _python(_LOOP, xla_flags=SINGLE_KERNEL_LOOPS) == "True"
    # XLA's parser stops at the stray token: behind it the setting has no effect ...
    assert _python(_LOOP, xla_flags=f"{STRAY} {SINGLE_KERNEL_LOOPS}") == "False"
    # ... so the project puts its flags first, ahead of whatever the user had
    env = own_process_environment(SINGLE_KERNEL_LOOPS, {"XLA_FLAGS": STRAY})
    assert env["XLA_FLAGS"] == f"{SINGLE_KERNEL_LOOPS} {STRAY}"
    assert _python(_LOOP, xla_flags=env["XLA_FLAGS"]) == "True"
    # the workers' own flag is a real flag: what follows it is still read
    assert _python(_LOOP, xla_flags=xla_flags_first(WORKER_XLA_FLAGS, SINGLE_KERNEL_LOOPS)) \
        == "True"  # fmt: skip


def test_own_process_environment_extends_and_respects_the_users_settings():
    env = own_process_environment(WORKER_XLA_FLAGS, {"XLA_FLAGS": "--xla_cpu_enable_fast_math=false"})
    assert env["XLA_FLAGS"] == f"{WORKER_XLA_FLAGS} --xla_cpu_enable_fast_math=false"
    assert env["EQX_ON_ERROR"] == "nan" and env["JAX_ENABLE_X64"] == "1"
    assert "EQX_ON_ERROR" not in own_process_environment("", {"EQX_ON_ERROR": "raise"})
    assert "XLA_FLAGS" not in own_process_environment("", {})


def _loops(argv) -> bool:
    args = build_parser().parse_args(argv)
    return args._spec.loops_for(args)


def test_only_verbs_without_reverse_mode_ask_for_it():
    identify = ["identify", "--log", "x.csv", "--fit", "table.m_T", "--out", "y.toml"]
    for argv in (["simulate"], ["freqresp"]):
        assert _loops(argv) is True, argv
    # Adam differentiates the loss in reverse mode through the solve; identification and
    # sweeps keep the default compilation (`cli/identify.py`, `runtime/_workers.py`)
    sweep = ["sweep", "--t1", "1", "--vary", "table.m_T=uniform:1:2", "--out", "s.pq"]
    for argv in (identify, identify + ["--optimizer", "adam"], sweep, ["modes"], ["workspace"],
                 ["drive", "--target", "t.csv", "--out", "d.csv"]):
        assert _loops(argv) is False, argv


_CLI = """
import json, os, sys
from ddts_jax.cli import main
before = dict(os.environ)
code = main(["simulate", "--t1", "0.02", "--rate", "100"], own_process=OWN)
import jax, jax.numpy as jnp
f = lambda x: jax.lax.fori_loop(0, 100, lambda i, x: jnp.sin(x) * 1.0001 + 0.1, x)
loops = "small_call" in jax.jit(f).lower(jnp.ones(200_000)).compile().as_text()
changed = sorted(k for k in set(before) | set(os.environ) if before.get(k) != os.environ.get(k))
print(json.dumps([code, loops, changed, os.environ.get("XLA_FLAGS", "")]))
"""


def test_the_ddts_process_sets_its_own_environment_and_main_from_python_does_not():
    code, loops, changed, flags = json.loads(
        _python(_CLI.replace("OWN", "True"), xla_flags=STRAY, env={"DDTS_CACHE_DIR": ""}))
    assert code == 0 and loops, (changed, flags)  # in effect, despite the user's stray token
    assert set(changed) <= {"XLA_FLAGS", "EQX_ON_ERROR", "JAX_ENABLE_X64",
                            "TF_CPP_MIN_LOG_LEVEL"}  # fmt: skip
    assert flags == f"{SINGLE_KERNEL_LOOPS} {STRAY}"
    code, loops, changed, flags = json.loads(
        _python(_CLI.replace("OWN", "False"), xla_flags="", env={"DDTS_CACHE_DIR": ""}))
    assert code == 0 and not loops and changed == [] and flags == ""


_SOLVES = """
import json, jax, jax.numpy as jnp, numpy as np, os
import ddts_jax as d
p, c = d.load_params(), d.load_command()
sol = d.simulate(p, c, 2.0)
pb = jax.tree.map(lambda x: x[None], p)
fx = jax.jit(lambda pb: d.fixed_step_batch(pb, c, 2.0, 0.004, save_every=10).channels["l_p"])(pb)
print(json.dumps({"adaptive": np.asarray(sol.l_p).tolist(), "fixed": np.asarray(fx[0]).tolist(),
                  "flags": os.environ.get("XLA_FLAGS", "")}))
"""


def test_single_kernel_loops_give_the_same_solution(tmp_path):
    on = json.loads(_python(_SOLVES, xla_flags=SINGLE_KERNEL_LOOPS))
    off = json.loads(_python(_SOLVES, xla_flags=""))
    assert SINGLE_KERNEL_LOOPS in on["flags"] and SINGLE_KERNEL_LOOPS not in off["flags"]
    a_on, a_off = np.asarray(on["adaptive"]), np.asarray(off["adaptive"])
    # different rounding -> different accepted steps: agreement to the solver's accuracy
    # (rtol 1e-6 keeps the leg lengths within ~1e-8 m of a tight reference over 10 s)
    assert a_on.shape == a_off.shape == (2001, 6)
    assert np.max(np.abs(a_on - a_off)) < 1e-7
    f_on, f_off = np.asarray(on["fixed"]), np.asarray(off["fixed"])
    np.testing.assert_allclose(f_on, f_off, rtol=0, atol=1e-11)
    # and the leg lengths moved (the check is not comparing constants)
    assert float(jnp.ptp(jnp.asarray(f_on))) > 1e-3


def test_small_sum_is_a_sum_with_sum_derivatives():
    import jax
    from jax.test_util import check_grads

    from ddts_jax.model._linalg import rows_weighted_sum, small_sum

    x = jnp.asarray(np.random.default_rng(1).normal(size=(6, 3)))
    for axis in (0, 1, -1):
        np.testing.assert_allclose(small_sum(x, axis), jnp.sum(x, axis=axis), rtol=1e-15)
    # forward and reverse mode against finite differences (check_grads), and under vmap
    check_grads(lambda x: small_sum(x, 0), (x,), order=2, modes=("fwd", "rev"))
    w, G = x[:, 0], jnp.asarray(np.random.default_rng(2).normal(size=(6, 6)))
    check_grads(rows_weighted_sum, (w, G), order=1, modes=("fwd", "rev"))
    xb = jnp.stack([x, 2 * x])
    np.testing.assert_allclose(jax.vmap(lambda x: small_sum(x, 0))(xb), jnp.sum(xb, axis=1),
                               rtol=1e-15)  # fmt: skip


def _primitives(jaxpr) -> set[str]:
    import jax.extend

    out = set()
    for e in jaxpr.eqns:
        out.add(e.primitive.name)
        for v in e.params.values():
            if isinstance(v, jax.extend.core.ClosedJaxpr):
                out |= _primitives(v.jaxpr)
            elif isinstance(v, jax.extend.core.Jaxpr):
                out |= _primitives(v)
    return out


def test_components_are_slices_with_stack_transposes():
    import jax
    from jax.test_util import check_grads

    from ddts_jax.model._linalg import components, entries

    x = jnp.asarray(np.random.default_rng(3).normal(size=(6, 3)))
    for axis in (0, 1, -1):
        parts = components(x, axis)
        assert len(parts) == x.shape[axis]
        for i, part in enumerate(parts):
            np.testing.assert_array_equal(part, jnp.take(x, i, axis=axis))
    M = x[:3]
    assert all(entries(M)[i][k] == M[i, k] for i in range(3) for k in range(3))
    assert components((1.0, 2.0)) == (1.0, 2.0)

    def f(x):  # uses every component, some twice, nonlinearly
        a, b, c = components(x, 1)
        return jnp.sum(jnp.sin(a) * b + c**2 * a)

    check_grads(f, (x,), order=2, modes=("fwd", "rev"))
    g = jax.vmap(jax.grad(f))(jnp.stack([x, 2 * x]))
    np.testing.assert_allclose(g[1], jax.grad(f)(2 * x), rtol=1e-14)
    # the point of it: reverse mode stacks the cotangents instead of padding each one
    prims = _primitives(jax.make_jaxpr(jax.grad(f))(x).jaxpr)
    assert "stack" in prims and "pad" not in prims


def test_vector_field_reverse_mode_has_no_pads():
    """Every component read in the field goes through `components` / `entries` /
    `jnp.split`: its reverse-mode derivative holds no `pad` (each was a kernel of its own
    reading and writing a whole array; benchmarks/README.md, "Gradients")."""
    import jax

    import ddts_jax as d
    from ddts_jax.model._vector_field import vector_field

    p, c = d.load_params(), d.load_command()
    y = d.initial_state(p, c)
    scale = d.State.typical_scale().to_flat()

    def f(Y, p):
        return vector_field(0.1, d.State.from_flat(Y * scale), (p, c)).to_flat()

    Y = y.to_flat() / scale

    def vjp(Y, p):
        return jax.vjp(f, Y, p)[1](jnp.ones_like(Y))

    assert "pad" not in _primitives(jax.make_jaxpr(vjp)(Y, p).jaxpr)


def test_spd_solve_and_its_derivatives_against_numpy_and_finite_differences():
    """`cho_solve_spd`: the solution against numpy's solve; its custom derivative (the
    solution's, S dx = db - dS x, not the factorization's) against finite differences in
    forward and reverse mode, to second order, with S given as an array or as the nested
    lower rows the mass-matrix assembly builds."""
    import jax
    from jax.test_util import check_grads

    from ddts_jax.model._linalg import cho_solve_spd

    rng = np.random.default_rng(4)
    A = rng.normal(size=(6, 6))
    S = jnp.asarray(A @ A.T + 6 * np.eye(6))
    b = jnp.asarray(rng.normal(size=6))
    np.testing.assert_allclose(cho_solve_spd(S, b), np.linalg.solve(S, b), rtol=1e-12)
    check_grads(cho_solve_spd, (S, b), order=2, modes=("fwd", "rev"))

    def nested(S, b):  # only the lower triangle is passed (and so only it is differentiated)
        low = [[S[i, j] if j <= i else None for j in range(6)] for i in range(6)]
        return cho_solve_spd(low, b)

    np.testing.assert_allclose(nested(S, b), np.linalg.solve(S, b), rtol=1e-12)
    check_grads(nested, (S, b), order=2, modes=("fwd", "rev"))
    # under vmap, as in a batch
    Sb, bb = jnp.stack([S, 2 * S]), jnp.stack([b, -b])
    np.testing.assert_allclose(jax.vmap(cho_solve_spd)(Sb, bb),
                               np.linalg.solve(Sb, bb[..., None])[..., 0], rtol=1e-12)  # fmt: skip

"""The worker side of the matched-accuracy measurements (`sections/matched.py`): each method
built as a function of (params, command, perturbation factors), the accuracy worker (every
method against a Dopri8 rtol 1e-12 reference over 10 s), the throughput worker (every method
compiled, then one run per GO line) and SciPy RK45 on one core."""

from __future__ import annotations

import os
import sys
import time

from _harness import emit, log
from _problem import PERTURB_KEYS, baseline_problem, jax_setup, perturbation_factors, perturbed

T_ACC = 10.0  # s, the accuracy runs
T_TP = 2.0  # s per member, the throughput runs
RATE_OUT = 100.0  # Hz, output rate of the throughput runs


#: PI step-size controller coefficients (pcoeff, icoeff) of the `ctrl` variants
PI_COEFFS = {
    "I": (0.0, 1.0),  # diffrax's default
    "hairer": (0.4, 0.3),  # Hairer & Wanner, as recommended in diffrax's docs
    "H211PI": (-1.0 / 6.0, 1.0 / 3.0),  # Soederlind's H211PI (b1 = b2 = 1/6)
}


def _controller_patch(kind):
    """A context in which diffrax.PIDController(...) gets the PI coefficients of `kind`
    (used while tracing simulate / simulate_batch, which build their own controller)."""
    import contextlib

    import diffrax

    @contextlib.contextmanager
    def ctx():
        orig = diffrax.PIDController
        if kind in (None, "I"):
            yield
            return
        pc, ic = PI_COEFFS[kind]
        diffrax.PIDController = lambda **kw: orig(**{**kw, "pcoeff": pc, "icoeff": ic})
        try:
            yield
        finally:
            diffrax.PIDController = orig

    return ctx()


def _build(spec, d, jax, jnp, t1, batch: bool):
    """(fn(params, command, f) -> (leg-length array, steps), description)."""
    import ddts_jax.solving._fixed_batch as fb

    kind = spec["kind"]
    if kind == "sim":

        def fn(p, c, f):
            sol = d.simulate(p, c, t1, rtol=spec.get("rtol", 1e-6), dt=spec.get("dt"),
                             throw=False)  # fmt: skip
            return sol.l_p, sol.stats["num_steps"], sol.stats["num_rejected_steps"]

        return fn
    if kind == "batch":

        def fn(p, c, f):
            ps = jax.vmap(lambda fi: perturbed(d, p, fi))(f)
            rate = RATE_OUT if batch else 1000.0
            sol = d.simulate_batch(ps, c, t1, rtol=spec["rtol"], rate=rate)
            return sol.l_p, sol.stats["num_steps"], sol.stats["num_rejected_steps"]

        return fn

    def one(p, c, f):
        ps = jax.vmap(lambda fi: perturbed(d, p, fi))(f)
        kw = {}
        if spec.get("metrics"):
            kw.update(metrics=True, save_every=None, settle=1.0)
        elif batch:
            kw.update(save_every=max(1, round(1.0 / RATE_OUT / spec["dt"])))
        else:
            kw.update(save_every=1)
        r = fb.fixed_step_batch(ps, c, t1, spec["dt"], method=spec["method"], **kw)
        out = r.channels.get("l_p", r.metrics.get("max_leg_error"))
        return out, jnp.asarray(r.n_steps), r.t

    chunk = spec.get("chunk")
    if not chunk:
        return one

    def fn(p, c, f):
        if f.shape[0] % chunk:
            raise ValueError(f"{f.shape[0]} members are not a whole number of chunks of {chunk}")
        out, n, ts = jax.lax.map(lambda fc: one(p, c, fc), f.reshape(-1, chunk, f.shape[-1]))
        return out.reshape((-1,) + out.shape[2:]), n[0], ts[0]

    return fn


def w_accuracy(a: dict) -> None:
    jax, d, _ = jax_setup()
    import diffrax
    import jax.numpy as jnp
    import numpy as np
    from scipy.interpolate import CubicSpline

    params, command = d.load_params(), d.load_command()
    t = time.perf_counter()
    ref = d.simulate(params, command, T_ACC, solver=diffrax.Dopri8(), rtol=1e-12, throw=False)
    ref_lp = np.asarray(ref.l_p)
    ref_t = np.asarray(ref.t)
    emit("reference", {"wall_s": time.perf_counter() - t, "steps": int(ref.stats["num_steps"]),
                         "status": int(ref.status)})  # fmt: skip
    np.save(a["ref_path"], np.concatenate([ref_t[:, None], ref_lp], axis=1))
    y0 = jax.jit(lambda: d.initial_state(params, command).to_flat())()
    np.save(a["y0_path"], np.asarray(y0))
    spl = CubicSpline(ref_t, ref_lp, axis=0)
    f1 = jnp.ones((1, len(PERTURB_KEYS)))
    rows = {}
    methods = a["methods"]
    for name, spec in methods.items():
        jax.clear_caches()  # simulate's inner jit would reuse a trace made under another patch
        t = time.perf_counter()
        try:
            with _controller_patch(spec.get("ctrl")):
                fn = jax.jit(_build(spec, d, jax, jnp, T_ACC, batch=False))
                out = jax.block_until_ready(fn(params, command, f1))
            first = time.perf_counter() - t
            if spec["kind"] == "lean":
                lp, n, ts = out
                lp, ts = np.asarray(lp)[0], np.asarray(ts)
                steps, rej = int(n), 0
            else:
                lp, n, rej = out
                lp = np.asarray(lp)
                lp = lp[0] if lp.ndim == 3 else lp
                ts = ref_t
                steps, rej = int(np.max(n)), int(np.max(rej))
            finite = np.all(np.isfinite(lp))
            err = float(np.nanmax(np.abs(lp - spl(ts)))) if finite else float("inf")
            rows[name] = {**spec, "max_leg_error_m": err, "steps": steps, "rejected": rej,
                          "first_call_s": first}  # fmt: skip
            log(f"accuracy {name}: {err:.3g} m, {steps} steps ({rej} rejected), "
                f"first call {first:.1f} s")  # fmt: skip
        except Exception as exc:  # noqa: BLE001
            rows[name] = {**spec, "error": repr(exc)[:400]}
            log(f"accuracy {name}: FAILED {exc!r}"[:300])
    emit("accuracy", rows)


def w_tp(a: dict) -> None:
    """Members [lo, hi) of the perturbed batch for every method; protocol as run.py's batch
    worker, but GO <name> runs one method."""
    jax, d, t_import = jax_setup()
    import jax.numpy as jnp
    import numpy as np

    params, command = d.load_params(), d.load_command()
    f = jnp.asarray(perturbation_factors(a["B"])[a["lo"] : a["hi"]])
    compiled, info = {}, {}
    for name, spec in a["methods"].items():
        jax.clear_caches()  # (see w_accuracy)
        t = time.perf_counter()
        with _controller_patch(spec.get("ctrl")):
            low = jax.jit(_build(spec, d, jax, jnp, T_TP, batch=True)).lower(params, command, f)
        t_trace = time.perf_counter() - t
        t = time.perf_counter()
        compiled[name] = low.compile()
        out = jax.block_until_ready(compiled[name](params, command, f))
        info[name] = {"trace_s": t_trace, "compile_s": time.perf_counter() - t,
                      "steps": int(np.max(np.asarray(out[1]))),
                      "finite": bool(np.all(np.isfinite(np.asarray(out[0])))),
                      # the single-kernel loop setting in effect (XLA_FLAGS parsed to its
                      # end: every flag after a stray token was ignored before issue 21)
                      "small_call_in_compiled_text":
                          "small_call" in (compiled[name].as_text() or "")}  # fmt: skip
        print(f"{name}: trace {t_trace:.1f} s, compile+1st run {info[name]['compile_s']:.1f} s",
              flush=True)  # fmt: skip
    if a.get("core") is not None:
        os.sched_setaffinity(0, {int(a["core"])})
    print("READY", flush=True)
    walls = {k: [] for k in compiled}
    for line in sys.stdin:
        cmd = line.split()
        if cmd and cmd[0] == "GO":
            t = time.perf_counter()
            jax.block_until_ready(compiled[cmd[1]](params, command, f))
            walls[cmd[1]].append(time.perf_counter() - t)
            print(f"DONE {walls[cmd[1]][-1]:.6f}", flush=True)
        elif cmd and cmd[0] == "EXIT":
            break
    emit("tp", {"info": info, "walls": walls, "xla_flags": os.environ.get("XLA_FLAGS", ""),
                  "affinity": sorted(os.sched_getaffinity(0))})  # fmt: skip


def w_scipy(a: dict) -> None:
    os.sched_setaffinity(0, {int(a["core"])})
    import numpy as np  # noqa: F401
    from scipy.integrate import solve_ivp

    nm, nb, P, C = baseline_problem()
    y0 = nm.rest_state(P, C, mode="equilibrium")
    scale = nm.typical_scale()
    t = time.perf_counter()
    sol = solve_ivp(lambda t, y: nm.vector_field(t, y, P, C), (0.0, T_TP), y0, method="RK45",
                    rtol=1e-6, atol=1e-6 * scale)  # fmt: skip
    emit("scipy", {"wall_s": time.perf_counter() - t, "nfev": int(sol.nfev),
                     "status": int(sol.status)})  # fmt: skip

"""What `jax.grad` of a 2 s tracking loss w.r.t. the 20 `GRAD_KEYS` costs relative to the
forward, pinned (issue 21 target: <= 4x), and which adjoint settings change it.

The loss is `benchmarks/sections/gradients.py`'s: mean((l_p - l_c)^2) of `simulate(...,
t1=2, rate=1000, throw=False)` on the reference facility under the default sine command.
Every variant runs in a fresh process pinned to one core (`os.sched_setaffinity(0, {core})`,
default core 0), in the caller's environment (a user's by default: no XLA flags; an
`XLA_FLAGS` given to the parent is passed on and recorded per run, `xla_flags`):

- ``forward``: `jax.jit(loss)` (default options);
- ``grad:<label>``: `jax.jit(jax.grad(loss))` with `simulate(..., adjoint=..., max_steps=...)`:
  ``default`` `RecursiveCheckpointAdjoint()` (equinox then takes ~sqrt(2 max_steps) = 446
  checkpoints of the loop state for max_steps = 100,000), ``ckpt<N>``
  `RecursiveCheckpointAdjoint(checkpoints=N)`, ``ms<N>`` max_steps = checkpoints = N
  (equinox's no-recomputation path), ``backsolve`` `BacksolveAdjoint()`;
- ``jacfwd``: `jax.jit(jax.jacfwd(residuals))` with `diffrax.ForwardMode()` (20 tangents),
  the gradient then 2/n J^T r (one call gives the Jacobian and the residuals' gradient);
- ``fd``: central differences of the forward for 3 keys (relative step 1e-4 and 1e-5), at
  the loss's rtol 1e-6 and at rtol 1e-10 (the derivative of the exact solution).

Per variant: compile (first call less the median), wall and CPU time (`time.process_time`)
of `--repeats` calls, medians, the load average before and after; per gradient its relative
difference from the default gradient (all 20) and from the central differences (3 keys).

    python benchmarks/grad_cost.py [--variants forward,grad:default,...] [--repeats 5]
        [--core 0] [--out benchmarks/grad_cost.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

VARIANTS = ("forward", "grad:default", "grad:ckpt16", "grad:ckpt128", "grad:ckpt1024",
            "grad:ms2048", "grad:backsolve", "jacfwd", "fd")  # fmt: skip
FD_KEYS = ("hydraulics.beta_e", "servo.K_g", "table.m_T")
T1, RATE = 2.0, 1000.0


def child(variant: str, repeats: int, core: int) -> dict:
    os.sched_setaffinity(0, {core})
    os.environ.setdefault("JAX_ENABLE_X64", "1")
    import diffrax
    import jax
    import jax.numpy as jnp
    import numpy as np
    from _problem import GRAD_KEYS, grad_theta

    import ddts_jax as d

    params, command = d.load_params(), d.load_command()
    theta0, with_theta = grad_theta(d, params)

    variant, _, rate = variant.partition("@")  # "@<Hz>": another output rate
    rate = float(rate) if rate else RATE

    def residuals(theta, **kw):
        sol = d.simulate(with_theta(theta, params), command, T1, rate=rate, throw=False, **kw)
        return (sol.l_p - sol.l_c).reshape(-1)

    def loss(theta, **kw):
        return jnp.mean(residuals(theta, **kw) ** 2)

    kind, _, label = variant.partition(":")
    out = {"variant": variant, "rate": rate, "core": core,
           "affinity": sorted(os.sched_getaffinity(0)),
           "xla_flags": os.environ.get("XLA_FLAGS", "")}  # fmt: skip
    if kind == "fd":
        return {**out, **_fd(jax, jnp, np, loss, theta0, GRAD_KEYS)}
    if kind == "forward":
        fn = jax.jit(loss)
    elif kind == "jacfwd":
        jac = jax.jit(jax.jacfwd(lambda th: residuals(th, adjoint=diffrax.ForwardMode())))
        res = jax.jit(lambda th: residuals(th, adjoint=diffrax.ForwardMode()))

        def fn(th):  # the gradient of the loss from one Jacobian call (+ the residuals)
            return jac(th), res(th)
    else:
        kw = {}
        if label == "default":
            kw["adjoint"] = diffrax.RecursiveCheckpointAdjoint()
        elif label.startswith("ckpt"):
            kw["adjoint"] = diffrax.RecursiveCheckpointAdjoint(checkpoints=int(label[4:]))
        elif label.startswith("ms"):
            n = int(label[2:])
            kw.update(adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=n), max_steps=n)
        elif label == "backsolve":
            kw["adjoint"] = diffrax.BacksolveAdjoint()
        else:
            raise SystemExit(f"unknown variant {variant}")
        fn = jax.jit(jax.grad(lambda th: loss(th, **kw)))
    t = time.perf_counter()
    try:
        first = jax.block_until_ready(fn(theta0))
    except Exception as e:  # noqa: BLE001 - a variant diffrax refuses is a finding
        return {**out, "error": f"{type(e).__name__}: {str(e).splitlines()[0][:300]}"}
    t_first = time.perf_counter() - t
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(theta0))
        walls.append(time.perf_counter() - t)
        cpus.append(time.process_time() - c)
    out.update(first_call_s=t_first, wall_s=walls, cpu_s=cpus,
               wall_median_s=statistics.median(walls), cpu_median_s=statistics.median(cpus),
               compile_s=t_first - statistics.median(walls))  # fmt: skip
    if kind == "jacfwd":
        J, r = (np.asarray(x) for x in first)
        out["grad"] = (2.0 / r.size * (J.T @ r)).tolist()
    elif kind == "grad":
        out["grad"] = np.asarray(first).tolist()
    else:
        out["loss"] = float(first)
    return out


def _fd(jax, jnp, np, loss, theta0, keys):
    """Central differences of the loss for `FD_KEYS`, rtol 1e-6 (the loss's) and 1e-10."""
    res = {"fd_keys": list(FD_KEYS)}
    for rtol in (1e-6, 1e-10):
        f = jax.jit(lambda th, rtol=rtol: loss(th, rtol=rtol))
        for rel in (1e-4, 1e-5):
            g = []
            for key in FD_KEYS:
                i = keys.index(key)
                h = rel * float(theta0[i])
                e = jnp.zeros_like(theta0).at[i].set(h)
                g.append((float(f(theta0 + e)) - float(f(theta0 - e))) / (2 * h))
            res[f"fd_rtol{rtol:g}_rel{rel:g}"] = g
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variants", default=",".join(VARIANTS))
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--core", type=int, default=0)
    ap.add_argument("--out", type=Path, default=HERE / "grad_cost.json")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        print("RESULT " + json.dumps(child(a.child, a.repeats, a.core)), flush=True)
        return
    from _problem import GRAD_KEYS

    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    runs = {}
    for v in a.variants.split(","):
        env = {**os.environ, "JAX_ENABLE_X64": "1"}
        env["PYTHONPATH"] = str(HERE.parent) + os.pathsep + env.get("PYTHONPATH", "")
        load0, t = os.getloadavg(), time.perf_counter()
        p = subprocess.run([sys.executable, __file__, "--child", v, "--repeats", str(a.repeats),
                            "--core", str(a.core)], env=env, capture_output=True, text=True)
        line = [x for x in p.stdout.splitlines() if x.startswith("RESULT ")]
        r = json.loads(line[0][7:]) if line else {"variant": v, "error": p.stderr[-2000:]}
        r.update(load_before=load0, load_after=os.getloadavg(),
                 process_wall_s=time.perf_counter() - t)  # fmt: skip
        key, k = v, 2
        while key in runs:  # a variant measured again (e.g. the forward before and after)
            key, k = f"{v}#{k}", k + 1
        runs[key] = r
        a.out.write_text(json.dumps({"partial": True, "runs": runs}, indent=1))
        print(f"{v:16s} " + ("ERROR " + r["error"][-300:] if "error" in r else
              f"wall {r.get('wall_median_s', 0) * 1e3:8.1f} ms  cpu "
              f"{r.get('cpu_median_s', 0) * 1e3:8.1f} ms  compile {r.get('compile_s', 0):5.1f} s")
              + f"  load {load0[0]:.2f}", flush=True)  # fmt: skip
    res = {"started": started, "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
           "t1": T1, "rate": RATE, "keys": list(GRAD_KEYS), "repeats": a.repeats,
           "summary": summarize(runs, list(GRAD_KEYS)), "runs": runs}  # fmt: skip
    a.out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res["summary"], indent=1))
    print(f"wrote {a.out}")


def summarize(runs: dict, keys: list[str]) -> dict:
    """Ratios to the forward (wall and CPU medians) and each gradient's relative errors."""
    import numpy as np

    def forward_of(v):  # the forwards at the same output rate: medians over their runs
        name = "forward" + ("@" + rate_of(v) if rate_of(v) else "")
        rows = [r for k, r in runs.items() if k.partition("#")[0] == name and "cpu_median_s" in r]
        if not rows:
            return {}
        return {"wall_median_s": statistics.median(r["wall_median_s"] for r in rows),
                "cpu_median_s": statistics.median(r["cpu_median_s"] for r in rows)}

    def rate_of(v):
        return v.partition("#")[0].partition("@")[2]

    ref = np.asarray(runs.get("grad:default", {}).get("grad", []))
    fd = runs.get("fd", {})
    idx = [keys.index(k) for k in fd.get("fd_keys", [])]
    s = {}
    for v, r in runs.items():
        if "wall_median_s" not in r or v.startswith("forward"):
            continue
        row, fwd = {}, forward_of(v)
        if "wall_median_s" in fwd:
            row["over_forward_wall"] = r["wall_median_s"] / fwd["wall_median_s"]
            row["over_forward_cpu"] = r["cpu_median_s"] / fwd["cpu_median_s"]
        g = np.asarray(r.get("grad", [])) if not rate_of(v) else np.zeros(0)  # (other loss)
        if g.size and ref.size:
            row["rel_diff_vs_default_grad"] = float(np.linalg.norm(g - ref) / np.linalg.norm(ref))
        for name, vals in fd.items():
            if name.startswith("fd_rtol") and g.size:
                f = np.asarray(vals)
                row[f"max_rel_err_vs_{name}"] = float(np.max(np.abs(g[idx] - f) / np.abs(f)))
        s[v] = row
    for v, r in runs.items():
        if "error" in r:
            s[v] = {"error": r["error"][-500:]}
    if fd:
        s["fd"] = {k: v for k, v in fd.items() if k.startswith("fd_")}
    return s


if __name__ == "__main__":
    main()

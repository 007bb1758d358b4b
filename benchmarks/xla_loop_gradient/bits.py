"""The hypothesis of REPORT.md, checked: does the single-kernel loop flag change the bits of a
step between contexts (the forward loop against the step recomputed elsewhere)?

On the model's scaled vector field (ddts_jax's reference facility and sine command), diffrax's
`Tsit5().step` with the FSAL stage given:

- ``one step: plain vs vjp primal``: one jitted step against the primal of `jax.vjp` of it;
- ``50 steps: while_loop vs step by step``: 50 steps in one `lax.while_loop` against 50
  calls of the jitted single step (the forward pass of an adaptive solve runs its steps in a
  while loop; the checkpointed backward pass recomputes steps from checkpoints elsewhere);
- ``50 steps in fori_loop: plain vs vjp primal``.

Each in a fresh process without and with
`XLA_FLAGS=--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000`.
Writes bits.json here.

    python benchmarks/xla_loop_gradient/bits.py
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
FLAG = "--xla_backend_extra_options=xla_cpu_small_while_loop_byte_threshold=1000000000"


def child() -> dict:
    import diffrax
    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    import ddts_jax as d
    from ddts_jax.model._state import State
    from ddts_jax.model._vector_field import vector_field

    p, c = d.load_params(), d.load_command()
    scale = State.typical_scale().to_flat()

    def f(t, y):
        return vector_field(t, State.from_flat(y * scale), (p, c)).to_flat() / scale

    Y = d.initial_state(p, c, 0.0).to_flat() / scale
    term = diffrax.ODETerm(lambda t, y, args: f(t, y))

    def step(y):
        y1, err, _, _, _ = diffrax.Tsit5().step(term, 0.01, 0.012, y, None,
                                                (jnp.asarray(False), f(0.01, y)),
                                                made_jump=False)  # fmt: skip
        return y1, err

    def fori(y):
        return jax.lax.fori_loop(0, 50, lambda i, y: step(y)[0], y)

    def while_(y):
        return jax.lax.while_loop(lambda cy: cy[0] < 50, lambda cy: (cy[0] + 1, step(cy[1])[0]),
                                  (0, y))[1]  # fmt: skip

    def compare(a, b):
        a, b = jax.tree.leaves(a), jax.tree.leaves(b)
        return {"bit_identical": all(bool(jnp.array_equal(x, z)) for x, z in zip(a, b)),
                "max_abs_diff": max(float(jnp.max(jnp.abs(x - z))) for x, z in zip(a, b))}

    one = jax.jit(lambda y: step(y)[0])
    y = Y
    for _ in range(50):
        y = one(y)
    return {
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "one step: plain vs vjp primal": compare(jax.jit(step)(Y),
                                                 jax.jit(lambda y: jax.vjp(step, y)[0])(Y)),
        "50 steps: while_loop vs step by step": compare(jax.jit(while_)(Y), y),
        "50 steps in fori_loop: plain vs vjp primal": compare(
            jax.jit(fori)(Y), jax.jit(lambda y: jax.vjp(fori, y)[0])(Y)),
    }  # fmt: skip


def main() -> None:
    if sys.argv[1:] == ["--child"]:
        print("RESULT " + json.dumps(child()), flush=True)
        return
    out = {}
    for name, flags in (("no flag", ""), ("flag", FLAG)):
        env = {**os.environ, "XLA_FLAGS": flags}
        r = subprocess.run([sys.executable, __file__, "--child"], env=env, capture_output=True,
                           text=True, check=True)  # fmt: skip
        out[name] = json.loads([x for x in r.stdout.splitlines() if x.startswith("RESULT ")][0][7:])
        print(name, json.dumps(out[name], indent=1), flush=True)
    (HERE / "bits.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()

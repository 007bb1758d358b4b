"""Dwell programs keyed by structure (issue 20): what another frequency set costs, before
and after, in one process.

"Before" is the program `analysis/_dwell.py` had until this change, rebuilt here: one
`fixed_step_batch` whose end time, step, output grid and batch size are constants of the
trace (so every other question traces and compiles again).  "After" is the library's
`dwell_response` (engine "fixed"): the batch, the steps and the grid padded to buckets, the
step, the number of steps and the output tables traced (`solving/_fixed_padded.py`).

Two questions of the README's kind (`ddts freqresp --axis x_I --amplitude 0.001 --method
dwell`: 30 frequencies, friction band, 1 s settle, 4 periods of fmin, 20 samples per period
of fmax): A = 0.5 ... 50 Hz and B = `--fmin 0.4` (another end time, 11 s against 9 s:
11000 steps and samples against 9000, both padded to 16384; `--fmin 0.6`, 7667 steps, would
be the 8192 bucket, another program).  For
each engine and question: the first call's wall time, the vector-field traces it made and
the XLA compiles it ran (JAX's `backend_compile_duration` events); then `--repeats` warm
calls of A, the two engines interleaved (median and all); and the largest difference of
the responses, after against before (complex, and as dB / deg on the commanded axis), which
carries the accuracy of benchmarks/dwell_accuracy.json over to the padded program.

    python benchmarks/dwell_reuse.py [--repeats 3] [--out benchmarks/dwell_reuse.json]
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import statistics
import subprocess
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=HERE / "dwell_reuse.json")
    args = ap.parse_args()
    load0 = os.getloadavg()

    import jax

    jax.config.update("jax_enable_x64", True)
    import equinox as eqx
    import jax.monitoring as mon
    import jax.numpy as jnp
    import numpy as np

    import ddts_jax
    import ddts_jax.solving._fixed_batch as fb
    from ddts_jax.analysis import _dwell
    from ddts_jax.model._commands import ExternalLoad
    from ddts_jax.model._equilibrium import equilibrium
    from ddts_jax.solving._segments import sample_times

    counts = {"traces": 0, "compiles": 0}
    field = fb.vector_field

    def counting(*a):
        counts["traces"] += 1
        return field(*a)

    fb.vector_field = counting

    def listener(event, duration, **kw):
        if event == "/jax/core/compile/backend_compile_duration":
            counts["compiles"] += 1

    mon.register_event_duration_secs_listener(listener)
    params, command = ddts_jax.load_params(), ddts_jax.load_command()
    center = jnp.asarray(command.pose(0.0))
    k, amp, settle, periods, spp = 0, 1e-3, 1.0, 4, 20.0
    questions = {"A": np.geomspace(0.5, 50.0, 30), "B": np.geomspace(0.4, 50.0, 30)}
    before_programs: dict = {}

    def before(f):
        """The dwells as `_dwell.py` solved them before: t1, step, grid and B in the trace."""
        window = periods / float(f.min())
        t1, rate, dt = settle + window, spp * float(f.max()), _dwell.dwell_step(f)
        ts = sample_times(0.0, t1, rate)
        key = (f.size, t1, dt, rate)
        if key not in before_programs:
            @eqx.filter_jit
            def program(p, fr):
                B = fr.shape[0]
                ps = jax.tree.map(lambda x: jnp.broadcast_to(x, (B,) + jnp.shape(x)), p)
                cmds = _dwell.dwell_commands(center, k, amp, fr, ExternalLoad.none())
                y0, found = jax.vmap(equilibrium, in_axes=(0, 0, None))(ps, cmds, 0.0)
                r = fb.fixed_step_batch(ps, cmds, t1, dt, method="tsit5", y0=y0,
                                        batched_command=True, save_every=None, save_times=ts,
                                        channels=("pose",))  # fmt: skip
                return r.channels["pose"], r.status

            before_programs[key] = program
        p = jax.tree.map(lambda x: jnp.asarray(x) if eqx.is_array_like(x) else x, params)
        pose, status = before_programs[key](p, jnp.asarray(f))
        assert not np.any(np.asarray(status)), status
        return _dwell._fit_all(ts, np.asarray(pose), center, f, t1, window, periods, amp)

    def after(f):
        return _dwell.dwell_response(params, command, k, amp, f, settle=settle,
                                     periods=periods, samples_per_period=spp)  # fmt: skip

    engines = {"after": after, "before": before}

    def timed(engine, q):
        c0 = dict(counts)
        t = time.perf_counter()
        resp = engines[engine](questions[q])
        wall = time.perf_counter() - t
        return resp, {"engine": engine, "question": q, "wall_s": wall,
                      "vector_field_traces": counts["traces"] - c0["traces"],
                      "xla_compiles": counts["compiles"] - c0["compiles"]}  # fmt: skip

    first, responses = [], {}
    for engine in ("after", "before"):
        for q in ("A", "B"):
            responses[engine, q], row = timed(engine, q)
            first.append(row)
            print(json.dumps(row), flush=True)
    warm = {"after": [], "before": []}
    for _ in range(args.repeats):
        for engine in ("after", "before"):
            warm[engine].append(timed(engine, "A")[1]["wall_s"])
    print("warm A:", json.dumps(warm), flush=True)
    diffs = {}
    for q in questions:
        a, b = responses["after", q], responses["before", q]
        r = a[:, 0] / b[:, 0]
        diffs[q] = {"max_abs_complex_diff": float(np.abs(a - b).max()),
                    "max_abs_gain_diff_db": float(np.abs(20 * np.log10(np.abs(r))).max()),
                    "max_abs_phase_diff_deg": float(np.abs(np.degrees(np.angle(r))).max())}
    print("after vs before:", json.dumps(diffs), flush=True)
    result = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], cwd=HERE, capture_output=True,
                                 text=True).stdout.strip(),  # fmt: skip
        "cores": len(os.sched_getaffinity(0)),
        "load_average_start": load0,
        "load_average_end": os.getloadavg(),
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "case": "x_I, amplitude 1e-3 m, 30 frequencies, friction band, settle 1 s, "
                "4 periods of fmin, 20 samples per period of fmax; A: geomspace(0.5, 50), "
                "B: geomspace(0.4, 50)",
        "first_calls": first,
        "warm_A_s": warm,
        "warm_A_median_s": {e: statistics.median(v) for e, v in warm.items()},
        "warm_A_ratio_after_to_before": statistics.median(warm["after"])
        / statistics.median(warm["before"]),
        "after_vs_before": diffs,
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

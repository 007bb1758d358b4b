"""Sine dwells on the batched fixed-step engine against the adaptive solve (issue 20,
"Frequency response by dwells").

The README's case (`ddts freqresp --axis x_I --amplitude 0.001 --method both`: 30
frequencies log-spaced 0.5 ... 50 Hz, reference facility, friction band on, 1 s settling,
4 periods of fmin): the gains and phases of `frequency_response(..., method="dwell")` with
`engine="fixed"` at the default step (`_dwell.dwell_step`) and at the `--steps` given,
against `engine="adaptive"` (one adaptive `simulate` per frequency under `jax.vmap`, the
earlier method) at `--rtol` (default 1e-8, the earlier default; 1e-10 for a tighter one).
Per step: the largest |gain difference| (dB) and |phase difference| (deg) of the commanded
axis over the frequencies and where, and the largest complex difference of the five
cross-axes; the time of the first call of each solve and, for the fixed step, of a second
call (after its compile, in this process: the engine's own time plus the fit).

    python benchmarks/dwell_accuracy.py [--steps 0.002,0.0005] [--rtol 1e-8]

Writes benchmarks/dwell_accuracy.json (`--out`).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", default="0.002", help="extra fixed steps, s (comma-separated)")
    ap.add_argument("--rtol", type=float, default=1e-8, help="rtol of the adaptive reference")
    ap.add_argument("--out", type=Path, default=HERE / "dwell_accuracy.json")
    args = ap.parse_args()
    load0 = os.getloadavg()[0]

    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    import ddts_jax
    from ddts_jax.analysis import frequency_response
    from ddts_jax.analysis._dwell import dwell_step

    params, command = ddts_jax.load_params(), ddts_jax.load_command()
    f = np.geomspace(0.5, 50.0, 30)

    def run(again=True, **kw):
        t = time.perf_counter()
        b = frequency_response(params, command, "x_I", 1e-3, f, method="dwell", **kw)
        first = time.perf_counter() - t
        if not again:
            return b, first, None
        t = time.perf_counter()
        b = frequency_response(params, command, "x_I", 1e-3, f, method="dwell", **kw)
        return b, first, time.perf_counter() - t

    default = dwell_step(f)
    steps = [default] + [float(s) for s in args.steps.split(",") if s]
    fixed = {dt: run(engine="fixed", dt=dt) for dt in steps}
    ref, ref_first, _ = run(again=False, engine="adaptive", rtol=args.rtol)
    print(f"adaptive rtol {args.rtol:g}: one call {ref_first:.1f} s (compile included)",
          flush=True)  # fmt: skip
    rows = []
    for dt in steps:
        b, first, again = fixed[dt]
        ratio = b.response / ref.response
        d_gain = 20 * np.log10(np.abs(ratio[:, 0]))
        d_phase = np.degrees(np.angle(ratio[:, 0]))
        cross = np.abs(b.response[:, 1:] - ref.response[:, 1:])
        i, j = int(np.argmax(np.abs(d_gain))), int(np.argmax(np.abs(d_phase)))
        row = {
            "dt_s": dt, "default": dt == default, "first_call_s": first, "second_call_s": again,
            "max_abs_gain_diff_db": float(np.abs(d_gain).max()), "at_hz_gain": float(f[i]),
            "max_abs_phase_diff_deg": float(np.abs(d_phase).max()), "at_hz_phase": float(f[j]),
            "max_abs_cross_axis_diff": float(cross.max()),
            "gain_diff_db": d_gain.tolist(), "phase_diff_deg": d_phase.tolist(),
        }  # fmt: skip
        rows.append(row)
        print(f"fixed dt {dt * 1e3:g} ms: max |dgain| {row['max_abs_gain_diff_db']:.2e} dB at "
              f"{f[i]:.3g} Hz, max |dphase| {row['max_abs_phase_diff_deg']:.2e} deg at "
              f"{f[j]:.3g} Hz; first call {first:.1f} s, second {again:.2f} s",
              flush=True)  # fmt: skip
    result = {
        "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "commit": subprocess.run(["git", "rev-parse", "HEAD"], cwd=HERE, capture_output=True,
                                 text=True).stdout.strip(),  # fmt: skip
        "machine": platform.processor() or platform.machine(),
        "cores": len(os.sched_getaffinity(0)),
        "load_average_start": load0,
        "load_average_end": os.getloadavg()[0],
        "jax": jax.__version__,
        "case": "x_I, amplitude 1e-3 m, 30 frequencies geomspace(0.5, 50), friction band, "
                "settle 1 s, 4 periods of fmin, 20 samples per period of fmax",
        "frequency_hz": f.tolist(),
        "reference": {"engine": "adaptive", "rtol": args.rtol, "first_call_s": ref_first,
                      "gain_db": ref.gain_db[:, 0].tolist(),
                      "phase_deg": ref.phase_deg[:, 0].tolist()},  # fmt: skip
        "fixed": rows,
    }
    args.out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()

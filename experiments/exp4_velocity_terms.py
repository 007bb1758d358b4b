"""Experiment 4: the seed's velocity-terms claim (section 6.1), seed versus full mode.

The seed keeps only the table's m_T w x v and w x I_T w and says the neglected centrifugal and
coriolis terms stay below 0.01 g for expected table velocities.  `velocity_terms = "full"`
(model-notes 4.7) adds the exact Lagrangian terms.  For the reference facility and the reference
commands (embedded sine, tests/data/command_constant_velocity.toml) and the sine at 2x and 4x
its frequency, this script measures the table c.g. acceleration difference (udot[0:3] = vdot_T,
table axes, in g) between the modes two ways:

* same state: vdot_full(y) - vdot_seed(y) along the seed run (the neglected terms' direct
  effect on the acceleration, M^-1 extra);
* two runs: vdot of the full-mode run minus vdot of the seed-mode run at the same times
  (includes the closed loop's response to the extra terms).

Run: `python experiments/exp4_velocity_terms.py` (about 2-3 minutes on 2 CPU cores).
Writes experiments/out/exp4_velocity_terms.png, exp4_summary.md and
docs/images/velocity_terms.png.
"""

from __future__ import annotations

import os

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
import shutil
import time
from pathlib import Path

import equinox as eqx
import jax
import numpy as np
from matplotlib.figure import Figure

import ddts_jax
from ddts_jax.model._params import ModelOptions
from ddts_jax.model._vector_field import evaluate
from ddts_jax.plots import save_figure

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "experiments" / "out"
T1 = 4.0  # s: two periods of the reference sine
RATE = 500.0  # Hz output


def _with_terms(params, terms):
    return eqx.tree_at(lambda q: q.model, params,
                       ModelOptions(bending=params.model.bending, velocity_terms=terms,
                                    hp_form=params.model.hp_form))  # fmt: skip


def _vdot(params, command, sol):
    """vdot_T (table axes) at every sample of `sol`, m/s^2."""
    f = jax.jit(jax.vmap(lambda t, y: evaluate(t, y, params, command)[0].v_T))
    return np.asarray(f(sol.t, sol.state))


def _table_speed(sol):
    return (np.linalg.norm(np.asarray(sol.state.v_T), axis=1).max(),
            np.linalg.norm(np.asarray(sol.state.omega), axis=1).max())  # fmt: skip


def main() -> None:
    OUT.mkdir(exist_ok=True)
    t_start = time.time()
    seed = ddts_jax.load_params()
    full = _with_terms(seed, "full")
    g = float(seed.table.g)
    sine = ddts_jax.load_command()
    cases = {
        "sine (reference, 0.5 Hz)": sine,
        "constant velocity (reference)": ddts_jax.load_command(
            ROOT / "tests" / "data" / "command_constant_velocity.toml"),
        "sine x2 (1 Hz)": eqx.tree_at(lambda c: c.omega_c, sine, 2 * sine.omega_c),
        "sine x4 (2 Hz)": eqx.tree_at(lambda c: c.omega_c, sine, 4 * sine.omega_c),
    }
    results = {}
    for name, command in cases.items():
        s_seed = ddts_jax.simulate(seed, command, T1, rate=RATE)
        s_full = ddts_jax.simulate(full, command, T1, rate=RATE)
        assert int(s_seed.status) == 0 and int(s_full.status) == 0, name
        a_seed = _vdot(seed, command, s_seed)
        same_state = np.linalg.norm(_vdot(full, command, s_seed) - a_seed, axis=1) / g
        two_runs = np.linalg.norm(_vdot(full, command, s_full) - a_seed, axis=1) / g
        v_max, w_max = _table_speed(s_seed)
        pose_diff = np.abs(np.asarray(s_full.pose - s_seed.pose))
        results[name] = dict(t=np.asarray(s_seed.t), same=same_state, runs=two_runs,
                             a_max=np.linalg.norm(a_seed, axis=1).max() / g, v=v_max, w=w_max,
                             dpos=pose_diff[:, :3].max(), drot=pose_diff[:, 3:].max())  # fmt: skip
        r = results[name]
        print(f"{name}: same state {r['same'].max():.2e} g, two runs {r['runs'].max():.2e} g, "
              f"|v| {v_max:.3f} m/s, |w| {w_max:.3f} rad/s", flush=True)

    fig = Figure(figsize=(10, 7), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for ax, key, title in zip(axes, ("same", "runs"), (
            "same state: |vdot_full(y) - vdot_seed(y)| along the seed run (neglected terms)",
            "two runs: |vdot(full run) - vdot(seed run)|"), strict=True):  # fmt: skip
        for name, r in results.items():
            ax.semilogy(r["t"], np.maximum(r[key], 1e-12), label=name, lw=1)
        ax.axhline(0.01, color="k", ls="--", lw=1, label="seed's bound 0.01 g")
        ax.set_ylabel("acceleration difference (g)")
        ax.set_title(title, fontsize=10)
        ax.grid(True, which="major", alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower right")
    axes[1].set_xlabel("t (s)")
    fig.suptitle("Table c.g. acceleration: velocity_terms = \"full\" minus \"seed\" "
                 "(reference facility)")  # fmt: skip
    save_figure(fig, OUT / "exp4_velocity_terms.png")
    (ROOT / "docs" / "images").mkdir(exist_ok=True)
    shutil.copyfile(OUT / "exp4_velocity_terms.png", ROOT / "docs/images/velocity_terms.png")

    lines = ["# Experiment 4: the seed's velocity terms (section 6.1) versus the exact terms", "",
             "Reference facility (bending on, servo on, default solver rtol 1e-6), "
             f"{T1:.0f} s from the closed-loop initial state.  Table c.g. acceleration "
             "udot[0:3] = dv_T/dt (table axes) of `velocity_terms = \"full\"` minus "
             "`\"seed\"`, Euclidean norm, in g.  *Same state*: both vector fields at the seed "
             "run's states (the neglected terms' direct effect); *two runs*: the two "
             "simulations compared at the same times.", "",
             "| command | max same state (g) | max two runs (g) | two runs, t > 1 s (g) "
             "| max \\|vdot\\| (g) | max \\|v\\| (m/s) | max \\|w\\| (rad/s) "
             "| max pose diff (um / urad) |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for name, r in results.items():
        late = r["runs"][r["t"] > 1.0].max()
        lines.append(f"| {name} | {r['same'].max():.2e} | {r['runs'].max():.2e} | {late:.2e} | "
                     f"{r['a_max']:.3f} | {r['v']:.3f} | {r['w']:.3f} | "
                     f"{1e6 * r['dpos']:.2f} / {1e6 * r['drot']:.2f} |")  # fmt: skip
    worst = max(max(r["same"].max(), r["runs"].max()) for r in results.values())
    verdict = "holds" if worst < 0.01 else "does not hold"
    fast = results["sine x4 (2 Hz)"]
    v_bound = fast["v"] * np.sqrt(0.01 / fast["same"].max())  # quadratic in the speed
    lines += ["", f"Largest difference {worst:.2e} g: the seed's claim (< 0.01 g) {verdict} "
              "for these commands.  Figure: exp4_velocity_terms.png "
              "(docs/images/velocity_terms.png).", "",
              "The same-state difference grows roughly with the square of the table speed "
              f"(centrifugal and coriolis terms): 0.01 g would take a table speed of about "
              f"{v_bound:.1f} m/s for this motion pattern.  The two runs differ less once the "
              "start-up "
              "transient (the sine's command rate is not zero at t = 0) has died out: the servo "
              "makes the table follow the command, so the acceleration is set by the command "
              "and the extra terms show as slightly different leg forces instead; the floor "
              "near 1e-7 g is the integrator tolerance (rtol 1e-6).", "",
              f"Run time {time.time() - t_start:.0f} s."]  # fmt: skip
    (OUT / "exp4_summary.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()

"""Nonlinear sine dwells: all frequencies as one batch of the fixed-step batched engine.

`dwell_response` solves one dwell per frequency from the closed-loop equilibrium (`SineCommand`
of `amplitude` on one pose component about the centre pose, seed eq 15) and fits the
steady-state response of each pose component by least squares (`fit_sinusoid`: sin + cos +
offset + drift at the command frequency, over the whole periods of the window at the end).

The solve (`engine="fixed"`, the default) is one `fixed_step_batch` (Tsit5 at a fixed step)
of the B = len(frequency_hz) members at once, each with its own `SineCommand` (a batched
command), the pose saved from Tsit5's dense output on the shared output grid.  The step is
`dwell_step`: the smaller of

- the step of `STEP_TABLE` (`step_for_accuracy`) whose leg-length error over 10 s of the
  default sine command, relative to that command's largest amplitude (5 cm), stays below the
  gain accuracy `GAIN_ACCURACY_DB` (1e-3 dB = 1.15e-4 relative, with a margin of 2): the
  limit at low frequencies, and
- 1 / (`STEPS_PER_PERIOD` f_max): the step at the highest frequency.  Measured on the
  README's case (benchmarks/dwell_accuracy.py, benchmarks/dwell_accuracy.json) against the
  adaptive solve at rtol 1e-8: at 20 steps per period (1 ms) the differences stay below
  1e-3 dB and 0.01 deg at every frequency (largest at 50 Hz), at 10 (2 ms) they do not.
  The friction band (a steep force change at zero leg velocity) keeps the fixed step's
  error from falling as h^5 there.

One output grid serves every member (`fixed_step_batch` takes one `save_times`): the rate is
`samples_per_period` f_max for all, so the low-frequency dwells are sampled as densely as
the highest one (the fit only needs its window, and the cost is the dense-output
evaluation, small beside the six vector fields per step).

`engine="adaptive"` is the earlier solve, kept as a reference: one adaptive `simulate` per
frequency under `jax.vmap` (rtol from `options`), the same grid and fit.

A failed member (stroke limit, non-finite state, no equilibrium) raises `RuntimeError`
naming its frequency and the reason.

One compiled program per structure, not per question (issue 20): the frequencies, the step,
the number of steps and the output times are traced arguments (`solving/_fixed_padded.py`),
and only their padded sizes are baked into the trace: the batch is padded to `bucket(B,
MIN_MEMBERS)` members with copies of the last frequency, the steps to `bucket(n, MIN_STEPS)`
(the padded steps are skipped, not integrated) and the output grid to `bucket(T,
MIN_SAMPLES)` samples, all trimmed on the host.  So another --fmin/--fmax/--n, --settle or
samples per period of the same sizes (the README's 30 frequencies, 0.5-50 Hz, 1 s settle:
32 members, 16384 steps and samples) uses the same compiled program.  It is kept per
structure in the process and, with the CLI's compilation cache, exported to disk
(`ddts_jax.runtime._export.on_disk`): a later process loads it instead of tracing it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..model._commands import ExternalLoad, SineCommand
from ..solving._step_table import step_for_accuracy

#: the gain accuracy the default step is chosen for (module docs), dB
GAIN_ACCURACY_DB = 1e-3
#: the largest amplitude of the command `STEP_TABLE` was measured with (command_sine.toml), m
TABLE_AMPLITUDE = 0.05
#: fixed steps per period of the highest frequency (module docs)
STEPS_PER_PERIOD = 20
ENGINES = ("fixed", "adaptive")


def dwell_step(frequency_hz) -> float:
    """The fixed step (s) of the dwells at these frequencies (module docs)."""
    rel = 10.0 ** (GAIN_ACCURACY_DB / 20.0) - 1.0  # 1e-3 dB as a relative amplitude error
    low = step_for_accuracy(rel * TABLE_AMPLITUDE / 2.0)
    return min(low, 1.0 / (STEPS_PER_PERIOD * float(np.max(frequency_hz))))


def dwell_commands(center, k: int, amplitude: float, frequency_hz, external) -> SineCommand:
    """A batch of `SineCommand`s (leading axis = frequency) on pose component `k`."""
    f = jnp.asarray(frequency_hz, dtype=jnp.float64)
    n = f.shape[0]
    delta = jnp.zeros(6).at[k].set(amplitude)
    ext = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), external)
    return SineCommand(
        x0=jnp.broadcast_to(center, (n, 6)),
        delta=jnp.broadcast_to(delta, (n, 6)),
        omega_c=2.0 * jnp.pi * f,
        external=ext,
    )


def fit_sinusoid(t: np.ndarray, y: np.ndarray, f: float) -> np.ndarray:
    """Least-squares complex amplitude c of y(t) ~ Im(c e^{j 2 pi f t}) + offset + drift;
    y has shape (time, channels); returns (channels,) complex."""
    w = 2 * np.pi * f
    tc = t - t.mean()
    X = np.stack([np.sin(w * t), np.cos(w * t), np.ones_like(t), tc], axis=1)
    coef, *_ = np.linalg.lstsq(X, y, rcond=None)
    return coef[0] + 1j * coef[1]


def _fit_all(t, pose, center, f, t1, window, periods, amplitude):
    """Per frequency, the fit over the whole periods of `window` that end at t1."""
    out = np.zeros((f.size, 6), dtype=complex)
    for i, fi in enumerate(f):
        ti = t if t.ndim == 1 else t[i]
        n_per = max(periods, int(np.floor(window * fi)))
        sel = ti >= t1 - n_per / fi - 1e-12
        out[i] = fit_sinusoid(ti[sel], pose[i][sel] - np.asarray(center), fi) / amplitude
    return out


def _raise_failed(f, status) -> None:
    from ..solving._status import Status

    status = np.asarray(status)
    bad = np.flatnonzero(status != 0)
    if bad.size:
        i = int(bad[0])
        raise RuntimeError(f"dwell at {f[i]:g} Hz failed: {Status.text(status[i])}")


#: the smallest padded sizes of a dwell program's batch, steps and output grid (`_structure`)
MIN_MEMBERS, MIN_STEPS, MIN_SAMPLES = 4, 1024, 1024
#: compiled dwell programs of this process, by structure (`_structure`)
_PROGRAMS: dict = {}


def _structure(B: int, n: int, layout) -> tuple:
    """The key of the program serving B dwells of n steps: the padded sizes of the batch and
    the tables (steps, points per step, output slots) and whether t = 0 is an output."""
    return (B, n) + tuple(layout.theta.shape[1:]) + (layout.slots.size, layout.start)


def _program(structure: tuple):
    """fn(params, command, frequency_hz (B,), h, live_steps, layout) -> (pose (B, T, 6),
    status (B,)): the dwells of one `SineCommand` (its omega_c not used) at B frequencies,
    `live_steps` steps of h, the pose at the times of `layout` (`padded_points`).  Only
    `structure` (shapes) is baked into the trace: any frequencies, step and end time of that
    structure use the same compiled (and exported) program."""
    if structure in _PROGRAMS:
        return _PROGRAMS[structure]
    import equinox as eqx

    from ..model._equilibrium import equilibrium
    from ..runtime._export import on_disk
    from ..solving._fixed_padded import fixed_step_padded
    from ..solving._status import Status

    B = structure[0]

    def freqresp_dwells(params, command, frequency_hz, h, live_steps, layout):
        def each(x):
            return jnp.broadcast_to(x, (B,) + jnp.shape(x))

        ps = jax.tree.map(each, params)
        cmds = SineCommand(x0=each(command.x0), delta=each(command.delta),
                           omega_c=2.0 * jnp.pi * frequency_hz,
                           external=jax.tree.map(each, command.external))  # fmt: skip
        y0, found = jax.vmap(equilibrium, in_axes=(0, 0, None))(ps, cmds, 0.0)
        y0 = jax.tree.map(lambda x: jnp.where(found.reshape((-1,) + (1,) * (x.ndim - 1)), x,
                                              jnp.nan), y0)  # fmt: skip
        r = fixed_step_padded(ps, cmds, h, live_steps, layout, method="tsit5", y0=y0,
                              batched_command=True, channels=("pose",))  # fmt: skip
        status = jnp.where(found, r.status, Status.INVALID_PARAMS).astype(jnp.int32)
        return r.channels["pose"], status

    # the step, end time and grid are arguments; their shapes (the structure) the file key
    fn = on_disk(eqx.filter_jit(freqresp_dwells), "freqresp_dwells",
                 folder="ddts_analysis_exports", key=("freqresp_dwells",) + structure)  # fmt: skip
    _PROGRAMS[structure] = fn
    return fn


def _dwell_fixed(params, center, k, amplitude, f, t1, dt, rate):
    """The dwells on `_program`: the batch padded with copies of the last frequency, the steps
    and the grid to `bucket` sizes, all trimmed here (module docs)."""
    import equinox as eqx

    from ..solving._dense import padded_points, points
    from ..solving._segments import bucket, sample_times

    n = max(1, int(np.ceil(t1 / dt - 1e-9)))  # as fixed_step_batch: n steps of h <= dt to t1
    h = t1 / n
    ts = sample_times(0.0, t1, rate)
    m = bucket(points(ts, 0.0, h, n).m, 1)  # points per step, a power of two
    layout = padded_points(ts, 0.0, h, n, bucket(n, MIN_STEPS), bucket(ts.size, MIN_SAMPLES),
                           m=m)  # fmt: skip
    B = bucket(f.size, MIN_MEMBERS)
    fp = np.concatenate([f, np.full(B - f.size, f[-1])])
    delta = jnp.zeros(6).at[k].set(amplitude)
    base = SineCommand(x0=jnp.asarray(center), delta=delta, omega_c=jnp.asarray(0.0),
                       external=ExternalLoad.none())  # fmt: skip
    params = jax.tree.map(lambda x: jnp.asarray(x) if eqx.is_array_like(x) else x, params)
    fn = _program(_structure(B, layout.theta.shape[0], layout))
    pose, status = fn(params, base, jnp.asarray(fp, dtype=jnp.float64),
                      jnp.asarray(h, jnp.float64), jnp.asarray(n, jnp.int32),
                      layout._replace(**{a: jnp.asarray(getattr(layout, a)) for a in
                                         ("theta", "tau", "mask", "slots")}))  # fmt: skip
    return ts, np.asarray(pose)[: f.size, : ts.size], np.asarray(status)[: f.size]


def _dwell_adaptive(params, center, k, amplitude, f, t1, rate, options):
    from ..solving._simulate import simulate

    cmds = dwell_commands(center, k, amplitude, f, ExternalLoad.none())

    @jax.vmap
    def run(cmd):
        sol = simulate(params, cmd, t1, rate=rate, throw=False, options=options)
        return sol.t, sol.pose, sol.status

    t, pose, status = (np.asarray(a) for a in run(cmds))
    return t, pose, status


def dwell_response(params, command, k: int, amplitude: float, f, *, settle: float,
                   periods: int, samples_per_period: float, engine: str = "fixed",
                   dt: float | None = None, options=None) -> np.ndarray:  # fmt: skip
    """(len(f), 6) complex: pose component j / commanded amplitude on component `k`, at each
    frequency of `f` (module docs).  `dt`: the fixed step (default `dwell_step(f)`);
    `options`: the `SolverOptions` of `engine="adaptive"`."""
    if engine not in ENGINES:
        raise ValueError(f"unknown dwell engine {engine!r}; use one of {', '.join(ENGINES)}")
    center = jnp.asarray(command.pose(0.0))
    window = periods / float(f.min())
    t1 = float(settle + window)
    rate = float(samples_per_period * float(f.max()))
    if engine == "fixed":
        step = dwell_step(f) if dt is None else float(dt)
        t, pose, status = _dwell_fixed(params, center, k, amplitude, f, t1, step, rate)
    else:
        t, pose, status = _dwell_adaptive(params, center, k, amplitude, f, t1, rate, options)
    _raise_failed(f, status)
    return _fit_all(t, pose, center, f, t1, window, periods, amplitude)

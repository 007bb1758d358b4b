"""The solving layer: solver options and status, `simulate`, `simulate_batch`,
`fixed_step_batch` and its Runge-Kutta core, segments, the step table, the streaming metrics
and output channels.

Modules (private; the public names are re-exported from `ddts_jax`):

- `_batch`: `simulate_batch`: many parameter sets as one system with one shared step size.
- `_channels`: The output channels of the model and the stroke margin: one definition each.
- `_dense`: Output times laid out per fixed step, for the dense output of `fixed_step_batch`
  (`metric_times`, `save_times`): each time in [t0, t0 + n h] is ...
- `_fast_field`: The vector field as the solvers see it: a flat, scaled state and a field
  run as its own XLA computation. Two performance devices, kept here so ...
- `_fixed_batch`: `fixed_step_batch`: a lean fixed-step integrator for batches of
  facilities.
- `_metrics`: Streaming metrics: one definition of each, updated per saved sample.
- `_options`: `SolverOptions`: how every solve of ddts_jax integrates (one Module, one
  builder).
- `_outputs`: What a `Solution` means for the facility: absolute chamber pressures,
  pressure-range and stroke-failure diagnostics (host side, NumPy; for ...
- `_param_axes`: Which leaves of a batch of `Params` carry the batch axis
  (`fixed_step_batch(param_axes=...)`).
- `_rk`: One explicit Runge-Kutta step for the fixed-step loops (`fixed_step_batch`, plain
  and dense output), with every coefficient taken from diffrax's ...
- `_segments`: Output grids in a few padded sizes, and solves cut into segments for a
  progress bar.
- `_simulate`: `simulate`: integrate the model with diffrax and return a `Solution`.
- `_status`: `Status`: the one enumeration of how a simulation ended (like
  `diffrax.RESULTS`).
- `_step_table`: The measured fixed-step table: which step of `fixed_step_batch` keeps the
  leg lengths within a given error. Plain Python (no JAX), so that the ...
"""

from __future__ import annotations

from .._lazy import lazy_names

#: name -> module: what the command line (and other subpackages) use, imported on first use
#: (no JAX at import: the command line reads the parameter schema before JAX starts)
_EXPORTS: dict[str, str] = {
    "format_pressure_excursions": "_outputs",
    "format_stroke_failure": "_outputs",
    "pressure_excursions": "_outputs",
    "step_for_accuracy": "_step_table",
    "stroke_failure": "_outputs",
    "supply_pressure": "_outputs",
}


__getattr__, __dir__ = lazy_names(__name__, globals(), _EXPORTS)

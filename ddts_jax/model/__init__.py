"""The model: parameters and their schema, the state, commands and test signals, kinematics,
actuator, servo, dynamics, full terms, equilibrium and the vector field (seed sections 3-6).

Modules (private; the public names are re-exported from `ddts_jax`):

- `_actuator`: Actuator properties, hydraulics and forces (seed section 5, eqs 30-43).
- `_commands`: Table motion commands (seed section 3) and the external load.
- `_dynamics`: Equations of motion M(q) udot = C (seed section 6, eqs 44-110).
- `_equilibrium`: The closed-loop static equilibrium used as initial state (model-notes
  4.8).
- `_full_terms`: The velocity terms the seed drops: `velocity_terms = "full"` (model-notes
  4.7).
- `_kinematics`: Coordinates and transforms (seed eqs 1-14, 17-21, 111-114).
- `_linalg`: Small dense linear algebra written as elementwise arithmetic.
- `_params`: Facility parameters: one equinox Module per section of the parameter file.
- `_schema`: The parameter- and command-file schema: every key with its unit and meaning,
  and the checks of a file's values. Plain Python and NumPy only (no ...
- `_servo`: Servo electronics (seed section 4, eqs 22-29), one function per element.
- `_signal_schema`: The keys and checks of the test-signal command types (`chirp`,
  `multisine`, `random`).
- `_signals`: Test-signal commands: linear and logarithmic chirps, multisines, band-limited
  random.
- `_state`: The State pytree and its flat 90-vector interchange layout (model-notes section
  1).
- `_vector_field`: The whole right-hand side dy/dt = f(t, y, (params, command)), assembled
  from the pieces.
"""

from __future__ import annotations

from .._lazy import lazy_names

#: name -> module: what the command line (and other subpackages) use, imported on first use
#: (no JAX at import: the command line reads the parameter schema before JAX starts)
_EXPORTS: dict[str, str] = {
    "COMMAND_KEYS": "_schema",
    "EXTERNAL_KEYS": "_schema",
    "Key": "_schema",
    "MODEL_KEYS": "_schema",
    "NUMERIC_KEYS": "_schema",
    "OPTIONAL_KEYS": "_schema",
    "TableCommand": "_commands",
    "check_command_file": "_schema",
    "check_params_file": "_schema",
    "did_you_mean": "_schema",
    "read_toml": "_schema",
    "split_key": "_schema",
}


__getattr__, __dir__ = lazy_names(__name__, globals(), _EXPORTS)

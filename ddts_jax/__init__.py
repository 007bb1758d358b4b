"""ddts_jax: a differentiable, vectorised JAX simulator of the 1974 NASA/Boeing Dynamic
Docking Test System (DDTS) active table (NASA-CR-140288).

The model needs double precision (pressures ~1e6 Pa next to lengths ~1e-6 m).  Importing
ddts_jax changes no global setting: turn on JAX's 64-bit mode yourself, before creating any
array::

    import jax
    jax.config.update("jax_enable_x64", True)
    import ddts_jax as ddts

Loading parameters or commands without it raises an error that says so.  (The `ddts`
command line turns it on for its own process.)

The public names below are imported on first use (PEP 562), so `import ddts_jax` is cheap
and the heavy parts (sweeps, identification, analysis, Parquet, plotting) load only when a
program uses them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._lazy import lazy_names

__version__ = "0.1.0"

#: public name -> (module, attribute)
_EXPORTS: dict[str, tuple[str, str]] = {
    "AbstractCommand": (".model._commands", "AbstractCommand"),
    "ConstantVelocityCommand": (".model._commands", "ConstantVelocityCommand"),
    "ExternalLoad": (".model._commands", "ExternalLoad"),
    "POSE_NAMES": (".model._schema", "POSE_NAMES"),
    "SineCommand": (".model._commands", "SineCommand"),
    "StaticCommand": (".model._commands", "StaticCommand"),
    "TableCommand": (".model._commands", "TableCommand"),
    "initial_state": (".model._equilibrium", "initial_state"),
    "InputError": ("._errors", "InputError"),
    "ParameterError": ("._errors", "ParameterError"),
    "SimulationError": ("._errors", "SimulationError"),
    "actuator_lengths": (".model._kinematics", "actuator_lengths"),
    "Params": (".model._params", "Params"),
    "get_value": (".model._params", "get_value"),
    "numeric_keys": (".model._schema", "numeric_keys"),
    "set_value": (".model._params", "set_value"),
    "validate_params": (".model._params", "validate_params"),
    "Solution": (".solving._simulate", "Solution"),
    "SolverOptions": (".solving._options", "SolverOptions"),
    "Status": (".solving._status", "Status"),
    "enable_compilation_cache": (".runtime._cache", "enable_compilation_cache"),
    "SINGLE_KERNEL_LOOPS": (".runtime._workers", "SINGLE_KERNEL_LOOPS"),
    "simulate": (".solving._simulate", "simulate"),
    "simulate_batch": (".solving._batch", "simulate_batch"),
    "fixed_step_batch": (".solving._fixed_batch", "fixed_step_batch"),
    "step_for_accuracy": (".solving._fixed_batch", "step_for_accuracy"),
    "State": (".model._state", "State"),
    "vector_field": (".model._vector_field", "vector_field"),
    "load_command": (".io", "load_command"),
    "load_params": (".io", "load_params"),
    "save_command": (".io", "save_command"),
    "save_params": (".io", "save_params"),
    "SweepSpec": (".sweep", "SweepSpec"),
    "run_sweep": (".sweep", "run_sweep"),
    "frequency_response": (".analysis", "frequency_response"),
    "linearize": (".analysis", "linearize"),
    "modes": (".analysis", "modes"),
    "workspace": (".analysis", "workspace"),
    # the fitting function is `identify_parameters`, so that `ddts_jax.identify` stays the
    # subpackage
    "IdentifyResult": (".identify", "IdentifyResult"),
    "identify_parameters": (".identify", "identify"),
    "load_log": (".identify", "load_log"),
}

#: subpackages and modules reachable as attributes (`ddts_jax.sweep.summary`, ...)
_SUBMODULES = ("analysis", "cli", "drive", "identify", "io", "plots", "sweep")

__all__ = sorted(_EXPORTS)


__getattr__, __dir__ = lazy_names(__name__, globals(), _EXPORTS, _SUBMODULES)


if TYPE_CHECKING:  # for type checkers and IDEs: the same names, imported eagerly
    from ._errors import InputError as InputError
    from ._errors import ParameterError as ParameterError
    from ._errors import SimulationError as SimulationError
    from .analysis import frequency_response as frequency_response
    from .analysis import linearize as linearize
    from .analysis import modes as modes
    from .analysis import workspace as workspace
    from .identify import IdentifyResult as IdentifyResult
    from .identify import identify as identify_parameters  # noqa: F401
    from .identify import load_log as load_log
    from .io import load_command as load_command
    from .io import load_params as load_params
    from .io import save_command as save_command
    from .io import save_params as save_params
    from .model._commands import AbstractCommand as AbstractCommand
    from .model._commands import ConstantVelocityCommand as ConstantVelocityCommand
    from .model._commands import ExternalLoad as ExternalLoad
    from .model._commands import SineCommand as SineCommand
    from .model._commands import StaticCommand as StaticCommand
    from .model._commands import TableCommand as TableCommand
    from .model._equilibrium import initial_state as initial_state
    from .model._kinematics import actuator_lengths as actuator_lengths
    from .model._params import Params as Params
    from .model._params import get_value as get_value
    from .model._params import set_value as set_value
    from .model._params import validate_params as validate_params
    from .model._schema import POSE_NAMES as POSE_NAMES
    from .model._schema import numeric_keys as numeric_keys
    from .model._state import State as State
    from .model._vector_field import vector_field as vector_field
    from .solving._batch import simulate_batch as simulate_batch
    from .solving._simulate import Solution as Solution
    from .solving._simulate import simulate as simulate
    from .sweep import SweepSpec as SweepSpec
    from .sweep import run_sweep as run_sweep

"""ddts_jax: a differentiable, vectorised JAX simulator of the 1974 NASA/Boeing Dynamic
Docking Test System (DDTS) active table (NASA-CR-140288).

The model needs double precision (pressures ~1e6 Pa next to lengths ~1e-6 m), so importing
ddts_jax turns on JAX's 64-bit mode (`jax_enable_x64`); every array it creates is float64.
"""

import jax as _jax

_jax.config.update("jax_enable_x64", True)

from ._commands import (  # noqa: E402
    AbstractCommand as AbstractCommand,
    ConstantVelocityCommand as ConstantVelocityCommand,
    ExternalLoad as ExternalLoad,
    POSE_NAMES as POSE_NAMES,
    SineCommand as SineCommand,
    StaticCommand as StaticCommand,
    TableCommand as TableCommand,
)
from ._equilibrium import initial_state as initial_state  # noqa: E402
from ._errors import (  # noqa: E402
    InputError as InputError,
    ParameterError as ParameterError,
    SimulationError as SimulationError,
)
from ._kinematics import actuator_lengths as actuator_lengths  # noqa: E402
from ._params import (  # noqa: E402
    Params as Params,
    get_value as get_value,
    numeric_keys as numeric_keys,
    set_value as set_value,
    validate_params as validate_params,
)
from ._simulate import Solution as Solution, simulate as simulate  # noqa: E402
from ._batch import simulate_batch as simulate_batch  # noqa: E402
from ._state import State as State  # noqa: E402
from ._vector_field import vector_field as vector_field  # noqa: E402
from .io import (  # noqa: E402
    load_command as load_command,
    load_params as load_params,
    save_command as save_command,
    save_params as save_params,
)
from .sweep import SweepSpec as SweepSpec, run_sweep as run_sweep  # noqa: E402
from .analysis import (  # noqa: E402
    frequency_response as frequency_response,
    linearize as linearize,
    modes as modes,
    workspace as workspace,
)
# (the fitting function is re-exported as `identify_parameters`, so that `ddts_jax.identify`
# stays the subpackage)
from .identify import (  # noqa: E402
    IdentifyResult as IdentifyResult,
    identify as identify_parameters,  # noqa: F401
    load_log as load_log,
)

__version__ = "0.1.0"

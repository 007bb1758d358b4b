"""Analyses of the DDTS table: linearisation and modes, frequency response, workspace.

Built on the model core (`vector_field`, `initial_state`, `simulate`); host-side NumPy/SciPy
for eigenvalues and fits, JAX for the exact Jacobians and the vmapped sine dwells.
"""

from ._freqresp import (
    BODE_AXES as BODE_AXES,
    Bode as Bode,
    bandwidth as bandwidth,
    bandwidth_text as bandwidth_text,
    frequency_response as frequency_response,
    linear_bandwidth as linear_bandwidth,
)
from ._linearize import (
    LinearModel as LinearModel,
    frozen_states as frozen_states,
    linearize as linearize,
    state_names as state_names,
)
from ._modes import (
    GROUP_DESCRIPTIONS as GROUP_DESCRIPTIONS,
    MODE_COLUMNS as MODE_COLUMNS,
    MODE_UNITS as MODE_UNITS,
    Mode as Mode,
    format_modes_table as format_modes_table,
    is_table_resonance as is_table_resonance,
    modes as modes,
    oil_column_modes as oil_column_modes,
    open_loop as open_loop,
    table_modes as table_modes,
)
from ._workspace import Workspace as Workspace, workspace as workspace

"""Analyses of the DDTS table: linearisation and modes, frequency response, workspace.

Built on the model core (`vector_field`, `initial_state`, `simulate`); host-side NumPy/SciPy
for eigenvalues and fits, JAX for the exact Jacobians and the vmapped sine dwells.
"""

from ._freqresp import BODE_AXES as BODE_AXES
from ._freqresp import Bode as Bode
from ._freqresp import bandwidth as bandwidth
from ._freqresp import bandwidth_text as bandwidth_text
from ._freqresp import frequency_response as frequency_response
from ._freqresp import linear_bandwidth as linear_bandwidth
from ._frf_logs import FRFEstimate as FRFEstimate
from ._frf_logs import frf_from_logs as frf_from_logs
from ._frf_logs import model_frf as model_frf
from ._frf_logs import read_frf as read_frf
from ._linearize import LinearModel as LinearModel
from ._linearize import frozen_states as frozen_states
from ._linearize import linearize as linearize
from ._linearize import state_names as state_names
from ._margins import LoopMargin as LoopMargin
from ._margins import ValveLoops as ValveLoops
from ._margins import loop_margins as loop_margins
from ._margins import valve_loops as valve_loops
from ._modes import GROUP_DESCRIPTIONS as GROUP_DESCRIPTIONS
from ._modes import MODE_COLUMNS as MODE_COLUMNS
from ._modes import MODE_UNITS as MODE_UNITS
from ._modes import Mode as Mode
from ._modes import format_modes_table as format_modes_table
from ._modes import is_table_resonance as is_table_resonance
from ._modes import modes as modes
from ._modes import oil_column_modes as oil_column_modes
from ._modes import open_loop as open_loop
from ._modes import table_modes as table_modes
from ._workspace import Workspace as Workspace
from ._workspace import workspace as workspace

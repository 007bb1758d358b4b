"""Analyses of the DDTS table: linearisation and modes, frequency response (model and from
logs), loop margins, workspace.

Built on the model core (`vector_field`, `initial_state`, `simulate`); host-side NumPy/SciPy
for eigenvalues and fits, JAX for the exact Jacobians and the vmapped sine dwells.  The
figures (`plot_*`, matplotlib) are imported on first use.
"""

import importlib as _importlib

from ._freqresp import BODE_AXES as BODE_AXES
from ._freqresp import Bode as Bode
from ._freqresp import bandwidth as bandwidth
from ._freqresp import bandwidth_text as bandwidth_text
from ._freqresp import dense_grid as dense_grid
from ._freqresp import frequency_response as frequency_response
from ._freqresp import linear_bandwidth as linear_bandwidth
from ._frf_logs import FRF_COLUMNS as FRF_COLUMNS
from ._frf_logs import FRFEstimate as FRFEstimate
from ._frf_logs import centre_pose as centre_pose
from ._frf_logs import compare_with_model as compare_with_model
from ._frf_logs import frf_from_logs as frf_from_logs
from ._frf_logs import frf_rows as frf_rows
from ._frf_logs import model_frf as model_frf
from ._frf_logs import read_frf as read_frf
from ._frf_logs import select_excited as select_excited
from ._linearize import LinearModel as LinearModel
from ._linearize import frozen_states as frozen_states
from ._linearize import linearize as linearize
from ._linearize import state_names as state_names
from ._linearize import commanded_stroke_violation as commanded_stroke_violation
from ._linearize import stroke_violation as stroke_violation
from ._linearize import without_friction_band as without_friction_band
from ._margins import MARGIN_COLUMNS as MARGIN_COLUMNS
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
from ._workspace import slice_poses as slice_poses
from ._workspace import workspace as workspace

#: figures, imported on first use (matplotlib)
_PLOTS = {"plot_bode": "._plots", "plot_modes": "._plots", "plot_workspace": "._plots",
          "plot_frf": "._rig_plots", "plot_margins": "._rig_plots"}  # fmt: skip


def __getattr__(name: str):
    if name in _PLOTS:
        return getattr(_importlib.import_module(_PLOTS[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted([*globals(), *_PLOTS])

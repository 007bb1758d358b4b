"""Parameter identification from recorded test logs (`ddts identify`).

Read a log (`load_log`: CSV, Parquet, HDF5, MATLAB, and with the `logs` extra ASAM MDF4 and
NI TDMS), resample it onto a uniform grid with missing samples masked, and fit chosen
parameters so that the simulation reproduces the measured channels (`identify`:
Levenberg-Marquardt with forward-mode Jacobians through the solve, or Adam), with standard
errors, 95 % intervals and correlations from the Gauss-Newton covariance; the report
(`format_report`, `fitted_values`, `write_fitted_toml`) and its figure (`plot_fit`,
matplotlib, imported on first use).  See docs/identify.md.
"""

import importlib as _importlib

from ._failures import FitError as FitError
from ._fit import IdentifyResult as IdentifyResult
from ._fit import identify as identify
from ._logs import CHANNEL_GROUPS as CHANNEL_GROUPS
from ._logs import Log as Log
from ._logs import estimate_sigma as estimate_sigma
from ._logs import load_log as load_log
from ._logs import parse_channel_map as parse_channel_map
from ._loss import Problem as Problem
from ._loss import build_problem as build_problem
from ._loss import residuals_and_jacobian as residuals_and_jacobian
from ._loss import residuals_plain as residuals_plain
from ._report import fitted_values as fitted_values
from ._report import format_report as format_report
from ._report import write_fitted_toml as write_fitted_toml


def __getattr__(name: str):
    if name == "plot_fit":  # matplotlib: on first use
        return _importlib.import_module("._plot", __name__).plot_fit
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

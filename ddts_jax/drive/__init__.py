"""Drive iteration: the command that makes the DDTS table reproduce a target motion.

`iterate(params, target, t1)` returns a `DriveResult` whose `drive` is a `TableCommand`
(save it with `DriveResult.save` or `ddts_jax.save_command`).  Two methods: the classic FRF
update with the regularised inverse of the linearised closed loop, and Gauss-Newton on the
nonlinear model (batched forward-mode autodiff through the solve) in an FRF-preconditioned
subspace.  Every trial is read through its `Status` (`solution_failure`); the facility
limits (`DriveLimits`) are enforced locally in time (the target limited in windows where it
exceeds one, a candidate's step reduced there); `robustness` replays a drive on perturbed
facilities.  On a rig: `iterate(..., frf=FILE)` uses a measured FRF, and `step` computes
the next drive from the response a rig recorded (play, record, step).  See docs/drive.md.
"""

from ._frf import FRFInverse as FRFInverse
from ._frf import closed_loop_frf as closed_loop_frf
from ._frf import frequencies as frequencies
from ._frf import frf_inverse as frf_inverse
from ._frf import regularised_inverse as regularised_inverse
from ._grid import SplineMap as SplineMap
from ._grid import axes_indices as axes_indices
from ._grid import error_weights as error_weights
from ._grid import knot_grid as knot_grid
from ._iterate import METHODS as METHODS
from ._iterate import DriveResult as DriveResult
from ._iterate import iterate as iterate
from ._iterate import peak_error as peak_error
from ._limits import LIMIT_NAMES as LIMIT_NAMES
from ._limits import DriveLimits as DriveLimits
from ._limits import Failure as Failure
from ._limits import LimitViolation as LimitViolation
from ._limits import check_kinematics as check_kinematics
from ._limits import check_response as check_response
from ._limits import kinematic_limits as kinematic_limits
from ._limits import response_limits as response_limits
from ._limits import solution_failure as solution_failure
from ._result import format_errors as format_errors
from ._result import split_errors as split_errors
from ._rig import LOW_HZ as LOW_HZ
from ._rig import StepResult as StepResult
from ._rig import measured_frf as measured_frf
from ._rig import step as step
from ._robust import ROBUST_KEYS as ROBUST_KEYS
from ._robust import ROBUST_REL as ROBUST_REL
from ._robust import perturbed_facilities as perturbed_facilities
from ._robustness import robustness as robustness
from ._targets import docking_target as docking_target


def plot_drive(result, *, title=None):
    """The drive-iteration figure of a `DriveResult` (`_plot.plot_drive`; matplotlib is
    imported only when a figure is made)."""
    from ._plot import plot_drive as _plot_drive

    return _plot_drive(result, title=title)

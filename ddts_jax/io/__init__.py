"""Files in and out (host side, no jit): TOML parameters and commands, result tables."""

from ._atomic import atomic_write as atomic_write
from ._atomic import atomic_write_bytes as atomic_write_bytes
from ._results import RESULT_COLUMNS as RESULT_COLUMNS
from ._results import RESULT_FORMATS as RESULT_FORMATS
from ._results import read_results as read_results
from ._results import result_format as result_format
from ._results import results_table as results_table
from ._results import save_results as save_results
from ._results import write_table as write_table
from ._toml import command_from_dict as command_from_dict
from ._toml import command_to_dict as command_to_dict
from ._toml import load_command as load_command
from ._toml import load_params as load_params
from ._toml import read_pose_table as read_pose_table
from ._toml import save_command as save_command
from ._toml import save_params as save_params

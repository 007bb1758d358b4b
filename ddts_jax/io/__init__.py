"""Files in and out (host side, no jit): TOML parameters and commands, result tables."""

from ._atomic import atomic_write as atomic_write, atomic_write_bytes as atomic_write_bytes
from ._toml import (
    command_from_dict as command_from_dict,
    command_to_dict as command_to_dict,
    load_command as load_command,
    load_params as load_params,
    read_pose_table as read_pose_table,
    save_command as save_command,
    save_params as save_params,
)
from ._results import (
    RESULT_COLUMNS as RESULT_COLUMNS,
    RESULT_FORMATS as RESULT_FORMATS,
    read_results as read_results,
    result_format as result_format,
    results_table as results_table,
    save_results as save_results,
    write_table as write_table,
)

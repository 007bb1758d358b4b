"""Files in and out (host side, no jit): TOML parameters and commands, result tables."""

from ._toml import (
    atomic_write_bytes as atomic_write_bytes,
    command_from_dict as command_from_dict,
    command_to_dict as command_to_dict,
    load_command as load_command,
    load_params as load_params,
    read_pose_table as read_pose_table,
    save_command as save_command,
    save_params as save_params,
)

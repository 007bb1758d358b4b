"""`python -m ddts_jax`: the `ddts` command line."""

from .cli import console_main

console_main()

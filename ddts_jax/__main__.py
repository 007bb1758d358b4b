"""`python -m ddts_jax`: the `ddts` command line."""

import sys

from .cli import main

sys.exit(main())

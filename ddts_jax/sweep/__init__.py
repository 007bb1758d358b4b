"""Monte-Carlo parameter sweeps: vmapped chunks, bounded memory, resumable, local or Dask.

`SweepSpec` says what is varied and how; `run_sweep(spec, out)` runs it and returns the rows
(a pyarrow Table).  See docs/sweep.md.
"""

from ._chunk import ChunkRunner as ChunkRunner
from ._run import run_sweep as run_sweep, summary as summary
from ._spec import (
    BUILTIN_METRICS as BUILTIN_METRICS,
    HISTORY_CHANNELS as HISTORY_CHANNELS,
    SMOOTH_METRICS as SMOOTH_METRICS,
    Distribution as Distribution,
    SweepError as SweepError,
    SweepSpec as SweepSpec,
    parse_distribution as parse_distribution,
)

"""Monte-Carlo parameter sweeps: vmapped chunks, bounded memory, resumable, local or Dask.

`SweepSpec` says what is varied and how; `run_sweep(spec, out)` runs it and returns the rows
(a pyarrow Table); `PartStore` is the folder of finished chunks a sweep resumes from;
`plot_sweep` (matplotlib, imported on first use) draws the rows; `Metric` is the streaming
form of a user metric (init / update per `Sample` / finish: every solver mode).  See
docs/sweep.md.
"""

import importlib as _importlib

from .._metrics import Metric as Metric, Sample as Sample
from ._chunk import ChunkRunner as ChunkRunner
from ._margin_metrics import MARGIN_METRICS as MARGIN_METRICS
from ._store import PartStore as PartStore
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


def __getattr__(name: str):
    if name == "plot_sweep":  # matplotlib: on first use
        return _importlib.import_module("._plots", __name__).plot_sweep
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

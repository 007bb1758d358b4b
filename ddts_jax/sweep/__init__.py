"""Monte-Carlo parameter sweeps: vmapped chunks, bounded memory, resumable, local or Dask.

`SweepSpec` says what is varied and how; `run_sweep(spec, out)` runs it and returns the rows
(a pyarrow Table); `PartStore` is the folder of finished chunks a sweep resumes from;
`plot_sweep` (matplotlib, imported on first use) draws the rows; `Metric` is the streaming
form of a user metric (init / update per `Sample` / finish: every solver mode).  See
docs/sweep.md.
"""

import importlib as _importlib

from ..solving._metrics import Metric as Metric
from ..solving._metrics import Sample as Sample
from ._chunk import ChunkRunner as ChunkRunner
from ._margin_metrics import MARGIN_METRICS as MARGIN_METRICS
from ._run import run_sweep as run_sweep
from ._run import summary as summary
from ._spec import BUILTIN_METRICS as BUILTIN_METRICS
from ._spec import HISTORY_CHANNELS as HISTORY_CHANNELS
from ._spec import SMOOTH_METRICS as SMOOTH_METRICS
from ._spec import Distribution as Distribution
from ._spec import SweepError as SweepError
from ._spec import SweepSpec as SweepSpec
from ._spec import parse_distribution as parse_distribution
from ._store import PartStore as PartStore


def __getattr__(name: str):
    if name == "plot_sweep":  # matplotlib: on first use
        return _importlib.import_module("._plots", __name__).plot_sweep
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

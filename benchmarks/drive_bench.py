"""Drive-iteration targets (issue 14): runs experiments/exp5_drive_iteration.py and writes
benchmarks/drive_results.json (improvement factors, replay error, robustness, wall time of
the default case against one 10 s simulate in the same process)."""

import runpy
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

if __name__ == "__main__":
    sys.argv = [str(ROOT / "experiments" / "exp5_drive_iteration.py"), "--json",
                str(ROOT / "benchmarks" / "drive_results.json"), *sys.argv[1:]]
    runpy.run_path(sys.argv[0], run_name="__main__")

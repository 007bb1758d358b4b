#!/usr/bin/env python
"""Entry of the benchmarks' worker processes (`_harness.Worker` starts them):

    python benchmarks/worker.py --worker MODULE:FUNCTION --wargs JSON

imports MODULE (a module of benchmarks/, such as `sections.batch`) and runs FUNCTION(wargs).
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _harness  # noqa: E402  (sets JAX_ENABLE_X64 before any worker imports JAX)

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="a benchmark worker process")
    ap.add_argument("--worker", required=True, metavar="MODULE:FUNCTION")
    ap.add_argument("--wargs", default="{}", metavar="JSON")
    args = ap.parse_args()
    sys.exit(_harness.worker_main(args.worker, json.loads(args.wargs)))

"""Section `memory`: peak RSS of the largest batch (B = 4096; 256 with --quick), from
`getrusage(RUSAGE_CHILDREN)` of a wrapper process (the `batch` section's one-process run
when it measured that B, else measured here), and the size of the saved outputs."""

from __future__ import annotations

from _harness import log

from .batch import measure_batch


def section(ctx: dict) -> dict:
    B = max(ctx["Bs"])
    r = ctx["results"].get("batch", {}).get("single", {}).get(str(B))
    if not r or "ru_maxrss_children_kib" not in r:
        log(f"memory: B={B} not measured by the batch section; running it now")
        r = measure_batch(B, 1)
    m = {
        "B": B,
        "processes": 1,
        "ru_maxrss_children_kib": r["ru_maxrss_children_kib"],
        "maxrss_after_import_kib": r["maxrss_after_import_kib"][0],
        "n_samples": r["n_samples"],
        "float64_channels": r["float64_channels"],
        "output_bytes_formula": r["output_bytes_formula"],
        "output_bytes_actual": r["output_bytes_actual"],
        "formula": "B * n_samples * float64 channels * 8 bytes",
    }
    log(
        f"memory: B={B} peak RSS {m['ru_maxrss_children_kib'] / 2**20:.2f} GiB "
        f"(after import {m['maxrss_after_import_kib'] / 2**20:.2f} GiB), outputs "
        f"{m['output_bytes_formula'] / 2**20:.1f} MiB"
    )
    return {"memory": m}

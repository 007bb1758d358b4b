#!/usr/bin/env python
"""Markdown tables from the benchmark results (`benchmarks/run.py` writes results.json).

    python benchmarks/report.py [benchmarks/results.json] [--update-readme benchmarks/README.md]

Prints the tables; with `--update-readme FILE` also replaces the text between the markers
`<!-- bench:start -->` and `<!-- bench:end -->` in FILE (written atomically).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
import tempfile
from pathlib import Path

START, END = "<!-- bench:start -->", "<!-- bench:end -->"
HERE = Path(__file__).resolve().parent


def g(x, digits: int = 3) -> str:
    """A number to `digits` significant figures, with thousands separators when large."""
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    x = float(x)
    if x != x:
        return "nan"
    if abs(x) >= 10**digits:
        return f"{x:,.0f}"
    return f"{x:.{digits}g}"


def span(s: dict | None, scale: float = 1.0, unit: str = "") -> str:
    """'median (min-max) unit' of a summary dict."""
    if not s:
        return "-"
    return f"{g(s['median'] * scale)} ({g(s['min'] * scale)}-{g(s['max'] * scale)}){unit}"


def _get(d: dict, *keys):
    for k in keys:
        if isinstance(d, dict) and k in d:
            d = d[k]
        elif isinstance(d, list) and isinstance(k, int) and -len(d) <= k < len(d):
            d = d[k]
        else:
            return None
    return d


def markdown(r: dict) -> str:
    m = r.get("machine", {})
    v = m.get("versions", {})
    cfg = r.get("config", {})
    lines = []
    sizes = ", ".join(str(b) for b in cfg.get("batch_sizes", []))
    mode = f"{'quick' if cfg.get('quick') else 'full'} run, B = {sizes}" if sizes else "run"
    lines.append(
        f"Measured {r.get('date', '?')} ({mode}{'' if r.get('complete') else ', INCOMPLETE'}) "
        f"on {m.get('cpu', '?')}, {m.get('cores_available', '?')} of {m.get('cores', '?')} cores "
        f"available, load average at start {g(_get(r, 'load_average', 'start', 0))}. "
        + ", ".join(
            f"{k} {v[k]}"
            for k in ("python", "jax", "jaxlib", "diffrax", "equinox", "numpy", "scipy", "numba")
            if v.get(k)
        )
        + (f"; commit {m['git_commit']}" if m.get("git_commit") else "")
        + "."
    )
    runs = r.get("section_runs") or {}
    updated = "update_start" in (r.get("load_average") or {})  # a full run has none
    later = {k: v for k, v in runs.items() if updated and v.get("date")
             and v["date"] > r.get("date", "") and k in r}  # fmt: skip
    if later:
        lines.append("")
        lines.append("Sections rerun into this file (`run.py --update`): " + "; ".join(
            f"`{k}` {v['date']} (commit {str(v.get('commit'))[:10]})" for k, v in later.items())
            + ".")  # fmt: skip
    lines.append("")

    # ---- compile and one trajectory
    c = r.get("compile", {})
    t = r.get("trajectory", {})
    head = len(lines)
    s = c.get("simulate")
    if s:
        lines.append(
            f"| `simulate` first call, t1 = 2 s (fresh process) | {g(s['first_call_s'])} s "
            f"(compile ~ {g(s['compile_s'])} s; then {span(s['run_s'], 1e3, ' ms')} per run, "
            f"{s['steps']} steps) |"
        )
    gr = c.get("grad")
    if gr:
        lines.append(
            f"| `jax.jit(jax.grad(loss))` first call (fresh process) | {g(gr['first_call_s'])} s "
            f"(compile ~ {g(gr['compile_s'])} s) |"
        )
    if t:
        lines.append(
            "| one 10 s trajectory (1 kHz output), after compile | "
            f"{span(t['wall_s'], 1e3, ' ms')}, "
            f"{t['steps']} steps ({t['rejected_steps']} rejected), real-time factor "
            f"{g(t['real_time_factor'])} |"
        )
        tp = t.get("pinned")
        if tp:
            lines.append(
                "| the same, process pinned to one core (one XLA thread) | "
                f"{span(tp['wall_s'], 1e3, ' ms')}, real-time factor "
                f"{g(tp['real_time_factor'])} |"
            )
        for key, label in (
            ("single_kernel", "the same, solver loop as one XLA kernel (`ddts simulate`'s setting)"),
            ("lean_tsit5_single_kernel", "`fixed_step_batch` on one member, Tsit5 5.5 ms "
             "(1e-6 m), one kernel, no outputs"),
            ("lean_rk4_single_kernel", "`fixed_step_batch` on one member, RK4 3.6 ms "
             "(1e-6 m), one kernel, no outputs"),
        ):  # fmt: skip
            tk = t.get(key)
            if tk:
                lines.append(f"| {label} | {span(tk['wall_s'], 1e3, ' ms')} |")
        lines.append(f"| compile of the 10 s trajectory (first call) | {g(t['first_call_s'])} s |")
    for meth, sp in (_get(r, "baselines", "scipy") or {}).items():
        lines.append(
            f"| SciPy `solve_ivp` {meth} on the NumPy port, 2 s | {g(sp['wall_s'])} s wall, "
            f"{sp['steps']} steps, {sp['nfev']} calls: {g(sp['sim_s_per_s'])} sim-s/s |"
        )
    nbc = _get(r, "baselines", "numba")
    if nbc and "first_call_s" in nbc:
        lines.append(
            f"| Numba batch drivers, first call (compile or cache load) | "
            f"{g(nbc['first_call_s'])} s, {nbc.get('threads')} threads |"
        )
    for name, row in (_get(r, "baselines", "numba", "trajectory") or {}).items():
        lines.append(f"| Numba {name.upper()} one {g(row['t1'])} s trajectory (one thread, "
                     f"no outputs) | {span(row['wall_s'], 1e3, ' ms')}, {row['steps']} steps |")
    if len(lines) > head:
        lines[head:head] = ["| measurement | value |", "|---|---|"]
        lines.append("")

    # ---- throughput
    b = r.get("batch", {})
    single, multi = b.get("single", {}), b.get("multi", {})
    sh1, sh2 = b.get("shared_single", {}), b.get("shared_multi", {})
    dp5, rk4 = (nbc or {}).get("dp5", {}), (nbc or {}).get("rk4", {})
    scipy = _get(r, "baselines", "scipy", "RK45")
    Bs = sorted({int(k) for k in list(single) + list(multi) + list(dp5) + list(rk4)})
    if Bs:
        lines.append(
            "Throughput in simulated seconds per wall second (B trajectories of "
            f"{g(b.get('t1', 2.0))} s, output at {g(b.get('rate', 100.0))} Hz, "
            "median of repeats; `vmap` = `jax.vmap(simulate)`, one adaptive step per member; "
            "`batch` = `simulate_batch`, one shared step; x = best ddts_jax column / "
            "baseline; steps: per member for vmap, shared for batch):"
        )
        lines.append("")
        lines.append(
            "| B | vmap 1 proc | vmap 2 procs | batch 1 proc | batch 2 procs | Numba DP5 | "
            "Numba RK4 | x DP5 | x RK4 | x SciPy RK45 | steps vmap / batch | compile s |"
        )
        lines.append("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
        for B in Bs:
            k = str(B)
            s1 = _get(single, k, "sim_s_per_s")
            s2 = _get(multi, k, "sim_s_per_s")
            b1 = _get(sh1, k, "sim_s_per_s")
            b2 = _get(sh2, k, "sim_s_per_s")
            d5 = _get(dp5, k, "sim_s_per_s")
            r4 = _get(rk4, k, "sim_s_per_s")
            best = max([x for x in (s1, s2, b1, b2) if x is not None], default=None)

            def ratio(base, best=best):
                return g(best / base, 2) if best and base else "-"

            steps = (
                f"{single[k]['steps_min']}-{single[k]['steps_max']}"
                if k in single and "steps_min" in single[k]
                else "-"
            )
            if _get(sh1, k, "steps_max") is not None:
                steps += f" / {sh1[k]['steps_max']}"
            comp = [_get(single, k, "compile_s", 0), _get(sh1, k, "compile_s", 0)]
            lines.append(
                f"| {B} | {g(s1)} | {g(s2)} | {g(b1)} | {g(b2)} | {g(d5)} | {g(r4)} | "
                f"{ratio(d5)} | {ratio(r4)} | {ratio(scipy and scipy['sim_s_per_s'])} | {steps} | "
                f"{' / '.join(g(c) for c in comp if c is not None)} |"
            )
        lines.append("")

    # ---- gradients
    gd = r.get("gradients")
    if gd:
        w = gd["wall_s"]
        lines.append(
            f"Derivatives of a {g(gd['t1'])} s run w.r.t. {len(gd['keys'])} parameters "
            "(median after compile):"
        )
        lines.append("")
        lines.append("| computation | wall (min-max) | / forward | first call s |")
        lines.append("|---|---:|---:|---:|")
        fwd = w["forward"]["median"]
        for key, label in (
            ("forward", "forward loss `mean((l_p - l_c)^2)`"),
            ("grad", "`jax.grad` of the loss (reverse mode)"),
            ("forward_fwdmode", "forward residuals, `ForwardMode` adjoint"),
            ("jacfwd", f"`jax.jacfwd` of the {gd['n_residuals']} residuals"),
        ):
            lines.append(
                f"| {label} | {span(w[key], 1e3, ' ms')} | {g(w[key]['median'] / fwd)} | "
                f"{g(gd['first_call_s'][key])} |"
            )
        lines.append("")
        lines.append(
            f"grad vs the Jacobian's 2/N J^T r: relative difference "
            f"{g(gd['grad_vs_jacobian_rel_diff'], 2)}."
        )
        lines.append("")

    # ---- memory
    mem = r.get("memory")
    if mem:
        lines.append(
            f"Memory, B = {mem['B']} in one process: peak RSS "
            f"{g(mem['ru_maxrss_children_kib'] / 2**20)} GiB (`ru_maxrss` of the child; "
            f"{g(mem['maxrss_after_import_kib'] / 2**20)} GiB after importing), saved "
            f"outputs {g(mem['output_bytes_formula'] / 2**20)} MiB (B x "
            f"{mem['n_samples']} samples x {mem['float64_channels']} float64 channels x "
            "8 bytes)."
        )
        lines.append("")
    if r.get("errors"):
        lines.append(
            "Sections that failed: " + ", ".join(sorted(r["errors"])) + " (see results.json)."
        )
        lines.append("")
    mt = r.get("matched")
    if mt and mt.get("rows"):
        lines.append(
            f"Throughput at matched accuracy (B = {mt['B_per_process']} per process, "
            f"{mt['processes']} pinned processes, {g(mt['t1'])} s, medians of {mt['rounds']} "
            "interleaved rounds; Numba on both cores; SciPy RK45 one process per core; "
            "errors over 10 s in `benchmarks/matched_accuracy.json`):")
        lines.append("")
        lines.append("| method | sim-s/s | x Numba RK4 | x Numba DP5 | x SciPy RK45 |")
        lines.append("|---|---:|---:|---:|---:|")
        for name, row in mt["rows"].items():
            lines.append(f"| {name} | {g(row['sim_s_per_s'])} | {g(row['x_numba_rk4'], 3)} | "
                         f"{g(row['x_numba_dp5'], 3)} | {g(row['x_scipy_rk45_2proc'])} |")
        lines.append("")
    sw = r.get("sweep")
    if sw and "ratio_to_engine" in sw:
        lines.append(f"`ddts sweep --accuracy` (n = {sw.get('n')}, {sw.get('workers')} workers, "
                     f"compile included, warm cache): {g(sw['ratio_to_engine'], 3)}x its "
                     "engine's throughput in the same run (`sweep` in the JSON).")
        lines.append("")
    tg = r.get("targets")
    if tg:
        lines.append("| Target (issue 11) | Measured | Target | Met |")
        lines.append("|---|---:|---:|---|")
        for name, row in tg.items():
            tgt = row.get("target")
            sign = "<=" if row.get("lower_is_better") else ">="
            method = f" ({row['method']})" if row.get("method") else ""
            lines.append(f"| {name.replace('_', ' ')}{method} | {g(row['ratio'], 3)}x | "
                         f"{sign + ' ' + g(tgt) + 'x' if tgt is not None else '-'} | "
                         f"{('yes' if row['met'] else 'no') if 'met' in row else '-'} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def update_readme(path: Path, text: str) -> None:
    src = path.read_text()
    pattern = re.compile(re.escape(START) + r".*?" + re.escape(END), re.S)
    if not pattern.search(src):
        raise SystemExit(f"{path}: markers {START} ... {END} not found")
    new = pattern.sub(lambda _: f"{START}\n{text}{END}", src, count=1)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(new)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="?", type=Path, default=HERE / "results.json")
    ap.add_argument("--update-readme", type=Path, metavar="FILE")
    args = ap.parse_args(argv)
    try:
        results = json.loads(args.results.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        print(f"{args.results}: cannot read results: {exc}", file=sys.stderr)
        return 2
    text = markdown(results)
    print(text, end="")
    if args.update_readme:
        update_readme(args.update_readme, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())

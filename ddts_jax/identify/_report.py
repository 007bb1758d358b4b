"""Text report of an identification and the fitted parameter file (host side).

`rms_by_group(problem, r)`: the RMS residual per channel group in physical units (the pose as
positions and angles apart).

`format_report(result)`: what `ddts identify` prints: per key the estimate, its standard error
and 95 % interval with the digits chosen from the standard error (so the interval's two ends
differ where they should), the units, the initial value and the change; correlations; RMS
residual per channel group with units; warnings.

`write_fitted_toml(source, out, values)`: the input parameter file with only the fitted values
replaced, comments, order, spacing and number style of everything else kept (tomlkit).
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .._units import format_value, format_with_error, param_unit
from ._logs import column_group

#: unit of each channel group's residuals (SI, as in the logs)
GROUP_UNITS = {"l_p": "m", "ldot_p": "m/s", "p1": "Pa", "p2": "Pa", "dp": "Pa",
               "pose_position": "m", "pose_angle": "rad"}  # fmt: skip


def format_estimates(result) -> list[str]:
    """One line per fitted key: `key = estimate +- se unit (95 %: lo .. hi unit); initial
    x unit (+12.3 %)`."""
    width = max(len(k) for k in result.keys)
    lines = []
    for i, key in enumerate(result.keys):
        unit = param_unit(key)
        est, se = float(result.estimate[i]), float(result.std_error[i])
        text = format_with_error(est, se, float(result.ci95_low[i]), float(result.ci95_high[i]),
                                 unit)  # fmt: skip
        init = float(result.initial[i])
        change = f" ({100 * (est / init - 1):+.3g} %)" if init != 0 and math.isfinite(est) else ""
        lines.append(f"{key:<{width}} = {text}; initial {format_value(init, unit, 4)}{change}")
    return lines


def format_report(result, *, min_correlation: float = 0.5, warnings: bool = True) -> str:
    """The identification summary as text (several lines, units everywhere).

    **Arguments:** an `IdentifyResult`; `min_correlation`: list parameter pairs correlated
    at least this much; `warnings`: end with the warnings (`warning: ...` lines).
    """
    state = "converged" if result.converged else "NOT converged"
    lines = [f"ddts identify: {state} after {result.iterations} iterations "
             f"({result.optimizer}), {result.wall_s:.1f} s"]  # fmt: skip
    if getattr(result, "stopped", ""):
        lines.append(f"stopped: {result.stopped}")
    if getattr(result, "rejected_steps", None):
        from ._failures import rejection_text

        lines.append(rejection_text(result.rejected_steps))
    lines.append("estimate +- standard error (95 % interval); initial value (change):")
    lines += [f"  {s}" for s in format_estimates(result)]
    p = len(result.keys)
    pairs = [(result.keys[i], result.keys[j], float(result.correlation[i, j]))
             for i in range(p) for j in range(i + 1, p)
             if abs(result.correlation[i, j]) >= min_correlation]  # fmt: skip
    if pairs:
        lines.append(f"correlations (|r| >= {min_correlation:g}):")
        lines += [f"  {a} / {b}: {r:+.3f}" for a, b, r in pairs]
    if result.rms_after:
        lines.append("rms residual per channel group (initial -> fitted):")
        width = max(len(g) for g in result.rms_after)
        for g, after in result.rms_after.items():
            unit = GROUP_UNITS.get(g, "")
            before = result.rms_before.get(g, float("nan"))
            lines.append(f"  {g:<{width}} {format_value(before, unit, 4)} -> "
                         f"{format_value(after, unit, 4)}")  # fmt: skip
    lines.append(f"condition number of J^T J {result.condition_number:.3g}, residual variance "
                 f"factor s^2 = {result.s2:.3g} (1 when the noise levels are right)")  # fmt: skip
    if warnings:
        lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)


def rms_group(column: str) -> str:
    """The group of a column in the RMS summary: its channel group, the pose split into
    `pose_position` (m) and `pose_angle` (rad) so that no figure mixes m and rad."""
    if column in ("x_I", "y_I", "z_I"):
        return "pose_position"
    if column in ("theta", "psi", "phi"):
        return "pose_angle"
    return column_group(column)


def rms_by_group(problem, r: np.ndarray | None) -> dict[str, float]:
    """RMS residual per channel group in physical units (masked samples left out; the pose
    as positions and angles apart, `rms_group`)."""
    if r is None:
        return {}
    r = np.asarray(r)
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    offset = 0
    for log in problem.logs:
        w = np.asarray(log.weight)
        n = w.shape[0]
        for j, col in enumerate(log.columns):
            rj = r[offset:offset + n]
            offset += n
            ok = w[:, j] > 0
            if not np.any(ok):
                continue
            phys = rj[ok] / w[ok, j]
            g = rms_group(col)
            sums[g] = sums.get(g, 0.0) + float(np.sum(phys**2))
            counts[g] = counts.get(g, 0) + int(ok.sum())
    return {g: float(np.sqrt(sums[g] / counts[g])) for g in sums}


# --- the fitted parameter file ---------------------------------------------------------------


def _number_text(value: float, like: str | None) -> str:
    """The shortest text that reads back to exactly `value`, in the style of the token it
    replaces: exponent form if that had one (or for very large / small magnitudes)."""
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"cannot write a non-finite value {v!r} into a parameter file")
    exp = (like is not None and "e" in like.lower()) or (v != 0 and not 1e-3 <= abs(v) < 1e6)
    if exp:
        text = np.format_float_scientific(v, unique=True, trim="0", exp_digits=1)
        mant, _, e = text.partition("e")
        return f"{mant}e{int(e)}"
    return repr(v)


def fitted_toml_text(source_text: str, values: Mapping[str, float]) -> str:
    """`source_text` (a parameter file) with the values of the dotted `keys` replaced.

    Only the value token of each fitted key changes: its comment (kept at the same column
    where the new number fits), every other line (comments, blank lines, order, the number
    style of unfitted values) stays byte for byte.  A key the file does not have (an
    optional one) is appended to its section.  Numbers are written in the shortest form
    that reads back to the same double, in the style (exponent or not) of the old one.
    """
    import tomlkit
    from tomlkit.items import Float, Trivia

    doc = tomlkit.parse(source_text)
    for key, value in values.items():
        section, _, name = key.partition(".")
        if not name:
            raise ValueError(f"{key!r}: expected a dotted key SECTION.NAME")
        if section not in doc:
            doc[section] = tomlkit.table()
        table = doc[section]
        if name in table:
            old = table.item(name)
            old_text = old.as_string()
            raw = _number_text(value, old_text)
            t = old.trivia
            ws = " " * max(1, len(old_text) + len(t.comment_ws) - len(raw)) if t.comment else ""
            table[name] = Float(float(raw), Trivia(indent=t.indent, comment_ws=ws,
                                                   comment=t.comment, trail=t.trail), raw)
        else:
            raw = _number_text(value, None)
            table[name] = Float(float(raw), Trivia(), raw)
    return tomlkit.dumps(doc)


def write_fitted_toml(source: str | os.PathLike | None, out: str | os.PathLike,
                      values: Mapping[str, float]) -> None:
    """Write `out`: the parameter file `source` (None: the embedded reference facility) with
    the fitted `values` (`{dotted key: value}`) replaced, everything else as it was.  The
    write is atomic."""
    from ..io import atomic_write_bytes

    if source is None:
        from importlib import resources

        text = resources.files("ddts_jax").joinpath("data/ddts_reference.toml").read_text("utf-8")
    else:
        text = Path(source).read_text(encoding="utf-8")
    values = {k: float(np.asarray(v)) for k, v in values.items()}
    atomic_write_bytes(out, fitted_toml_text(text, values).encode("utf-8"))


def fitted_values(result) -> dict[str, float]:
    """`{key: estimate}` of an `IdentifyResult` (for `write_fitted_toml`)."""
    return {k: float(result.estimate[i]) for i, k in enumerate(result.keys)}

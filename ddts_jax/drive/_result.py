"""`DriveResult`: the outcome of `iterate`, its one-line message and its JSON report, and the
error measures (peak and rms over t >= settle, translations in m and rotations in rad kept
apart)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np

from ..model._commands import POSE_NAMES, TableCommand
from ._limits import DriveLimits, Failure, LimitViolation

# --- error measures ------------------------------------------------------------------------


def peak_error(error: np.ndarray, t: np.ndarray, settle: float, axes: Sequence[int]) -> float:
    """max over t >= settle and the axes of |error| (m for translations, rad for rotations;
    NaN samples, after a failed run, count as infinite)."""
    e = np.abs(np.asarray(error)[t >= settle][:, list(axes)])
    return float(np.max(np.where(np.isfinite(e), e, np.inf))) if e.size else 0.0


def rms_error(error: np.ndarray, t: np.ndarray, settle: float, axes: Sequence[int]) -> float:
    e = np.asarray(error)[t >= settle][:, list(axes)]
    return float(np.sqrt(np.mean(e**2))) if e.size else 0.0


def peak_by_axis(error: np.ndarray, t: np.ndarray, settle: float) -> dict[str, float | None]:
    e = np.abs(np.asarray(error)[t >= settle])
    return {n: _finite(float(np.max(e[:, j]))) if e.size else 0.0
            for j, n in enumerate(POSE_NAMES)}  # fmt: skip


def split_errors(error: np.ndarray, t: np.ndarray, settle: float,
                 axes: Sequence[int]) -> dict[str, float | None]:
    """Peak and rms of the translations (m) and of the rotations (rad) among `axes` (None for
    a kind not iterated, or after a failed run)."""
    out = {}
    for kind, sel in (("translation_m", [a for a in axes if a < 3]),
                      ("rotation_rad", [a for a in axes if a >= 3])):  # fmt: skip
        out[f"peak_{kind}"] = _finite(peak_error(error, t, settle, sel)) if sel else None
        out[f"rms_{kind}"] = _finite(rms_error(error, t, settle, sel)) if sel else None
    return out


def _finite(x):
    return float(x) if x is not None and math.isfinite(x) else None


def _clean(x):
    """`x` with every non-finite float replaced by None (strict JSON)."""
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, float | np.floating):
        return _finite(float(x))
    return x


def format_errors(errs: dict, what: str = "peak") -> str:
    """'peak 1.234 mm, 0.5678 mrad' from `split_errors` values."""
    parts = []
    if errs.get(f"{what}_translation_m") is not None:
        parts.append(f"{1e3 * errs[f'{what}_translation_m']:.4g} mm")
    if errs.get(f"{what}_rotation_rad") is not None:
        parts.append(f"{1e3 * errs[f'{what}_rotation_rad']:.4g} mrad")
    return f"{what} " + ", ".join(parts) if parts else f"{what} n/a"


# --- the result ----------------------------------------------------------------------------


@dataclasses.dataclass
class DriveResult:
    """Outcome of `iterate` (host-side NumPy values).

    - `drive`: the drive returned, a `TableCommand` on the knots `t_knots` with values
      `values` (n, 6); `save(path)` writes it as a command file.  It is iteration
      `best_iteration` (0: the plain command, the target on the knots, limited where it
      exceeds a limit); it respects every limit (`DriveLimits`) unless `failure` is set.
    - `t`, `target`, `reference`, `pose_before`, `pose_after`: the evaluation grid (the
      `rate` of `iterate`), the target, the target as limited (what the iteration aims at:
      equal to `target` outside `limited`), the table pose with the plain command and with
      the drive.
    - `peak_before`, `peak_after`, `rms_*`: peak and rms pose error over t >= `settle` and
      the iterated axes, against the original `target` (m and rad together, as before);
      `errors_before` / `errors_after`: the same, translations (m) and rotations (rad)
      apart (`split_errors`); `errors_outside`: {"before", "after"} the same outside the
      windows where the target was limited (None when it was not).
    - `history`: one dict per trial (`iteration`, `peak_error`, `rms_error` and their split,
      all against the original target (None for a failed run), `accepted`, `status`,
      `failure`, `violations`, `step`, `step_limited`, `wall_s`).
    - `failure`: the `Failure` of the plain command (the verb's exit 1: nothing iterated), or
      None.  `stopped`: why the iteration ended before `iterations` updates (a limit or a
      failed candidate), or None.
    - `violations`: the limits reached (the target's and the stopping candidate's,
      `LimitViolation`).  `limited`: the windows where the target was limited (dicts:
      t_start, t_stop, keep, limit, leg, t, message).  `scale`: the factor of a uniform
      scaling of the target about its t = 0 pose (the fallback when local limiting does not
      fit; 1 otherwise).  `margins`: the largest value of each limited quantity.
    - `robust`: for `robust=True`, the facilities optimised over and their peak errors.
    """

    drive: TableCommand
    t_knots: np.ndarray
    values: np.ndarray
    t: np.ndarray
    target: np.ndarray
    reference: np.ndarray
    pose_before: np.ndarray
    pose_after: np.ndarray
    axes: tuple[str, ...]
    settle: float
    method: str
    history: list[dict]
    best_iteration: int
    peak_before: float
    peak_after: float
    rms_before: float
    rms_after: float
    errors_before: dict
    errors_after: dict
    violations: list[LimitViolation]
    limited: list[dict]
    scale: float
    margins: dict
    limits: DriveLimits
    wall_s: float
    settings: dict
    errors_outside: dict | None = None
    failure: Failure | None = None
    stopped: str | None = None
    robust: dict | None = None

    @property
    def improvement(self) -> float:
        if not (math.isfinite(self.peak_before) and math.isfinite(self.peak_after)):
            return float("nan")
        return self.peak_before / self.peak_after if self.peak_after > 0 else float("inf")

    @property
    def feasible(self) -> bool:
        """True when no limit was reached (the drive is then the unconstrained best)."""
        return not self.violations and self.failure is None

    @property
    def limited_counted(self) -> bool:
        """True when the target was limited at times the error counts (t >= settle)."""
        return self.scale < 1 or any(w["t_stop"] > self.settle for w in self.limited)

    @property
    def ok(self) -> bool:
        """True when the drive is what was asked for: the plain command ran, the target was
        not limited where the error counts, and no limit or failure stopped the iteration
        (`ddts drive` exits 0 exactly then)."""
        return self.failure is None and not self.limited_counted and self.stopped is None

    def message(self) -> str:
        """One line: what was returned and why."""
        if self.failure is not None:
            return (f"the plain command fails on this facility: {self.failure.message()}; "
                    "no drive iterated (no drive written)")  # fmt: skip
        b, a = self.errors_before, self.errors_after
        errs = (f"pose error against the target: {format_errors(b)} with the plain command, "
                f"{format_errors(a)} with the drive")  # fmt: skip
        if self.best_iteration == 0:
            what = "drive returned: the plain command (no candidate was accepted)"
        else:
            what = f"drive returned: iteration {self.best_iteration}"
        parts = [f"{what}; {errs}"]
        if self.errors_outside is not None and self.limited_counted:
            o = self.errors_outside
            parts.append(f"outside the limited windows: {format_errors(o['before'])} -> "
                         f"{format_errors(o['after'])}")  # fmt: skip
        if self.limited:
            spans = ", ".join(f"{w['t_start']:.3g}-{w['t_stop']:.3g} s (keep {w['keep']:.2g})"
                              for w in self.limited)  # fmt: skip
            first = next((w["message"] for w in self.limited if w["message"]), None)
            note = "" if self.limited_counted else f", all before --settle {self.settle:g} s"
            parts.insert(0, f"{first}; target limited locally in t = {spans}{note}")
        if self.scale < 1:
            parts.insert(0, f"target scaled uniformly by {self.scale:.3g} about its t = 0 "
                            "pose to fit the limits")  # fmt: skip
        if self.stopped:
            parts.append(f"iteration stopped: {self.stopped}")
        return "; ".join(parts)

    def report(self) -> dict:
        """The JSON report (plain Python values; None for an error of a failed run)."""
        return _clean({
            "method": self.method,
            "axes": list(self.axes),
            "settle_s": self.settle,
            "errors_against": "the original target",
            "peak_error_before": _finite(self.peak_before),
            "peak_error_after": _finite(self.peak_after),
            "rms_error_before": _finite(self.rms_before),
            "rms_error_after": _finite(self.rms_after),
            "errors_before": self.errors_before,
            "errors_after": self.errors_after,
            "errors_outside_limited": self.errors_outside,
            "improvement": _finite(self.improvement),
            "peak_by_axis_before": peak_by_axis(self.target - self.pose_before, self.t,
                                                self.settle),
            "peak_by_axis_after": peak_by_axis(self.target - self.pose_after, self.t,
                                               self.settle),
            "best_iteration": self.best_iteration,
            "iterations": self.history,
            "ok": self.ok,
            "feasible": self.feasible,
            "failure": self.failure.to_dict() if self.failure is not None else None,
            "stopped": self.stopped,
            "violations": [v.to_dict() for v in self.violations],
            "target_limited": self.limited,
            "target_scale": self.scale,
            "message": self.message(),
            "margins": self.margins,
            "limits": dataclasses.asdict(self.limits),
            "knots": int(self.t_knots.size),
            "knot_spacing_s": float(self.t_knots[1] - self.t_knots[0]),
            "wall_s": self.wall_s,
            "settings": self.settings,
            "robust": self.robust,
        })

    def save(self, path) -> None:
        """Write the drive as a command file: `path` with suffix `.toml` and its pose
        table beside it with suffix `.csv` (each written atomically)."""
        from pathlib import Path

        from ..io import save_command

        save_command(self.drive, Path(path).with_suffix(".toml"))

"""Workspace and static loads: which poses the legs reach within their stroke, and the static
actuator forces and pressures that hold the table there (model-notes 4.8)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..model._commands import POSE_NAMES, ExternalLoad, StaticCommand
from ..model._equilibrium import static_pressures
from ..model._params import Params


class Workspace(eqx.Module):
    """Per pose (leading axis n): `l_p` (m), `reachable` (every leg within
    [l_0, l_0 + l_pm]), `margin` (smallest distance of a leg to a stroke end, m; negative
    outside), static leg force `force` = (A_1 + A_2) p1 (N, > 0 pushes), `p1`, `p2` (Pa)."""

    poses: np.ndarray
    l_p: np.ndarray
    reachable: np.ndarray
    margin: np.ndarray
    force: np.ndarray
    p1: np.ndarray
    p2: np.ndarray

    COLUMNS = (*POSE_NAMES, "reachable", "margin",
               *[f"{q}_{i}" for q in ("l_p", "force", "p1", "p2") for i in range(1, 7)])  # fmt: skip

    def table(self) -> np.ndarray:
        return np.column_stack([self.poses, self.reachable.astype(float), self.margin,
                                self.l_p, self.force, self.p1, self.p2])  # fmt: skip


@jax.jit
def _static(params, poses):
    cmd = StaticCommand(x0=jnp.zeros(6), external=ExternalLoad.none())
    return jax.vmap(lambda q: static_pressures(params, cmd, q, 0.0))(poses)


def workspace(params: Params, poses) -> Workspace:
    """Reachability and static loads for an array of poses (n, 6) (no external load)."""
    poses = np.asarray(poses, dtype=float).reshape(-1, 6)
    l_p, p1 = (np.asarray(a) for a in _static(params, jnp.asarray(poses)))
    lo = float(params.actuator.l_0)
    hi = lo + float(params.actuator.l_pm)
    margin = np.minimum(l_p - lo, hi - l_p).min(axis=1)
    A = float(params.hydraulics.A_1 + params.hydraulics.A_2)
    return Workspace(poses, l_p, margin >= 0, margin, p1 * A, p1, -p1)


def slice_poses(center, axes: tuple[str, str], ranges) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses of a 2-D grid: `axes` vary over `ranges` ((lo, hi, n) each), the other four stay
    at `center`.  Returns (poses (n1*n2, 6), grid of axis 1, grid of axis 2)."""
    (a1, a2), ((lo1, hi1, n1), (lo2, hi2, n2)) = axes, ranges
    g1, g2 = np.meshgrid(np.linspace(lo1, hi1, n1), np.linspace(lo2, hi2, n2), indexing="ij")
    poses = np.tile(np.asarray(center, dtype=float), (g1.size, 1))
    poses[:, POSE_NAMES.index(a1)] = g1.ravel()
    poses[:, POSE_NAMES.index(a2)] = g2.ravel()
    return poses, g1, g2

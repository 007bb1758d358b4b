"""Example targets: a docking-like capture transient (for tests, the experiment and the
benchmark)."""

from __future__ import annotations

import numpy as np

from ..model._commands import TableCommand


def docking_target(
    t1: float = 4.0,
    *,
    x0: tuple[float, ...] = (-2.69, 0.0, 0.0, 0.0, 0.0, 0.0),
    closing_speed: float = 0.05,
    t_contact: float = 1.2,
    rebound_hz: float = 1.5,
    rebound_damping: float = 0.3,
    lateral: tuple[float, ...] = (1.0, 0.3, -0.2, 0.4, 0.0, -0.3),
    smoothing: float = 0.015,
    dt: float = 0.005,
) -> TableCommand:
    """A smooth capture motion: from rest the table closes at `closing_speed` (m/s) along
    the docking axis (ramped up over 0.5 s from t = 0.2 s), makes contact at `t_contact`
    and is caught by a damped spring (`rebound_hz`, `rebound_damping`): it stops, rebounds
    and settles at the contact pose.

    The motion s(t) (m) is applied to the pose as x0 + lateral * s, with `lateral` the
    per-component share (m/m for translations, rad/m for rotations; default mostly x_I, the
    vertical docking axis, with some misalignment in y_I, z_I and the three angles).  The
    sampled history is smoothed by a Gaussian of `smoothing` seconds (the acceleration
    steps at the ends of the ramp and at contact become smooth) and returned as a
    `TableCommand` sampled every `dt` seconds.
    """
    from scipy.ndimage import gaussian_filter1d

    t = np.arange(0.0, t1 + 0.5 * dt, dt)
    t_fine = np.arange(-0.5, t1 + 0.5 + 1e-9, 1e-3)
    ramp_a, ramp_b = 0.2, 0.7
    x = np.clip((t_fine - ramp_a) / (ramp_b - ramp_a), 0.0, 1.0)
    v = closing_speed * x * x * (3.0 - 2.0 * x)  # smoothstep up to the closing speed
    w = 2.0 * np.pi * rebound_hz
    wd = w * np.sqrt(1.0 - rebound_damping**2)
    tau = t_fine - t_contact
    after = tau > 0
    v_after = closing_speed * np.exp(-rebound_damping * w * tau) * (
        np.cos(wd * tau) - rebound_damping * w / wd * np.sin(wd * tau))
    v = np.where(after, v_after, v)
    s = np.cumsum(v) * 1e-3
    s -= s[np.searchsorted(t_fine, 0.0)]
    s = gaussian_filter1d(s, smoothing / 1e-3, mode="nearest")
    s -= s[np.searchsorted(t_fine, 0.0)]
    s_t = np.interp(t, t_fine, s)
    poses = np.asarray(x0)[None, :] + np.asarray(lateral)[None, :] * s_t[:, None]
    return TableCommand.from_samples(t, poses)

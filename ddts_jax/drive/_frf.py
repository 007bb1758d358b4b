"""The FRF drive update: d_{k+1} = d_k + K(f) (r - y_k) per frequency.

K(f) is the regularised inverse of the linearised closed loop G(f) (table pose per
commanded pose, `ddts_jax.analysis.linearize` at the target's pose at t = 0):

    K(f) = W(f) (G^H G + mu I)^-1 G^H,

restricted to the iterated axes (G's rows and columns of those axes), with a cosine taper
W(f) = 1 below `f_pass` falling to 0 at `f_stop` (no correction where the model is not
trusted or the error is only solver noise) and a Tikhonov term mu (relative to |G| ~ 1 at
low frequency) that bounds the gain where G is small.  The error signal on the uniform knot
grid is extended evenly (mirrored about its last sample) before the FFT, so the periodic
signal the FFT sees has no jump at either end and the correction does not ring there.

`FRFInverse` is an equinox Module written with `jnp.fft`, so it is a linear JAX function:
the Gauss-Newton method uses it (and its transpose, by `jax.linear_transpose`) as the
preconditioner of the normal equations.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Complex, Float

from ..model._commands import AbstractCommand
from ..model._params import Params


def taper(f: np.ndarray, f_pass: float, f_stop: float) -> np.ndarray:
    """1 below `f_pass`, a half cosine down to 0 at `f_stop`, 0 above."""
    x = np.clip((np.asarray(f) - f_pass) / max(f_stop - f_pass, 1e-12), 0.0, 1.0)
    return 0.5 * (1.0 + np.cos(np.pi * x))


def regularised_inverse(G: np.ndarray, mu: float) -> np.ndarray:
    """(G^H G + mu I)^-1 G^H for a stack of square or tall matrices G (nf, p, m)."""
    GH = np.conj(np.swapaxes(G, -1, -2))
    m = G.shape[-1]
    return np.linalg.solve(GH @ G + mu * np.eye(m), GH)


class FRFInverse(eqx.Module):
    """The linear map from an error history (n, 6) on the knot grid to a drive correction
    (n, 6): even extension, rfft, K(f) per frequency, irfft.  Only the iterated axes
    (`axes`) are read from the error and written in the correction."""

    gain: Complex[Array, "nf m m"]
    axes: tuple[int, ...] = eqx.field(static=True)
    n: int = eqx.field(static=True)

    def __call__(self, error: Float[Array, "n 6"]) -> Float[Array, "n 6"]:
        e = error[:, jnp.asarray(self.axes)]
        ext = jnp.concatenate([e, e[::-1]], axis=0)  # even extension, length 2n
        E = jnp.fft.rfft(ext, axis=0)
        D = jnp.einsum("fij,fj->fi", self.gain, E)
        d = jnp.fft.irfft(D, n=2 * self.n, axis=0)[: self.n]
        out = jnp.zeros((self.n, 6), dtype=d.dtype)
        return out.at[:, jnp.asarray(self.axes)].set(d)


def frequencies(n: int, dt: float) -> np.ndarray:
    """The rfft frequencies (Hz) of the even extension (length 2n) of n samples dt apart."""
    return np.fft.rfftfreq(2 * n, dt)


def closed_loop_frf(params: Params, target: AbstractCommand, f: np.ndarray) -> np.ndarray:
    """G(f) (nf, 6, 6) of the closed loop linearised at the target's pose at t = 0."""
    from ..analysis import linearize

    return linearize(params, target, 0.0).transfer(f)


def frf_inverse(
    G: np.ndarray,
    f: np.ndarray,
    n: int,
    axes: tuple[int, ...],
    *,
    mu: float = 1e-3,
    f_pass: float = 15.0,
    f_stop: float = 25.0,
) -> FRFInverse:
    """`FRFInverse` from G at the frequencies `f` of the even extension of n samples.

    **Arguments:**
    - `G`: (nf, 6, 6) closed-loop response, pose out per commanded pose in.
    - `axes`: indices (into `POSE_NAMES`) of the iterated axes.
    - `mu`: Tikhonov regularisation (|G| ~ 1 at low frequency, so mu is relative).
    - `f_pass`, `f_stop`: the taper, Hz.
    """
    if not mu >= 0:
        raise ValueError(f"mu must be non-negative, got {mu}")
    if not 0 < f_pass < f_stop:
        raise ValueError(f"need 0 < f_pass < f_stop, got f_pass={f_pass}, f_stop={f_stop}")
    ax = np.asarray(axes)
    Gs = G[:, ax][:, :, ax]
    K = regularised_inverse(Gs, mu) * taper(f, f_pass, f_stop)[:, None, None]
    return FRFInverse(gain=jnp.asarray(K), axes=tuple(int(a) for a in axes), n=int(n))

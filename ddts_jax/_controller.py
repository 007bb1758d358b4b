"""Step-size controllers for the adaptive solvers (to be passed where `simulate` /
`simulate_batch` build theirs; not wired in yet).

diffrax's `PIDController()` with its default coefficients (pcoeff=0, icoeff=1) is an
integral (I) controller: the next step depends on the current error estimate only.  A PI
controller also uses the previous one, which damps the step-size oscillation that an
I controller shows when the step is bounded by stability (here: the servo poles at
|lambda| ~ 601 1/s), and usually cuts rejected steps.  benchmarks/matched_accuracy.json
measures both on this model (steps, rejections, error, throughput).
"""

from __future__ import annotations

import diffrax

#: (pcoeff, icoeff) in diffrax's convention (both are divided by the solver's order + 1).
PI_COEFFS = {
    "I": (0.0, 1.0),  # diffrax's default
    "hairer": (0.4, 0.3),  # Hairer & Wanner, as recommended in diffrax's docs
    "H211PI": (-1.0 / 6.0, 1.0 / 3.0),  # Soederlind's H211PI (b1 = b2 = 1/6)
}


def step_controller(rtol: float, atol: float, kind: str = "hairer", **kwargs
                    ) -> diffrax.PIDController:  # fmt: skip
    """A `diffrax.PIDController` with the coefficients `PI_COEFFS[kind]`; other keywords
    (norm, dtmin, ...) are passed on."""
    try:
        pcoeff, icoeff = PI_COEFFS[kind]
    except KeyError:
        raise ValueError(f"kind must be one of {sorted(PI_COEFFS)}, got {kind!r}") from None
    return diffrax.PIDController(rtol=rtol, atol=atol, pcoeff=pcoeff, icoeff=icoeff, **kwargs)

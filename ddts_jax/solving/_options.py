"""`SolverOptions`: how every solve of ddts_jax integrates (one Module, one builder).

`simulate`, `simulate_batch`, the sweep chunks, the identification residuals and the
frequency-response dwells all build their diffrax solve from a `SolverOptions`
(`SolverOptions.solve`), so a tolerance, a step budget or a controller means the same
everywhere.  The entry points take `options=SolverOptions(...)` and, for convenience, the
same names as keyword arguments (`simulate(..., rtol=1e-8)`), which override `options`.

Every field is static configuration of the Module (it is hashed, not traced), but
`simulate` and `simulate_batch` pass the tolerances and the step sizes to their compiled
solve as traced values (`SolverOptions.split_numbers`): another `rtol`, `atol`, `dt0` or
`dt` reuses the compiled solve, and only the structure (solver, controller coefficients,
step budget, adjoint, fixed versus adaptive steps) selects a program.  Numbers that a sweep
or a fit varies belong in `Params`, never here.
"""

from __future__ import annotations

from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["DEFAULT_MAX_STEPS", "SolverOptions", "resolve_options"]

DEFAULT_MAX_STEPS = 100_000
#: members per shared solve of `simulate_batch`
DEFAULT_CHUNK = 64

# diffrax checks its `SaveAt` sample times with `eqx.error_if` ("must be increasing", "must
# lie between t0 and t1"); inside a jitted function those checks are on traced values and, in
# equinox's default error mode, host callbacks (which keep a compiled solve out of the
# persistent compilation cache).  Our sample times are built and checked in Python
# (`_simulate.check_grid`); ddts_jax's own processes run with `EQX_ON_ERROR=nan`
# (`_workers.py`), where the checks are callback-free.  A library call leaves equinox's mode
# as the caller has it.  We call the function beneath diffrax's own `filter_jit` wrapper
# (one trace fewer, inside our own compiled functions).
_diffeqsolve = getattr(diffrax.diffeqsolve, "__wrapped__", diffrax.diffeqsolve)


def _opt_float(x):
    return None if x is None else float(x)


def _opt_int(x):
    return None if x is None else int(x)


class SolverOptions(eqx.Module):
    """Solver configuration shared by every solve.

    **Fields:**
    - `solver`: a diffrax solver; default `diffrax.Tsit5()` (chosen by measurement,
      `benchmarks/solver_choice.json`, docs/model.md section 8).
    - `rtol`, `atol`: step-size control.  Each state is measured relative to its typical
      magnitude (`State.typical_scale()`), so `atol` is relative to that magnitude;
      `atol=None` means `atol = rtol`.
    - `pcoeff`, `icoeff`, `dcoeff`: the coefficients of diffrax's `PIDController`;
      the default (0, 1, 0) is the plain integral controller, `pcoeff=0.4, icoeff=0.3`
      a PI controller (diffrax's suggestion for stiff-ish problems).
    - `max_steps`: step budget of one solve (None: unbounded; needs a non-checkpointing
      adjoint).  In `simulate_batch` it counts the shared steps.
    - `adjoint`: diffrax adjoint; default `RecursiveCheckpointAdjoint()` (reverse mode, for
      `jax.grad`); `diffrax.ForwardMode()` for `jax.jacfwd`.
    - `dt0`: first step of the adaptive solver (None: chosen by diffrax).
    - `dt`: fixed steps of `dt` seconds instead of adaptive ones (`rtol`, `atol` and the
      controller are then unused; the accuracy is the user's responsibility,
      `benchmarks/solver_choice.json`).
    - `chunk`: members per shared solve of `simulate_batch` (None: one solve for the whole
      batch).  Unused by `simulate`.
    - `progress`: show a tqdm progress bar on stderr (the solve then runs in a few segments
      between which Python updates the bar; ignored under `jit`/`vmap`).
    """

    solver: diffrax.AbstractSolver = eqx.field(static=True, default_factory=diffrax.Tsit5)
    rtol: float = eqx.field(static=True, default=1e-6, converter=float)
    atol: float | None = eqx.field(static=True, default=None, converter=_opt_float)
    pcoeff: float = eqx.field(static=True, default=0.0, converter=float)
    icoeff: float = eqx.field(static=True, default=1.0, converter=float)
    dcoeff: float = eqx.field(static=True, default=0.0, converter=float)
    max_steps: int | None = eqx.field(static=True, default=DEFAULT_MAX_STEPS,
                                      converter=_opt_int)  # fmt: skip
    adjoint: diffrax.AbstractAdjoint = eqx.field(
        static=True, default_factory=diffrax.RecursiveCheckpointAdjoint
    )
    dt0: float | None = eqx.field(static=True, default=None, converter=_opt_float)
    dt: float | None = eqx.field(static=True, default=None, converter=_opt_float)
    chunk: int | None = eqx.field(static=True, default=DEFAULT_CHUNK, converter=_opt_int)
    progress: bool = eqx.field(static=True, default=False, converter=bool)

    def __check_init__(self):
        if not self.rtol > 0:
            raise ValueError(f"rtol must be positive, got {self.rtol}")
        if self.atol is not None and not self.atol > 0:
            raise ValueError(f"atol must be positive, got {self.atol}")
        if self.dt is not None and not self.dt > 0:
            raise ValueError(f"dt must be positive, got {self.dt}")
        if self.dt0 is not None and not self.dt0 > 0:
            raise ValueError(f"dt0 must be positive, got {self.dt0}")
        if self.max_steps is not None and self.max_steps < 1:
            raise ValueError(f"max_steps must be a positive integer or None, got {self.max_steps}")
        if self.chunk is not None and self.chunk < 1:
            raise ValueError(f"chunk must be a positive integer or None, got {self.chunk!r}")

    @property
    def atol_value(self) -> float:
        return self.rtol if self.atol is None else self.atol

    def replace(self, **changes: Any) -> SolverOptions:
        """A copy with some fields changed (unknown names raise `TypeError`)."""
        unknown = set(changes) - set(self.__dataclass_fields__)
        if unknown:
            raise TypeError(f"SolverOptions has no field {', '.join(sorted(unknown))}")
        fields = {k: getattr(self, k) for k in self.__dataclass_fields__}
        fields.update(changes)
        return SolverOptions(**fields)

    def split_numbers(self) -> tuple[SolverOptions, dict[str, Any]]:
        """(structure, numbers): these options with `rtol`, `atol`, `dt0` and `dt` replaced
        by fixed placeholders (what a compiled program is keyed by), and their values as
        float64 arrays (`rtol`, `atol`, and `step` for `dt` or `dt0` when one is set), to
        be passed as traced arguments: ``structure.solve(..., numbers=numbers)`` is
        ``self.solve(...)``, and another tolerance or step reuses the compiled solve."""
        def f64(x):  # a transfer, not an eager operation
            return jax.device_put(np.float64(x))

        numbers = {"rtol": f64(self.rtol), "atol": f64(self.atol_value)}
        step = self.dt if self.dt is not None else self.dt0
        if step is not None:
            numbers["step"] = f64(step)
        structure = self.replace(
            rtol=1.0, atol=None, dt0=None if self.dt0 is None else 1.0,
            dt=None if self.dt is None else 1.0,
        )  # fmt: skip
        return structure, numbers

    def controller(self, norm=None, numbers=None) -> diffrax.AbstractStepSizeController:
        """The step-size controller: `ConstantStepSize` for fixed steps, else a
        `PIDController` with this tolerance (or `numbers`' `rtol`, `atol`, from
        `split_numbers`) and these coefficients (and `norm`)."""
        if self.dt is not None:
            return diffrax.ConstantStepSize()
        kwargs = {} if norm is None else {"norm": norm}
        rtol, atol = (self.rtol, self.atol_value) if numbers is None else (
            numbers["rtol"], numbers["atol"])  # fmt: skip
        return diffrax.PIDController(
            rtol=rtol, atol=atol, pcoeff=self.pcoeff, icoeff=self.icoeff,
            dcoeff=self.dcoeff, **kwargs,
        )  # fmt: skip

    def solve(self, term, ts, y0, args, *, event=None, norm=None, numbers=None):
        """`diffrax.diffeqsolve` with these options, from `ts[0]` to `ts[-1]`, saving at the
        sample times `ts` and at the time reached (`sol.ts[1]`, `sol.ys[1]`).  The one
        builder of every solve.

        `ts`: a NumPy array (a compile-time constant) or a JAX array (traced: the span and
        the sample times are then arguments of the compiled solve; repeated times at the
        end are allowed, as a padded grid has).  `numbers`: the tolerances and step from
        `split_numbers` (traced), replacing this Module's own.

        Never throws (failures are data: the caller turns `result` into a `Status`) and
        shows no progress meter, so the compiled solve holds no host callback of its own
        (diffrax's checks of the sample times: see above)."""
        saveat = diffrax.SaveAt(subs=[diffrax.SubSaveAt(ts=jnp.asarray(ts, dtype=jnp.float64)),
                                      diffrax.SubSaveAt(t1=True)])  # fmt: skip
        if isinstance(ts, jax.Array):  # traced (or a concrete JAX array): its values
            t0, t1 = ts[0], ts[-1]
        else:
            t0, t1 = float(np.asarray(ts)[0]), float(np.asarray(ts)[-1])
        step = self.dt if self.dt is not None else self.dt0
        if numbers is not None and step is not None:
            step = numbers["step"]
        return _diffeqsolve(
            term,
            self.solver,
            t0,
            t1,
            step,
            y0,
            args=args,
            saveat=saveat,
            stepsize_controller=self.controller(norm, numbers),
            adjoint=self.adjoint,
            event=event,
            max_steps=self.max_steps,
            throw=False,
            progress_meter=diffrax.NoProgressMeter(),
        )


class _Unset:
    def __repr__(self) -> str:
        return "<from options>"


#: default of the keyword arguments that override `options` ("not given")
UNSET: Any = _Unset()


def resolve_options(options: SolverOptions | None, **overrides: Any) -> SolverOptions:
    """`options` (default `SolverOptions()`) with the keyword arguments that were given
    (not `UNSET`) replacing its fields."""
    if options is None:
        options = SolverOptions()
    elif not isinstance(options, SolverOptions):
        raise TypeError(f"options must be a SolverOptions, got {type(options).__name__}")
    given = {k: v for k, v in overrides.items() if v is not UNSET}
    if given.get("solver", 0) is None:  # `solver=None` has always meant the default
        given["solver"] = diffrax.Tsit5()
    if given.get("adjoint", 0) is None:
        given["adjoint"] = diffrax.RecursiveCheckpointAdjoint()
    return options.replace(**given) if given else options

"""The benchmarked problem, shared by every section: the default facility and sine command,
the perturbed batch members (seeded), the simulated horizons and tolerances, the pinned
workers' XLA flags, and the NumPy / Numba baselines' copy of the same problem.  Imports
neither JAX nor ddts_jax at module level (`jax_setup` does, in a worker)."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from _harness import emit

HERE = Path(__file__).resolve().parent
BASELINES = HERE / "baselines"

# ----------------------------------------------------------------------------- configuration
T_BATCH = 2.0  # s simulated per batch member (and for compile / gradient / baselines)
T_TRAJ = 10.0  # s simulated by the single-trajectory timing
RATE_BATCH = 100.0  # Hz output rate in the batch runs (fewer saved samples)
RTOL = 1e-6  # simulate's default; baselines use the same rtol, atol = rtol * typical scale
RK4_DT = 3.6e-3  # Numba RK4 step (performance-notes: within 1e-6 m of a tight reference)
#: the fixed steps of ddts_jax's lean loop that keep the leg lengths within 1e-6 m over 10 s
#: (ddts_jax.step_for_accuracy; measured in benchmarks/matched_accuracy.json)
LEAN_DT = {"tsit5": 5.5e-3, "rk4": 3.6e-3}
PERTURB_KEYS = ("hydraulics.beta_e", "hydraulics.K_c", "friction.F_f", "table.m_T")
PERTURB_NUMBA = ("I_BE", "I_KC", "I_FF", "I_MT")  # numba_model packed indices, same order
PERTURB_AMPL = 0.05  # each member's value x (1 + 0.05 * uniform(-1, 1))
SEED = 20240611
#: the 20 parameters of the gradient / Jacobian timings (raw values, SI units).
GRAD_KEYS = (
    "hydraulics.beta_e",
    "hydraulics.A_1",
    "hydraulics.A_2",
    "hydraulics.V_01",
    "hydraulics.V_02",
    "hydraulics.K_c",
    "hydraulics.C_p",
    "friction.B_p",
    "friction.F_f",
    "friction.v_bw",
    "servo.K_f",
    "servo.K_rc",
    "servo.K_r",
    "servo.K_g",
    "servo.K_pf",
    "servo.omega_v",
    "table.m_T",
    "table.I_xx",
    "table.I_yy",
    "table.I_zz",
)


def _worker_flags() -> str:
    """The flags of the sweep's pinned workers (ddts_jax/runtime/_workers.py, which this measurement
    justifies), read from the file so that this parent process never imports jax."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "ddts_jax" / "runtime" / "_workers.py"
    spec = importlib.util.spec_from_file_location("_ddts_workers", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.WORKER_XLA_FLAGS


#: flags of the pinned one-core worker processes (set before they import jax).
PAIR_XLA_FLAGS = _worker_flags()
N_PAIR = 2  # processes in the one-process-per-core measurement


def repeats_for(B: int) -> int:
    """Timed repeats per batch size (fewer for the long runs)."""
    return 5 if B <= 16 else 3 if B <= 256 else 2 if B <= 1024 else 1


def warmup_for(B: int) -> bool:
    """An untimed run after compile for the cheap batch sizes."""
    return B <= 256


def perturbation_factors(B: int):
    """(B, 4) factors 1 + 0.05 U(-1, 1), seeded; rows are a prefix of any larger B's."""
    import numpy as np

    rng = np.random.default_rng(SEED)
    return 1.0 + PERTURB_AMPL * rng.uniform(-1.0, 1.0, size=(B, len(PERTURB_KEYS)))


def jax_setup():
    t = time.perf_counter()
    import jax

    try:  # no persistent compilation cache: every compile time is a real compile
        jax.config.update("jax_enable_compilation_cache", False)
    except Exception:  # noqa: BLE001 - option absent in some versions
        pass
    import ddts_jax as d

    return jax, d, time.perf_counter() - t


def grad_theta(d, params):
    """(theta0, with_theta): the `GRAD_KEYS` values of `params` as one array, and
    `with_theta(theta, p)`, p with those keys set from theta (the gradient benchmarks'
    parameter vector)."""
    import jax.numpy as jnp

    theta0 = jnp.stack([jnp.asarray(d.get_value(params, k)) for k in GRAD_KEYS])

    def with_theta(theta, p):
        for i, key in enumerate(GRAD_KEYS):
            p = d.set_value(p, key, theta[i])
        return p

    return theta0, with_theta


def perturbed(d, params, f):
    for i, key in enumerate(PERTURB_KEYS):
        params = d.set_value(params, key, d.get_value(params, key) * f[i])
    return params


def solver_name() -> str:
    try:
        from ddts_jax.solving._simulate import default_solver

        return type(default_solver()).__name__
    except Exception:  # noqa: BLE001
        return "simulate default"


def baseline_problem():
    """numpy_model / numba_model on the same files as ddts_jax.load_params()/load_command()."""
    import importlib.util

    if str(BASELINES) not in sys.path:
        sys.path.insert(0, str(BASELINES))
    import numba_model as nb
    import numpy_model as nm

    spec = importlib.util.find_spec("ddts_jax")  # locates the package without importing it
    data = Path(list(spec.submodule_search_locations)[0]) / "data"
    P = nm.load_facility(data / "ddts_reference.toml")
    C = nm.load_command(data / "command_sine.toml")
    return nm, nb, P, C


def w_y0(a: dict) -> None:
    """The closed-loop equilibrium initial state of each perturbed member, flat 90-vectors
    (for the Numba baselines, so that every implementation solves the same problems)."""
    jax, d, _ = jax_setup()
    import numpy as np

    params, command = d.load_params(), d.load_command()
    f = perturbation_factors(a["B"])
    y0 = jax.jit(
        jax.vmap(lambda fi: d.initial_state(perturbed(d, params, fi), command).to_flat())
    )(f)
    np.save(a["path"], np.asarray(y0))
    emit("y0", {"shape": list(y0.shape)})

"""Test-signal commands (issue 23 item 1): chirp, multisine, band-limited random."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import signal as sps

import ddts_jax
from ddts_jax._errors import ParameterError
from ddts_jax.io import load_command, save_command
from ddts_jax.model import _signals as sig

X0 = np.array([-2.69, 0, 0, 0, 0, 0])

HEAD = "[command]\nx_I0 = -2.69\ny_I0 = 0.0\nz_I0 = 0.0\ntheta_0 = 0.0\npsi_0 = 0.0\nphi_0 = 0.0\n"
FILES = {
    "chirp": 'type = "chirp"\nf_start = 1.0\nf_end = 20.0\nduration = 4.0\ntaper = 0.5\n'
             'sweep = "log"\namp_x_I = 0.002\namp_phi = 0.001\n',
    "multisine": 'type = "multisine"\nf_start = 1.0\nf_end = 30.0\ndf = 0.5\nduration = 4.0\n'
                 'phases = "schroeder"\nrms_y_I = 0.001\nslope = -20.0\n',
    "random": 'type = "random"\nf_start = 1.0\nf_end = 30.0\nduration = 8.0\nseed = 7\n'
              'rms_x_I = 0.001\nrms_y_I = 0.001\nrms_z_I = 0.001\ntaper = 0.25\n',
}


def _write(tmp_path, name, body):
    p = tmp_path / f"{name}.toml"
    p.write_text(HEAD + body)
    return p


def _commands(tmp_path):
    return {k: load_command(_write(tmp_path, k, v)) for k, v in FILES.items()}


def test_rate_and_acceleration_are_the_derivatives_of_the_pose(tmp_path):
    cmds = {**_commands(tmp_path),
            "chirp_linear": sig.chirp(X0, [0, 0.001, 0, 0.01, 0, 0], 2.0, 9.0, 3.0, taper=0.4)}
    ts = jnp.array([0.05, 0.3, 0.45, 1.3, 2.2, 2.75, 2.95, 3.9])
    for name, c in cmds.items():
        traj = jax.jit(jax.vmap(c.trajectory))
        pose, rate, acc = traj(ts)
        d_pose = jax.vmap(jax.jacfwd(c.pose))(ts)
        d_rate = jax.vmap(jax.jacfwd(lambda t, c=c: c.trajectory(t)[1]))(ts)
        scale_r, scale_a = np.abs(rate).max() + 1e-30, np.abs(acc).max() + 1e-30
        assert np.abs(rate - d_pose).max() < 1e-9 * scale_r, name
        assert np.abs(acc - d_rate).max() < 1e-9 * scale_a, name
        # at rest before the start and after the end
        p_out, r_out, a_out = c.trajectory(-0.5)
        assert np.allclose(p_out, X0) and not np.any(r_out) and not np.any(a_out), name


def test_taper_starts_from_rest():
    c = sig.chirp(X0, np.full(6, 0.001), 1.0, 10.0, 2.0, taper=0.3)
    pose, rate, acc = c.trajectory(1e-9)
    assert np.allclose(pose, X0, atol=1e-15) and np.abs(rate).max() < 1e-12
    # without a taper the rate jumps at t = 0 (a * 2 pi f0)
    c0 = sig.chirp(X0, np.full(6, 0.001), 1.0, 10.0, 2.0)
    assert np.allclose(c0.trajectory(1e-12)[1], 0.001 * 2 * np.pi * 1.0, rtol=1e-6)


@pytest.mark.parametrize("sweep", ["linear", "log"])
def test_chirp_frequency_runs_from_start_to_end(sweep):
    c = sig.chirp(X0, np.full(6, 1.0), 2.0, 32.0, 4.0, sweep=sweep)
    f = c.instantaneous_frequency(np.array([0.0, 2.0, 4.0]))
    mid = 17.0 if sweep == "linear" else 8.0  # arithmetic or geometric mean
    assert np.allclose(f, [2.0, mid, 32.0], rtol=1e-12)
    # and the pose oscillates at it: zero crossings counted over [0, T] = 2 * cycles
    t = np.linspace(0, 4.0, 200001)
    y = np.asarray(jax.vmap(c.pose)(jnp.asarray(t)))[:, 1]
    cycles = 17.0 * 4.0 if sweep == "linear" else (32.0 - 2.0) * 4.0 / np.log(16.0)
    crossings = np.count_nonzero(np.diff(np.signbit(y)))
    assert abs(crossings - 2 * cycles) <= 2


def test_random_is_band_limited_uncorrelated_with_exact_rms():
    T, fs = 20.0, 400.0
    c = sig.band_limited_random(X0, [1e-3, 2e-3, 1e-3, 0, 0, 0.01], 1.0, 30.0, T, seed=3)
    t = np.arange(int(T * fs)) / fs
    y = np.asarray(jax.vmap(c.pose)(jnp.asarray(t))) - X0
    rms = np.sqrt((y**2).mean(axis=0))
    assert np.allclose(rms, [1e-3, 2e-3, 1e-3, 0, 0, 0.01], rtol=1e-9, atol=1e-15)
    corr = np.corrcoef(y[:, [0, 1, 2, 5]].T)
    assert np.abs(corr - np.eye(4)).max() < 0.1  # independent axes
    f, p = sps.welch(y[:, 0], fs=fs, nperseg=1024)
    inband = (f > 2) & (f < 29)
    out = f > 40
    assert p[out].max() < 1e-6 * p[inband].mean()
    assert p[inband].std() / p[inband].mean() < 0.5  # flat (to the estimate's scatter)
    # reproducible from the seed; another seed gives another signal
    again = sig.band_limited_random(X0, [1e-3, 2e-3, 1e-3, 0, 0, 0.01], 1.0, 30.0, T, seed=3)
    other = sig.band_limited_random(X0, [1e-3, 2e-3, 1e-3, 0, 0, 0.01], 1.0, 30.0, T, seed=4)
    assert np.array_equal(np.asarray(again.sin_coef), np.asarray(c.sin_coef))
    assert np.array_equal(np.asarray(again.cos_coef), np.asarray(c.cos_coef))
    assert not np.allclose(np.asarray(other.sin_coef)[:, 0], np.asarray(c.sin_coef)[:, 0])


def test_multisine_lines_slope_and_crest_factor():
    c = sig.multisine(X0, [1e-3] * 6, 1.0, 30.0, 0.25, 4.0)
    f = np.asarray(c.frequency_hz)
    assert np.allclose(f, 0.25 * np.arange(4, 121))
    assert np.allclose(c.rms(), 1e-3)
    cf_s = c.crest_factor()
    rnd = sig.multisine(X0, [1e-3] * 6, 1.0, 30.0, 0.25, 4.0, phases="random", seed=1)
    cf_r = rnd.crest_factor()
    # Schroeder phases: a low crest factor (a single sine has sqrt 2 = 1.41); random: higher
    assert np.all(cf_s < 1.9) and np.all(cf_s > 1.3)
    assert np.all(cf_r > cf_s)
    sloped = sig.multisine(X0, [1e-3] * 6, 1.0, 30.0, 0.25, 4.0, slope=-20.0)
    A = sloped.amplitudes()[:, 0]
    assert np.allclose(A * f, A[0] * f[0])  # -20 dB/decade: amplitude ~ 1/f
    assert "crest" in c.describe()


def test_files_round_trip_and_params_lists_the_keys(tmp_path, capsys):
    for name, c in _commands(tmp_path).items():
        assert ddts_jax.model._commands.command_type_name(c) == name
        out = tmp_path / f"saved_{name}.toml"
        save_command(c, out)
        back = load_command(out)
        ts = jnp.linspace(0.0, 4.0, 37)
        a, b = jax.vmap(c.pose)(ts), jax.vmap(back.pose)(ts)
        assert np.array_equal(np.asarray(a), np.asarray(b)), name
    from ddts_jax.cli import main

    assert main(["params", "--command-keys"]) == 0
    text = capsys.readouterr().out
    for key in ("command.f_start", "command.sweep", "command.phases", "command.seed",
                "command.rms_x_I", "command.amp_phi", "command.df", "command.taper"):
        assert key in text, key
    p = _write(tmp_path, "r", FILES["random"])
    assert main(["params", "--command-keys", "--command", str(p)]) == 0
    assert "crest" in capsys.readouterr().out


@pytest.mark.parametrize("body, key, what", [
    ('type = "chirp"\nf_start = 5.0\nf_end = 2.0\nduration = 1.0\n', "command.f_end", "exceed"),
    ('type = "chirp"\nf_start = 1.0\nf_end = 2.0\nduration = 1.0\nsweep = "cubic"\n',
     "command.sweep", "one of"),
    ('type = "random"\nf_start = 1.0\nf_end = 2.0\nduration = 1.0\nseed = 1.5\n',
     "command.seed", "integer"),
    ('type = "random"\nf_start = 1.0\nf_end = 2.0\nduration = 4.0\n', "command.seed",
     "missing"),
    ('type = "multisine"\nf_start = 1.0\nf_end = 2.0\ndf = 0.1\nduration = 1.0\ntaper = 0.8\n',
     "command.taper", "duration/2"),
    ('type = "multisine"\nf_start = 1.0\nf_end = 2.0\ndf = 0.1\nduration = 1.0\nrms_x = 1.0\n',
     "command.rms_x", "did you mean"),
    ('type = "multisine"\nf_start = 1.1\nf_end = 1.2\ndf = 0.5\nduration = 1.0\n',
     "command.df", "no line"),
    ('type = "random"\nf_start = 1.0\nf_end = 2.0\nduration = 1.0\nseed = 1\nrms_psi = -1.0\n',
     "command.rms_psi", "negative"),
])
def test_bad_signal_files_give_one_line_errors(tmp_path, capsys, body, key, what):
    p = _write(tmp_path, "bad", body)
    with pytest.raises(ParameterError) as err:
        load_command(p)
    msg = str(err.value)
    assert str(p) in msg and key in msg and what in msg and "\n" not in msg
    from ddts_jax.cli import main

    assert main(["params", "--command-keys", "--command", str(p)]) == 2
    e = capsys.readouterr().err
    assert key in e and e.count("\n") == 1 and "Traceback" not in e

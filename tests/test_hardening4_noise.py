"""Issue 28 items 16 and 18: the chain's frequency under torque noise, and the 1-DOF response fit's coverage."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

import osc_env  # noqa: F401  (registers the ids)
from osc_env.chain.dynamics import compensation
from osc_env.chain.experiment import Experiment
from osc_env.chain.robot import ChainParams
from osc_env.plant.config import ExperimentConfig

SEEDS = list(range(8))


def _noisy(n: int, torque_noise: float = 1e-2, **options: float) -> Experiment:
    """The chain env's experiment (`OscId-{n}dof`'s defaults) with torque noise: `--env-option torque_noise=...`."""
    return Experiment(ChainParams.make(n), ExperimentConfig(torque_noise=torque_noise, **options))


def _frequencies(exp: Experiment, factors: np.ndarray, engine: str = "mujoco") -> np.ndarray:
    """(seeds, n) the measured frequencies of `factors` over `SEEDS` (none of these fall)."""
    runs = exp.with_engine(engine).run_batch(np.tile(factors, (len(SEEDS), 1)), seeds=SEEDS)
    assert not any(r.fell for r in runs)
    return np.array([r.frequency for r in runs])


def test_item16_one_link_under_torque_noise_reads_its_clean_frequency() -> None:
    """Item 16: `OscId-1dof` at 1.02 with `torque_noise=1e-2` read 1.19 rad/s (2.2 times the clean 0.542: the rate
    crossings chattered on the per-step rate change noisy torques cause, 5e-4 rad/s, 50 times the motion floor).
    With that process noise in the rate band the mean over 8 seeds is within 15% of the clean reading."""
    exp = _noisy(1)
    f = np.array([1.02])
    clean = dataclasses.replace(exp.config, torque_noise=0.0)
    reference = Experiment(exp.params, clean).run(f).frequency[0]
    assert reference == pytest.approx(exp.linear_frequencies(f)[0], rel=1e-3)
    noisy = _frequencies(exp, f)[:, 0]
    assert 0.95 * reference <= noisy.mean() <= 1.15 * reference, (noisy, reference)
    assert noisy.max() < 1.7 * reference


def test_item16_three_links_under_torque_noise_read_no_faster_than_their_fastest_mode() -> None:
    """Item 16: `OscId-3dof` at all 1.02 with `torque_noise=1e-2` read [1.6, 2.2, 2.0] rad/s, above its fastest
    linear mode (1.45 rad/s): crossings no motion of the chain makes (a sum of its modes crosses zero no faster
    than its fastest one). With the process-noise band every joint reads at most 1.1 times the fastest mode; what
    stays above the clean [0.31, 0.50, 0.61] is real motion: the noise drives the faster modes to 10-25 times the
    push's rate amplitude (docs/method.md section 4)."""
    exp = _noisy(3)
    f = np.full(5, 1.02)
    top = exp.linear_frequencies(f).max()
    clean = Experiment(exp.params, dataclasses.replace(exp.config, torque_noise=0.0)).run(f).frequency
    noisy = _frequencies(exp, f)
    assert np.all(noisy <= 1.1 * top), (noisy, top)
    assert np.all(noisy.mean(axis=0) >= clean)


def test_item16_compiled_engine_measures_with_the_same_band() -> None:
    """Item 16: the compiled engine takes the same process-noise band (`ExperimentConfig.bands`' `process`), so both
    engines agree on the noisy chain as they do on the clean one (one experiment each, and a batch)."""
    exp = _noisy(3)
    f = np.full(5, 1.02)
    a, b = _frequencies(exp, f), _frequencies(exp, f, "compiled")
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=0)
    one = exp.run(f, seed=3).frequency
    np.testing.assert_allclose(exp.with_engine("compiled").run(f, seed=3).frequency, one, rtol=1e-12, atol=0)


def test_item16_rate_jitter_is_mujocos_one_step_response() -> None:
    """Item 16: the process noise of the band against MuJoCo: one step of a torque impulse moves the rates by
    dt M^-1 tau (mj_fullM at upright), and an angle reading off by dq moves the compensation by its gravity
    stiffness, a finite difference of `compensation`."""
    rng = np.random.default_rng(5)
    params = ChainParams.make(3, lengths=rng.uniform(0.5, 1.5, 3), masses=rng.uniform(0.5, 2.0, 3))
    dt, tn, an = 1 / 60, 1e-2, 1e-4
    exp = Experiment(params, ExperimentConfig(torque_noise=tn, angle_noise=an, rate_noise=1e-3))
    f = np.array([1.3, 0.9, 1.1, 1.2, 0.8])
    d = mujoco.MjData(exp.model)
    mujoco.mj_forward(exp.model, d)
    m = np.zeros((3, 3))
    mujoco.mj_fullM(exp.model, d, m)
    mi = np.linalg.inv(m)
    h = 1e-6
    g = np.column_stack(
        [(compensation(exp.lumped, h * e, np.zeros(3), f) - compensation(exp.lumped, -h * e, np.zeros(3), f)) / (2 * h)
         for e in np.eye(3)]
    )  # fmt: skip
    expected = dt * np.sqrt(np.diag(tn**2 * mi @ mi.T + an**2 * mi @ g @ g.T @ mi.T))
    got = exp.lumped.rate_jitter(f[None], angle_noise=an, torque_noise=tn, timestep=dt)[0]
    np.testing.assert_allclose(got, expected, rtol=1e-6)
    assert exp.process_noise(f[None])[0, 0] == got.max()


def test_item16_noiseless_bands_are_unchanged_to_the_bit() -> None:
    """Item 16: without torque and angle noise the process noise is 0 and the bands are the reading noise's alone,
    bit for bit (the noiseless benchmark does not move); a huge torque noise gives a band, not an OverflowError."""
    rng = np.random.default_rng(2)
    pushes = rng.uniform(-1, 1, (3, 6)) * 10.0 ** rng.uniform(-6, -1, (1, 6))
    factors = rng.uniform(0.8, 1.6, (6, 5))
    for cfg in (ExperimentConfig(), ExperimentConfig(rate_noise=1e-3)):
        exp = Experiment(ChainParams.make(3), cfg)
        process = exp.process_noise(factors)
        assert process.shape == (1, 6) and not process.any()
        for old, new in zip(cfg.bands(pushes), cfg.bands(pushes, process=process), strict=True):
            assert np.array_equal(old, new)
        floor = 1e-3 * abs(pushes).max(axis=0, keepdims=True)
        assert np.array_equal(cfg.bands(pushes)[1], np.maximum(3.0 * cfg.rate_noise, floor))
    huge = _noisy(2, torque_noise=1e300)
    band = huge.config.bands(np.full((2, 1), 0.01), process=huge.process_noise(np.ones((1, 3))))[1]
    assert band.shape == (1, 1) and 1e299 < band[0, 0] < np.inf

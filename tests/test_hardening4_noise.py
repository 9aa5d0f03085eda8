"""Issue 28 items 16 and 18: the chain's frequency under torque noise, and the 1-DOF response fit's coverage."""

from __future__ import annotations

import dataclasses
from typing import Any

import mujoco
import numpy as np
import pytest
from scipy.signal import oaconvolve

import osc_env  # noqa: F401  (registers the ids)
from osc_env.chain.dynamics import compensation
from osc_env.chain.experiment import Experiment
from osc_env.chain.robot import ChainParams
from osc_env.plant.config import ExperimentConfig
from search.base import Readings, run_search
from search.bench.box import draw_box
from search.bench.plan import noise_options
from search.objective import Objective
from search.registry import make_strategy
from search.response.estimator import INSTRUMENT_GAP, Kinematics, fit, instrument_kernel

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


def _response_fit(seed: int, noise: float, env: str = "OscId-1dof", budget: int = 100) -> tuple[Any, Any]:
    """`oscid bench --strategies response-fit --envs <env> --noise <noise>`'s run of one seed: (result, strategy)."""
    objective = Objective(env, env_kwargs=noise_options(noise, {}), nthread=1, seed=seed)
    low, high = draw_box(seed, objective.space.dim)
    strategy = make_strategy("response-fit", space=objective.space, low=low, high=high, budget=budget, seed=seed)
    return run_search(strategy, objective), strategy


def test_item18_instruments_use_only_readings_two_steps_before_their_equation() -> None:
    """Item 18: the predetermined instrument of equation m + L - 1 (the one the rows' kernel of L ends on) does not
    move when any instrument row from m + L - 2 on changes, and moves with the row at m + L - 3."""
    rng = np.random.default_rng(0)
    for length in (3, 7, 41, 401):
        kern = instrument_kernel(length)
        assert kern.shape == (length,) and kern[:INSTRUMENT_GAP].sum() == 0.0 and kern.sum() == pytest.approx(1.0)
        z = rng.standard_normal((length + 20, 1, 2))
        m = 10
        base = oaconvolve(z, kern[:, None, None], mode="valid", axes=0)[m]
        later = z.copy()
        later[m + length - 2 :] += 1.0
        moved = oaconvolve(later, kern[:, None, None], mode="valid", axes=0)[m]
        np.testing.assert_allclose(moved, base, rtol=0, atol=1e-12)  # FFT convolution: round-off only
        earlier = z.copy()
        earlier[m + length - 3] += 1.0
        assert np.all(np.abs(oaconvolve(earlier, kern[:, None, None], mode="valid", axes=0)[m] - base) > 1e-6)


def test_item18_noiseless_fits_keep_their_instruments_and_both_are_exact() -> None:
    """Item 18: a noiseless response fit pools with the equations' own instruments, as before (the noiseless
    benchmark's bits do not move); a noisy one-link fit with predetermined instruments, a noisy 3-DOF one with its
    own. Both kinds are exact without noise."""
    clean, strategy = _response_fit(0, 0.0, budget=4)
    assert not strategy._pool.predetermined and abs(clean.best_factors[0] - 1.0) < 1e-12
    _, noisy = _response_fit(0, 1e-4, budget=2)
    assert noisy._pool.predetermined
    _, three = _response_fit(0, 1e-4, env="OscId-3dof", budget=1)  # weak there: docs/method.md section 9
    assert not three._pool.predetermined
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=2000))
    f = np.array([[1.3, 1.2, 1.1], [1.1, 1.25, 0.9], [1.2, 1.05, 1.2]])
    recs = [Readings(r.factors, r.qpos, r.qvel) for r in exp.run_batch(f, record=True)]
    kin = Kinematics(exp.params.lengths, exp.config.timestep, float(-exp.model.opt.gravity[2]))
    for predetermined in (False, True):
        est = fit(recs, kin, predetermined=predetermined)
        np.testing.assert_allclose(est.factors[:2], 1.0, rtol=0, atol=1e-10)


@pytest.mark.slow  # 16 runs of 100 experiments: about 6 minutes on 2 cores
def test_item18_one_link_response_fit_is_covered_at_noise_1e3() -> None:
    """Item 18: `response-fit` on OscId-1dof at --noise 1e-3, seeds 0-15: |error| / std had a root mean square of
    1.69 and 14 of the 16 errors were positive (mean 2.3e-4 against stds of 1.4e-4 to 3.1e-4): the equations'
    own filtered instruments held the noise of their residuals (errors in variables, and the feedback of each
    step's noise into the later motion the two-sided filter pairs it with). With predetermined instruments the
    root mean square is at most 1.2 and the signs are not one-sided, unless the fit says it is biased."""
    z, signs = [], []
    for seed in range(16):
        result, _ = _response_fit(seed, 1e-3)
        if "biased" in result.flags:
            continue
        err = result.best_factors[0] - 1.0
        z.append(err / result.uncertainty[0])
        signs.append(err > 0)
    assert len(z) >= 12
    assert np.sqrt(np.mean(np.square(z))) <= 1.2, z
    assert 0.25 <= np.mean(signs) <= 0.75, z

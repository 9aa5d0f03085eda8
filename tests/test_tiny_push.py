"""A tiny push is measured finitely and alike by both engines, or refused below what floating point resolves.

The closed loop is linear in the push's scale near upright, so a push of
1e-200 rad/s must measure the frequencies of a push of 1e-8 (the reference
here). The meter reads crossings from signs: the product of two samples
below 1e-154 underflows to zero, which hid every crossing and gave
frequencies of inf (events at time 0) and a reward of -inf.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest

import osc_env
from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams
from osc_env.plant.measure import Meter, resolved_push

FACTORS = np.array([1.2, 1.1, 1.05, 1.0, 1.0])
ENGINES = ["mujoco", "compiled"]


@pytest.fixture(scope="module", autouse=True)
def _register() -> None:
    osc_env.register_envs()


def step(engine: str, **options: object) -> dict:
    env = gym.make("OscId-3dof", steps=2000, engine=engine, **options)
    env.reset(seed=0)
    _, reward, *_, info = env.step(FACTORS)
    return dict(info, reward=reward)


@pytest.mark.parametrize("tiny,reference", [(dict(push=[1e-200, 0, 0]), dict(push=[1e-8, 0, 0]))])
def test_tiny_push_measures_the_linear_frequencies_in_both_engines(tiny: dict, reference: dict) -> None:
    ref = step("mujoco", **reference)
    for engine in ENGINES:
        got = step(engine, **tiny)
        assert math.isfinite(got["reward"]) and not got["fell"]
        np.testing.assert_array_equal(got["periods"], ref["periods"])
        np.testing.assert_allclose(got["frequency"], ref["frequency"], rtol=1e-9)


def test_tiny_tip_impulse_agrees_between_engines_and_with_a_larger_one() -> None:
    ref = step("mujoco", tip_impulse=[1e-6, 0])
    for engine in ENGINES:
        got = step(engine, tip_impulse=[1e-300, 0])
        assert math.isfinite(got["reward"])
        np.testing.assert_array_equal(got["periods"], ref["periods"])
        np.testing.assert_allclose(got["frequency"], ref["frequency"], rtol=1e-9)


@pytest.mark.parametrize("engine", ENGINES)
def test_tiny_push_in_the_vector_env(engine: str) -> None:
    envs = gym.make_vec("OscId-3dof", num_envs=2, steps=2000, engine=engine, push=[1e-200, 0, 0])
    envs.reset(seed=0)
    _, rewards, *_ = envs.step(np.stack([FACTORS, FACTORS * [1.01, 1, 1, 1, 1]]))
    assert np.all(np.isfinite(rewards))
    ref = step("mujoco", push=[1e-8, 0, 0])
    assert abs(rewards[0] - ref["reward"]) <= 1e-9 * abs(ref["reward"])


def test_push_below_what_floating_point_resolves_is_refused_naming_value_and_floor() -> None:
    floor = resolved_push(1 / 60)
    assert 4e-306 < floor < 5e-306  # the smallest normal double times pi / dt
    for options in (dict(push=[1e-307, 0, 0]), dict(push=[0, -floor / 2, 0])):
        with pytest.raises(
            ValueError, match=r"push \[.*\]: it moves the arm less than floating point resolves.*4\.19e-306"
        ):
            gym.make("OscId-3dof", **options)
        with pytest.raises(ValueError, match="less than floating point resolves"):
            gym.make_vec("OscId-3dof", num_envs=2, **options)
    with pytest.raises(ValueError, match=r"tip_impulse \[1e-309, 0.0\] gives the push .*4\.19e-306"):
        gym.make("OscId-3dof", tip_impulse=[1e-309, 0])
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=600))
    with pytest.raises(ValueError, match="less than floating point resolves"):
        exp.run([1.1, 1.1, 1.0], push=[1e-310, 0])
    with pytest.raises(ValueError, match="less than floating point resolves"):
        exp.run_batch(np.ones((2, 3)), pushes=[[0.01, 0], [1e-310, 0]])
    assert exp.run([1.1, 1.1, 1.0], push=[0.0, 0.0]).frequency.tolist() == [0.0, 0.0]  # no push: no motion
    at_floor, above = exp.run([1.3, 1.2, 1.0], push=[floor, 0]), exp.run([1.3, 1.2, 1.0], push=[1e-6, 0])
    assert at_floor.periods[0] > 0  # the floor itself is measured
    np.testing.assert_allclose(at_floor.frequency, above.frequency, rtol=1e-9)


def test_meter_counts_crossings_of_tiny_samples_as_of_large_ones() -> None:
    """Sign changes read from signs: scaling the samples by 1e-200 changes no count and no time."""
    t = np.arange(1, 301) / 60
    wave = np.sin(2.0 * t + 0.3)[:, None, None] * np.array([1.0, -0.5])[None, :, None]  # (K, n=2, N=1)
    out = {}
    for scale in (1.0, 1e-200, 1e-300):
        meter = Meter(np.zeros((2, 1)), scale * np.ones((2, 1)), 1 / 60, band_q=1e-3 * scale, band_v=1e-3 * scale)
        meter.update(scale * wave, scale * np.gradient(wave, axis=0), 1, np.ones((300, 1), dtype=bool))
        out[scale] = meter.results()
    periods, freq, below, amp = out[1.0]
    assert np.all(periods > 0) and np.all(np.isfinite(freq)) and np.all(freq > 0)
    for scale in (1e-200, 1e-300):
        np.testing.assert_array_equal(out[scale][0], periods)
        np.testing.assert_allclose(out[scale][1], freq, rtol=1e-14)
        np.testing.assert_array_equal(out[scale][2], below)
        np.testing.assert_allclose(out[scale][3] / scale, amp, rtol=1e-14)


def test_bench_never_reports_an_infinite_best_value(monkeypatch: pytest.MonkeyPatch) -> None:
    """A run whose answer measured inf is recorded as a failed run with one line naming the value."""
    from search.bench.record import RunSpec
    from search.bench.run import run_one
    from search.objective import Objective

    monkeypatch.setattr(Objective, "value", lambda self, result, *, steps=None: math.inf)
    row, _ = run_one(RunSpec("random", "OscId-1dof", 0, 3, {"steps": 100}))
    assert row.failed and "objective value is inf, not a measurement" in row.error

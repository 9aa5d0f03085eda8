"""The learner's route: OscIdUnit-* (float32 actions in [-1, 1]) works with stable-baselines3's defaults."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import oscid_ids

from osc_env.envs.wrappers import UnitAction


@pytest.mark.parametrize("env_id", oscid_ids("osc_env.envs.wrappers"))
def test_unit_env_passes_both_checkers_without_warnings(env_id: str) -> None:
    from gymnasium.utils.env_checker import check_env
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(gym.make(env_id, steps=200))
        sb3_check_env(gym.make(env_id, steps=200), warn=True)
    # Gymnasium's checker notes that it checks a wrapped env (the route is a wrapper); nothing else may warn.
    assert [str(w.message) for w in caught if "is different from the unwrapped version" not in str(w.message)] == []


def test_unit_action_maps_onto_the_factor_box_and_back() -> None:
    env = gym.make("OscIdUnit-3dof", steps=100)
    assert env.action_space == gym.spaces.Box(-1.0, 1.0, (5,), np.float32)
    wrapper = env
    while not isinstance(wrapper, UnitAction):
        wrapper = wrapper.env
    np.testing.assert_array_equal(wrapper.to_factors(np.array([-1.0, -0.5, 0.0, 0.5, 1.0])), [0.5, 1.0, 1.5, 2.0, 2.5])
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.float32([-0.5] * 5))  # every factor exactly 1.0
    np.testing.assert_array_equal(info["factors"], np.ones(5))
    plain = gym.make("OscId-3dof", steps=100)
    plain.reset(seed=0)
    assert plain.step(np.ones(5))[1] == reward
    for bad, message in (
        (np.float32([1.5, 0, 0, 0, 0]), r"action must be finite and in \[-1, 1\], got \[1.5, 0.0, 0.0, 0.0, 0.0\]"),
        (np.zeros(4), r"action must have shape \(5,\), got shape \(4,\)"),
        ("left", "action must be 5 numbers in"),
    ):
        with pytest.raises(ValueError, match=message):
            wrapper.action(bad)


@pytest.mark.slow  # 7 s; PPO itself stays in the default run (test_contracts' rl-ppo, test_rl's smoke tests)
def test_ppo_with_default_settings_improves_over_its_first_policy() -> None:
    """PPO("MlpPolicy", gym.make("OscIdUnit-1dof")), seeded, with only a shorter rollout (64 instead of 2048)
    so that 1024 experiments make 16 updates. The policy's expected reward (common random numbers: the
    same 256 standard normal draws before and after) must improve by a wide margin."""
    from stable_baselines3 import PPO

    torch.set_num_threads(1)
    env = gym.make("OscIdUnit-1dof", steps=300)
    wrapper = env
    while not isinstance(wrapper, UnitAction):
        wrapper = wrapper.env
    z = np.random.default_rng(1).standard_normal((256, 1))

    def expected_reward(model: PPO) -> float:
        dist = model.policy.get_distribution(torch.zeros((1, 5))).distribution
        mean, std = dist.mean.detach().numpy()[0], dist.stddev.detach().numpy()[0]
        factors = wrapper.to_factors(np.clip(mean + std * z, -1.0, 1.0))
        results = env.unwrapped.experiment.run_batch(factors)
        return float(np.mean([env.unwrapped.score(r) for r in results]))

    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu")
    first = expected_reward(model)
    model.learn(1024)
    last = expected_reward(model)
    # Measured: -41.8 (half the first policy's samples clip below the cliff and fall) to -18.8.
    assert last > first + 10, (first, last)

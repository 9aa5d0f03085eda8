"""The vector env: Gymnasium's vector contract, and equality with N single envs."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics

import osc_env
from osc_env.vector_env import OscIdVectorEnv

ENV_IDS = sorted(osc_env.ENV_IDS)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec_uses_the_batched_entry_point(env_id: str) -> None:
    envs = gym.make_vec(env_id, num_envs=5, steps=400)
    assert isinstance(envs.unwrapped, OscIdVectorEnv)
    single = gym.make(env_id, steps=400)
    assert envs.single_action_space == single.action_space
    assert envs.single_observation_space == single.observation_space
    assert envs.action_space == gym.vector.utils.batch_space(single.action_space, 5)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_vector_equals_single_envs_to_the_bit(env_id: str) -> None:
    num = 6
    envs = gym.make_vec(env_id, num_envs=num, steps=1200)
    obs, _ = envs.reset(seed=5)
    assert envs.observation_space.contains(obs)
    envs.action_space.seed(5)
    for _ in range(2):  # the second step follows the same-step autoreset
        actions = envs.action_space.sample()
        actions[0, 0] = 0.7  # one of them falls
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        assert obs.shape == (num, envs.single_observation_space.shape[0]) and not obs.any()
        assert terminated.all() and not truncated.any()
        assert rewards.dtype == np.float64 and np.all(np.isfinite(rewards))
        assert envs.observation_space.contains(infos["final_obs"])
        for i in range(num):
            env = gym.make(env_id, steps=1200)
            env.reset(seed=5)
            s_obs, s_rew, *_, s_info = env.step(actions[i])
            assert np.array_equal(infos["final_obs"][i], s_obs)
            assert rewards[i] == s_rew
            assert np.array_equal(infos["frequency"][i], s_info["frequency"])
            assert infos["fell"][i] == s_info["fell"] and infos["fall_step"][i] == s_info["fall_step"]
    assert infos["fell"][0]


def test_vector_wrappers_and_determinism() -> None:
    runs = []
    for _ in range(2):
        envs = RecordEpisodeStatistics(gym.make_vec("OscId-2dof", num_envs=3, steps=300))
        envs.reset(seed=1)
        envs.action_space.seed(1)
        _, rewards, *_, infos = envs.step(envs.action_space.sample())
        assert "episode" in infos and np.array_equal(infos["episode"]["l"], [1, 1, 1])
        runs.append(rewards)
    assert np.array_equal(runs[0], runs[1])


def test_vector_bad_input() -> None:
    envs = gym.make_vec("OscId-1dof", num_envs=2, steps=100)
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 1\)"):
        envs.step(np.ones((3, 1)))
    with pytest.raises(ValueError, match="outside the box"):
        envs.step(np.array([[1.1], [9.0]]))
    with pytest.raises(ValueError, match="num_envs must be an integer >= 1"):
        OscIdVectorEnv(0, n_links=1)

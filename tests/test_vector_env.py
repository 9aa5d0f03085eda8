"""The vector env: Gymnasium's vector contract, and equality with N single envs."""

import gymnasium as gym
import numpy as np
import pytest
from conftest import oscid_ids
from gymnasium.vector import AutoresetMode
from gymnasium.wrappers.vector import RecordEpisodeStatistics

from osc_env.envs.vector import OscIdVectorEnv

ENV_IDS = oscid_ids("osc_env.envs.chain")  # the chain ids, as registered


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_make_vec_uses_the_batched_entry_point(env_id: str) -> None:
    envs = gym.make_vec(env_id, num_envs=5, steps=400)
    assert isinstance(envs.unwrapped, OscIdVectorEnv)
    single = gym.make(env_id, steps=400)
    assert envs.single_action_space == single.action_space
    assert envs.single_observation_space == single.observation_space
    assert envs.action_space == gym.vector.utils.batch_space(single.action_space, 5)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP


NOISE = {"angle_noise": 1e-4, "rate_noise": 1e-3, "torque_noise": 1e-2}


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_vector_equals_single_envs_to_the_bit(env_id: str) -> None:
    """With noise on, reset(seed=[5, 6, 7]) gives sub-env i the noise of a single env seeded 5, 6, 7."""
    envs = gym.make_vec(env_id, num_envs=3, steps=1200, **NOISE)
    singles = [gym.make(env_id, steps=1200, **NOISE) for _ in range(3)]
    obs, _ = envs.reset(seed=[5, 6, 7])
    for env, seed in zip(singles, (5, 6, 7), strict=True):
        env.reset(seed=seed)
    assert envs.observation_space.contains(obs)
    envs.action_space.seed(5)
    for _ in range(2):  # the second step follows the same-step autoreset
        actions = envs.action_space.sample()
        actions[0, 0] = 0.7  # one of them falls
        obs, rewards, terminated, truncated, infos = envs.step(actions)
        assert obs.shape == (3, envs.single_observation_space.shape[0]) and not obs.any()
        assert terminated.all() and not truncated.any()
        assert rewards.dtype == np.float64 and np.all(np.isfinite(rewards))
        assert infos["_final_obs"].all() and infos["_final_info"].all()
        final = infos["final_info"]
        for i, env in enumerate(singles):
            s_obs, s_rew, *_, s_info = env.step(actions[i])
            assert np.array_equal(infos["final_obs"][i], s_obs)
            assert rewards[i] == s_rew
            for key in ("frequency", "periods", "amplitude", "fell", "fall_step", "linear_frequency"):
                assert np.array_equal(final[key][i], s_info[key]), key
    assert final["fell"][0] and final["fall_step"][0] > 0


def test_int_seed_is_seed_plus_index_and_reseeding_repeats() -> None:
    envs = gym.make_vec("OscId-1dof", num_envs=3, steps=600, **NOISE)
    envs.reset(seed=5)
    first = envs.step(np.full((3, 1), 1.1))[1]
    envs.reset(seed=[5, 6, 7])
    assert np.array_equal(envs.step(np.full((3, 1), 1.1))[1], first)
    assert len(set(first.tolist())) == 3  # three different noise streams
    envs.reset(seed=[5, 5, 5])
    same = envs.step(np.full((3, 1), 1.1))[1]
    assert same[0] == same[1] == same[2] == first[0]


@pytest.mark.parametrize("mode", ["sync", "async"])
def test_default_vector_env_equals_gymnasium_same_step_vector_envs(mode: str) -> None:
    """Same rewards and the same infos (keys, masks, values) as Gymnasium's own vector envs in
    SAME_STEP autoreset mode; in their default NEXT_STEP mode every second call is a reset that
    runs no experiment."""
    kwargs = {"steps": 600, **NOISE}
    ours = gym.make_vec("OscId-2dof", num_envs=3, **kwargs)
    theirs = gym.make_vec(
        "OscId-2dof",
        num_envs=3,
        vectorization_mode=mode,
        vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
        **kwargs,
    )
    actions = np.array([[0.8, 1.2, 1.0], [1.2, 1.1, 1.0], [1.05, 1.3, 0.9]])  # the first falls, the others stand
    for envs in (ours, theirs):
        envs.reset(seed=[5, 6, 7])
    a, b = ours.step(actions), theirs.step(actions)
    assert np.array_equal(a[1], b[1])

    def same(x: object, y: object) -> bool:
        if isinstance(x, dict):
            return isinstance(y, dict) and x.keys() == y.keys() and all(same(x[k], y[k]) for k in x)
        if isinstance(x, np.ndarray) and x.dtype == object:
            return x.shape == y.shape and all(same(u, v) for u, v in zip(x, y, strict=True))
        return bool(np.array_equal(x, y))

    assert same(a[4], b[4])
    theirs.close()
    lazy = gym.make_vec("OscId-2dof", num_envs=3, vectorization_mode="sync", **kwargs)
    assert lazy.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    lazy.reset(seed=[5, 6, 7])
    lazy.step(actions)
    wasted = lazy.step(actions)  # the reset step: no experiment, zero rewards, actions ignored
    assert np.array_equal(wasted[1], np.zeros(3)) and "final_info" not in wasted[4]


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
    with pytest.raises(ValueError, match=r"num_envs must be an integer in \[1, 65536\]"):
        OscIdVectorEnv(0, n_links=1)
    with pytest.raises(ValueError, match="seed list must have 2 entries"):
        envs.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="seeds must be non-negative integers or None, got -1"):
        envs.reset(seed=[1, -1])
    with pytest.raises(ValueError, match="seed must be None, a non-negative integer or a list of 2, got 'x'"):
        envs.reset(seed="x")

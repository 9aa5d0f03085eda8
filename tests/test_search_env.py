"""The learn-to-search session env: spec, seeding, reward, and the bisection comparison harness."""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import osc_env  # noqa: F401
from osc_env.envs.search import OscIdSearchEnv

IDS = ["OscIdSearch-1dof", "OscIdSearch-2dof", "OscIdSearch-3dof"]
FAST = {"steps": 300, "session_length": 4}


@pytest.mark.parametrize("env_id", IDS)
def test_check_env(env_id: str) -> None:
    env = gym.make(env_id, **FAST).unwrapped
    check_env(env, skip_render_check=True)
    sb3 = pytest.importorskip("stable_baselines3.common.env_checker")
    sb3.check_env(gym.make(env_id, **FAST).unwrapped)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_session(env_id: str) -> None:
    outs = []
    for _ in range(2):
        env = gym.make(env_id, **FAST)
        obs, info = env.reset(seed=11)
        traj = [obs]
        for k in range(4):
            obs, r, term, trunc, info = env.step(env.action_space.low + 0.3 + 0.1 * k)
            traj.append(obs)
            traj.append(np.array([r]))
            assert env.observation_space.contains(obs) and np.isfinite(r) and not term
        assert trunc and info["experiments"] == 4
        outs.append(np.concatenate(traj))
    np.testing.assert_array_equal(outs[0], outs[1])


def test_robot_varies_and_optimum_is_phi_ratio() -> None:
    env = OscIdSearchEnv(n_links=3, **FAST)
    optima = [env.reset(seed=s)[1]["optimum"] for s in range(5)]
    assert np.ptp(np.array(optima), axis=0).min() > 1e-3  # not a constant to memorise
    env.reset(seed=0)
    np.testing.assert_allclose(env.true_factors(env.optimum), 1.0)
    full = env.full_factors(env.optimum)
    np.testing.assert_allclose(full[:3], 1.0)
    assert full.shape == (5,)


def test_reward_telescopes_to_precision_minus_falls() -> None:
    env = OscIdSearchEnv(n_links=1, steps=3000, session_length=3, fall_cost=0.5)
    _, info = env.reset(seed=2)
    opt = info["optimum"][0]
    rewards, falls = [], 0
    for f in (opt * 1.1, opt * 0.9, opt * 1.01):
        _, r, _, _, info = env.step(np.array([f]))
        rewards.append(r)
        falls += info["fell"]
    assert falls == 1
    start = -np.log10(2.5 / opt - 1)
    final = -np.log10(info["best_error"])
    np.testing.assert_allclose(sum(rewards), final - start - 0.5 * falls, atol=1e-9)
    np.testing.assert_allclose(info["best_error"], 0.01, atol=1e-9)


def test_bad_options_and_actions() -> None:
    with pytest.raises(TypeError, match="unexpected keyword argument 'nope'"):
        gym.make("OscIdSearch-1dof", nope=1)
    with pytest.raises(ValueError, match="mass_spread"):
        OscIdSearchEnv(mass_spread=1.5)
    env = OscIdSearchEnv(**FAST)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([1.0]))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="outside the box"):
        env.step(np.array([3.0]))
    for _ in range(4):
        env.step(np.array([1.5]))
    with pytest.raises(RuntimeError, match="over"):
        env.step(np.array([1.5]))


def test_bisection_and_policy_harness_smoke() -> None:
    pytest.importorskip("stable_baselines3")
    from baselines.learn_to_search import compare, run_bisection, train

    kwargs = {"steps": 300, "session_length": 8}
    env = gym.make("OscIdSearch-1dof", **kwargs).unwrapped
    score = run_bisection(env, 5)
    assert score.experiments <= 8 and score.error < 0.5
    model = train("OscIdSearch-1dof", experiments=32, env_kwargs=kwargs, n_envs=2)
    out = compare("OscIdSearch-1dof", model, robots=1, env_kwargs=kwargs)
    assert set(out) == {"ppo", "bisection", "rows"} and len(out["rows"]) == 1

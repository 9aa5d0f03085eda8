"""Every registered env against Gymnasium's and stable-baselines3's checkers, and its contract."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from conftest import oscid_ids, spec_kwargs
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import RescaleAction

from osc_env.envs.chain import OscIdEnv
from osc_env.plotting import plot_joint_angles

ENV_IDS = oscid_ids("osc_env.envs.chain")  # the chain ids, as registered
TOLERATED = "we recommend using a symmetric and normalized space"


def _make(env_id: str, **kwargs) -> gym.Env:
    return gym.make(env_id, steps=600, **kwargs)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_check_env(env_id: str) -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(_make(env_id).unwrapped)
    others = [str(w.message) for w in caught if TOLERATED not in str(w.message)]
    assert others == []


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_stable_baselines3_check_env(env_id: str) -> None:
    from stable_baselines3.common.env_checker import check_env as sb3_check_env

    env = RescaleAction(_make(env_id).unwrapped, min_action=-1.0, max_action=1.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        sb3_check_env(env, warn=True)
    # float64 actions are deliberate (factor resolution below 1e-7); nothing else may warn.
    others = [str(w.message) for w in caught if "dtype float64" not in str(w.message)]
    assert others == []


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_episode_contract(env_id: str) -> None:
    env = gym.make(env_id)
    n = spec_kwargs(env_id)["n_links"]
    obs, info = env.reset(seed=3)
    assert np.array_equal(obs, np.zeros(3 * n + 2, dtype=np.float32))
    action = np.concatenate([np.full(n, 1.1), np.ones(n - 1)])
    obs, reward, terminated, truncated, info = env.step(action)
    assert terminated is True and truncated is False
    assert isinstance(reward, float) and np.isfinite(reward)
    assert env.observation_space.contains(obs)
    assert reward == pytest.approx(-np.mean(info["frequency"]))
    assert info["fell"] is False and info["fall_step"] == 0
    np.testing.assert_allclose(info["factor_error"], action - 1.0)
    assert info["max_gravity_error"] == pytest.approx(0.1)
    assert info["linear_frequency"].shape == (n,)
    for key in ("periods", "frequency", "below_one_period", "amplitude"):
        assert info[key].shape == (n,)


def test_fall_penalty_is_large_graded_and_finite() -> None:
    env = gym.make("OscId-1dof")
    env.reset(seed=0)
    rewards, steps = [], []
    for f in (0.99, 0.95, 0.8, 0.5):
        _, r, _, _, info = env.step(np.array([f]))
        assert info["fell"] and np.isfinite(r)
        rewards.append(r)
        steps.append(info["fall_step"])
    assert all(r < -100 for r in rewards)
    assert steps == sorted(steps, reverse=True)
    assert rewards == sorted(rewards, reverse=True)  # earlier fall, worse reward
    _, standing, _, _, _ = env.step(np.array([2.5]))
    assert standing > max(rewards)


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_same_seed_same_result_to_the_bit(env_id: str) -> None:
    outs = []
    for _ in range(2):
        env = gym.make(env_id, steps=1500)
        env.reset(seed=42)
        env.action_space.seed(42)
        action = env.action_space.sample()
        outs.append(env.step(np.clip(action, 0.5, 2.5)))
    (o1, r1, *_, i1), (o2, r2, *_, i2) = outs
    assert np.array_equal(o1, o2) and r1 == r2
    assert np.array_equal(i1["frequency"], i2["frequency"])


@pytest.mark.parametrize(
    "action, match",
    [
        (np.ones(4), r"action must have shape \(5,\)"),
        (np.ones((1, 5)), r"action must have shape \(5,\)"),
        (np.array([1.1, np.nan, 1, 1, 1]), "action must be finite"),
        (np.array([1.1, np.inf, 1, 1, 1]), "action must be finite"),
        (np.array([1.1, 1.1, 3.0, 1, 1]), r"outside the box \[0.5, 2.5\]: \{'f_g3': 3.0\}"),
        (np.array([1.1, 1.1, 1.1, 1, 0.1]), r"outside the box .*'f_c3': 0.1"),
        ("abc", "action must be 5 mass factors"),
    ],
)
def test_bad_actions(action: object, match: str) -> None:
    env = gym.make("OscId-3dof")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.unwrapped.step(action)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"masses": [1.0, -2.0, 1.0]}, "masses must be positive"),
        ({"lengths": 0.0}, "lengths must be positive"),
        ({"n_links": 0}, r"n_links must be an integer in \[1, 64\]"),
        ({"steps": -5}, r"steps must be an integer in \[1, 1000000\]"),
        ({"integrator": "leapfrog"}, "unknown integrator 'leapfrog'"),
        ({"push": [0.01, 0.0]}, r"push must have shape \(3,\)"),
        ({"push": [0.01, 0, 0], "tip_impulse": [0.01, 0]}, "either push or tip_impulse"),
        ({"fall_penalty": 0.0}, "fall_penalty must be a positive"),
        ({"render_mode": "human"}, "unknown render_mode 'human'"),
    ],
)
def test_bad_options(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        OscIdEnv(n_links=kwargs.pop("n_links", 3), **kwargs)


def test_custom_chain_through_gym_make() -> None:
    env = gym.make("OscId-3dof", n_links=5, masses=[1, 2, 1, 0.5, 0.5], lengths=0.5, steps=800, fall_window=1.0)
    assert env.action_space.shape == (9,)
    env.reset(seed=0)
    obs, reward, *_ = env.step(np.full(9, 1.2))
    assert obs.shape == (17,) and np.isfinite(reward)


def test_render_rgb_array_and_plot(tmp_path) -> None:
    env = gym.make("OscId-2dof", render_mode="rgb_array", width=160, height=120, steps=300)
    env.reset(seed=0)
    upright = env.render()
    env.step(np.array([0.6, 0.6, 1.0]))  # falls: the arm is no longer upright
    fallen = env.render()
    assert upright.shape == (120, 160, 3) and upright.dtype == np.uint8
    assert upright.std() > 0 and not np.array_equal(upright, fallen)
    env.close()
    exp = env.unwrapped.experiment
    result = exp.run([1.2, 1.1, 1.0], record=True)
    out = plot_joint_angles(result, tmp_path / "fig3.png", timestep=exp.config.timestep)
    assert out.stat().st_size > 10_000

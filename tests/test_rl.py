"""RL baselines: the bandit VecEnv, budget accounting, tiny-budget smoke runs of PPO and SAC."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from baselines.rl import (  # noqa: E402
    BanditVecEnv,
    BudgetExceeded,
    PPOStrategy,
    SACStrategy,
    train,
)
from osc_env.core.space import FactorSpace  # noqa: E402
from osc_env.envs.wrappers import UnitBox  # noqa: E402
from search.objective import Objective  # noqa: E402
from search.registry import make_strategy  # noqa: E402

chain = FactorSpace.for_chain  # the factor space of a planar n-link chain

SMOKE = {"steps": 200}  # env option: a 200-step experiment keeps the smoke runs to seconds


def test_action_rescaling_round_trip() -> None:
    """The RL baselines map actions with `UnitBox`, the mapping of `UnitAction`."""
    box = UnitBox(np.array([0.5, 0.7, 0.9]), np.array([2.5, 1.7, 1.3]))
    np.testing.assert_allclose(box.to_factors(np.array([-1.0, 0.0, 1.0])), [0.5, 1.2, 1.3])
    f = np.array([1.0, 1.1, 1.2])
    np.testing.assert_allclose(box.to_factors(box.to_unit(f)), f, rtol=1e-7)
    np.testing.assert_allclose(box.to_factors(np.array([-5.0, 5.0, 0.0])), [0.5, 1.7, 1.1])  # clipped


def test_bandit_vec_env_counts_and_enforces_budget() -> None:
    objective = Objective("OscId-1dof", env_kwargs=SMOKE)
    env = BanditVecEnv(objective, np.array([0.5]), np.array([2.5]), n_envs=4, budget=8)
    obs = env.reset()
    assert obs.shape == (4, 1) and not obs.any()
    env.step_async(np.array([[-0.5], [0.0], [-1.0], [1.0]], dtype=np.float32))
    obs, rewards, dones, infos = env.step_wait()
    assert dones.all() and obs.shape == (4, 1)
    np.testing.assert_allclose([i["factors"][0] for i in infos], [1.0, 1.5, 0.5, 2.5])
    assert infos[2]["fell"] and rewards[2] <= -100  # f = 0.5 falls within 200 steps
    assert not infos[1]["fell"] and -10 < rewards[1] < 0
    assert objective.experiments == 4 == env.experiments
    env.step_async(np.zeros((4, 1)))
    env.step_wait()
    with pytest.raises(BudgetExceeded, match="budget of 8"):
        env.step_async(np.zeros((4, 1)))
        env.step_wait()


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_train_smoke_is_seeded_and_saves(algo: str, tmp_path) -> None:
    runs = []
    for _ in range(2):
        objective = Objective("OscId-1dof", env_kwargs=SMOKE)
        runs.append(train(algo, objective, budget=64, seed=3, n_envs=8, save_path=tmp_path / algo))
        assert objective.experiments == runs[-1].experiments == 64
    np.testing.assert_array_equal(runs[0].factors, runs[1].factors)
    assert (tmp_path / f"{algo}.zip").exists() and (tmp_path / f"{algo}.json").exists()
    assert np.all((runs[0].factors >= 0.5) & (runs[0].factors <= 2.5))


@pytest.mark.parametrize(("name", "cls"), [("rl-ppo", PPOStrategy), ("rl-sac", SACStrategy)])
def test_registered_strategy_smoke(name: str, cls: type) -> None:
    objective = Objective("OscId-2dof", env_kwargs=SMOKE)
    low, high = np.array([0.6, 0.7, 0.5]), np.array([2.0, 2.2, 1.9])
    strategy = make_strategy(name, space=chain(2), low=low, high=high, budget=65, seed=0)
    assert isinstance(strategy, cls)
    result = strategy.identify(objective)
    assert result.experiments == 65 == objective.experiments  # 64 training + 1 check of the greedy action
    assert result.falls == objective.falls
    assert np.all((result.best_factors >= low) & (result.best_factors <= high))
    assert np.isfinite(result.best_value)


def test_bad_inputs_raise() -> None:
    objective = Objective("OscId-1dof", env_kwargs=SMOKE)
    with pytest.raises(ValueError, match="algo"):
        train("dqn", objective, budget=64)
    with pytest.raises(ValueError, match="at least one rollout"):
        train("ppo", objective, budget=10)
    with pytest.raises(ValueError, match="n_envs"):
        BanditVecEnv(objective, np.array([0.5]), np.array([2.5]), n_envs=0)


@pytest.mark.slow
def test_ppo_full_run_gets_close_on_1dof() -> None:
    """The documented full run (about 6 min on 2 cores): measured 1.4e-2 at 8192 experiments, seed 0."""
    objective = Objective("OscId-1dof")
    result = train("ppo", objective, budget=8192, seed=0)
    assert abs(result.factors[0] - 1.0) < 5e-2
    assert result.factors[0] > 1.0  # PPO stays on the standing side of the cliff


def test_rl_best_at_is_the_greedy_check_only() -> None:
    objective = Objective("OscId-1dof", env_kwargs=SMOKE)
    strategy = make_strategy("rl-ppo", space=chain(1), low=np.array([0.5]), high=np.array([2.5]), budget=65, seed=0)
    strategy.identify(objective)
    assert strategy.best_at(10) is None and strategy.best_at(64) is None
    assert strategy.best_at(65) is strategy.check

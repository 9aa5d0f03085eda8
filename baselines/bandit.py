"""The one-step OscId experiment as a stable-baselines3 `VecEnv`: a contextual bandit with one context.

`BanditVecEnv` evaluates the actions of all its `n_envs` copies in one call of
the batched engine (`search.objective.Objective.evaluate_batch`) and counts
every one of them: budget = environment steps = experiments, enforced (a step
beyond the budget raises `BudgetExceeded`). Actions live in [-1, 1] and map
onto the factor box by `osc_env.envs.wrappers.UnitBox`, the mapping of
`UnitAction`. The RL baselines (`baselines.rl`) train on it.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from gymnasium import spaces
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.vec_env import VecEnv

from osc_env.core.checks import check_int
from osc_env.envs.wrappers import UnitBox
from search.base import Evaluation
from search.objective import Objective

__all__ = ["BanditVecEnv", "BudgetExceeded", "greedy_factors"]


class BudgetExceeded(RuntimeError):
    """A step was asked for beyond the experiment budget."""


class BanditVecEnv(VecEnv):
    """`n_envs` one-step OscId episodes evaluated in one batch per step.

    Observation: `Box(0, 1, (1,), float32)`, always 0 (one context). Action:
    `Box(-1, 1, (dim,), float32)`, mapped to factors by `UnitBox.to_factors`.
    Reward: `-objective value`, the OscId env's reward. Every step ends every
    episode (`done=True`), and `infos` carry the SB3 `episode` record so its
    logger shows `ep_rew_mean`, plus `factors` and `fell`.

    Args:
        objective: the plant (counts experiments and falls).
        low: (dim,) factor box, low corner.
        high: (dim,) high corner.
        n_envs: experiments per step.
        budget: the most experiments; None for no limit.
    """

    def __init__(
        self, objective: Objective, low: np.ndarray, high: np.ndarray, *, n_envs: int = 16, budget: int | None = None
    ) -> None:
        check_int("n_envs", n_envs, low=1)
        self.objective = objective
        self.box = UnitBox(low, high)
        self.low, self.high = self.box.low, self.box.high
        dim = self.low.shape[0]
        obs_space = spaces.Box(0.0, 1.0, shape=(1,), dtype=np.float32)
        act_space = spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)
        super().__init__(int(n_envs), obs_space, act_space)
        self.budget = budget
        self.history: list[Evaluation] = []
        self._actions: np.ndarray | None = None
        self._start = time.time()

    @property
    def experiments(self) -> int:
        return len(self.history)

    def _obs(self) -> np.ndarray:
        return np.zeros((self.num_envs, 1), dtype=np.float32)

    def reset(self) -> np.ndarray:
        return self._obs()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        if self._actions is None:
            raise RuntimeError("step_wait called before step_async")
        if self.budget is not None and self.experiments + self.num_envs > self.budget:
            raise BudgetExceeded(
                f"{self.num_envs} more experiments would exceed the budget of {self.budget} ({self.experiments} used)"
            )
        factors = self.box.to_factors(self._actions.reshape(self.num_envs, -1))
        out = self.objective.evaluate_batch(factors)
        values, fell = out.values, out.fell
        rewards = -values.astype(np.float32)
        infos = []
        for f, v, d, r in zip(factors, values, fell, rewards, strict=True):
            self.history.append(Evaluation(f.copy(), float(v), bool(d)))
            episode = {"r": float(r), "l": 1, "t": round(time.time() - self._start, 6)}
            end = {"terminal_observation": np.zeros(1, dtype=np.float32), "TimeLimit.truncated": False}
            infos.append({"factors": f.copy(), "fell": bool(d), **end, "episode": episode})
        self._actions = None
        return self._obs(), rewards, np.ones(self.num_envs, dtype=bool), infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self, attr_name)] * len(list(self._get_indices(indices)))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs)] * len(list(self._get_indices(indices)))

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False] * len(list(self._get_indices(indices)))


def greedy_factors(model: BaseAlgorithm, box: UnitBox) -> np.ndarray:
    """The policy's deterministic action at the (zero) observation, as factors of `box`."""
    action, _ = model.predict(np.zeros((1, 1), dtype=np.float32), deterministic=True)
    return box.to_factors(np.asarray(action).reshape(-1))

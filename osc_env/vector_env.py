"""N OscId envs as one `gymnasium.vector.VectorEnv`, stepped by the batched engine.

`gym.make_vec("OscId-3dof", num_envs=N)` builds this through the ids'
`vector_entry_point`. One `step(actions)` runs all N experiments in a single
`Experiment.run_batch` call. Every episode is one step long, so autoreset is
`SAME_STEP`: each env is reset inside the step that ended its episode, the
returned observation is the reset observation (zeros) that the next action
answers, and the measurement is in `infos["final_obs"]` (with
`infos["final_info"]`). No call is spent on a reset-only step, and the N
results equal those of N single envs to the bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from osc_env.checks import check_int
from osc_env.env import OscIdEnv

#: Info keys kept as one Python object per env (int-or-None, dicts, readings up to each fall).
_PER_ENV_OBJECTS = ("fall_step", "true_params", "qpos", "qvel")


class OscIdVectorEnv(VectorEnv):
    """`num_envs` copies of `OscIdEnv(**kwargs)` run as one batch.

    Args:
        num_envs: number of parallel envs (>= 1).
        nthread: threads for the batched engine (None: all CPUs).
        **kwargs: the options of `OscIdEnv` (see its docstring).
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(self, num_envs: int = 1, *, nthread: int | None = None, **kwargs: Any) -> None:
        check_int("num_envs", num_envs, low=1)
        if kwargs.get("render_mode") is not None:
            raise ValueError("the vector env does not render; make a single env with render_mode='rgb_array'")
        if kwargs.get("randomize"):
            raise ValueError(
                "randomize draws one robot per env, which one batched plant cannot hold; "
                "use gym.make_vec(..., vectorization_mode='sync') for randomised robots"
            )
        self.env = OscIdEnv(**kwargs)
        self.num_envs = int(num_envs)
        self.nthread = nthread
        self.single_action_space = self.env.action_space
        self.single_observation_space = self.env.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = None

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        if isinstance(seed, list):
            if len(seed) != self.num_envs:
                raise ValueError(f"seed list must have {self.num_envs} entries, got {len(seed)}")
            seed = seed[0]
        super().reset(seed=seed)
        obs, _ = self.env.reset(seed=seed, options=options)
        return np.tile(obs, (self.num_envs, 1)), {}

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = np.asarray(actions, dtype=np.float64)
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got shape {a.shape}")
        checked = np.array([self.env.check_action(row) for row in a])
        seeds = [self.env.noise_seed() for _ in range(self.num_envs)] if self.env.config.noisy else None
        results = self.env.experiment.run_batch(checked, seeds=seeds, record=self.env.record, nthread=self.nthread)
        final_obs = np.array([self.env.observe(r) for r in results])
        rewards = np.array([self.env.score(r) for r in results], dtype=np.float64)
        terminated = np.ones(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        details = [self.env.describe(r) for r in results]
        infos: dict[str, Any] = {}
        for key in details[0]:
            if key in _PER_ENV_OBJECTS:  # None or arrays of different lengths: one object per env
                column = np.empty(self.num_envs, dtype=object)
                for i, d in enumerate(details):
                    column[i] = d[key]
                infos[key] = column
            else:
                infos[key] = np.array([d[key] for d in details])
        infos["final_obs"] = final_obs
        infos["final_info"] = details
        infos["_final_obs"] = terminated.copy()
        obs = np.zeros((self.num_envs, *self.env.observation_space.shape), dtype=np.float32)
        return obs, rewards, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        self.env.close()


def make_vector(num_envs: int = 1, **kwargs: Any) -> OscIdVectorEnv:
    """The `vector_entry_point` of the OscId ids."""
    return OscIdVectorEnv(num_envs, **kwargs)


__all__ = ["OscIdVectorEnv", "make_vector"]

"""N OscId envs as one `gymnasium.vector.VectorEnv`, stepped by the batched engine.

`gym.make_vec("OscId-3dof", num_envs=N)` (or any OscId id with one experiment
per episode: the chains and the arms) builds this through the ids'
`vector_entry_point`, and it is the recommended route: one `step(actions)`
runs all N experiments in a single `run_batch` call of the plant
(`osc_env.plant.protocol.PlantExperiment`), and the N results equal those of
N single envs to the bit, noise included.

Seeds follow Gymnasium's vector convention: `reset(seed=s)` seeds sub-env i
with s + i, `reset(seed=[s0, s1, ...])` each with its own, `reset()` each
from fresh entropy; sub-env i then draws its noise seeds exactly as a single
env reset with the same seed would.

Autoreset is `SAME_STEP`: every episode is one step long, so each sub-env is
reset inside the step that ended its episode. `step` returns the reset
observation (zeros), which the next action answers, and the infos Gymnasium's
`SyncVectorEnv` gives in that mode: `infos["final_obs"]` (an object array of
the N measured observations) and `infos["final_info"]` (the N step infos,
batched: `infos["final_info"]["frequency"]` is (N, n)), each key with its
boolean `_key` mask, beside the reset infos (`true_params`). No call and no
experiment is spent on a reset-only step. (Gymnasium's own
`vectorization_mode="sync"` or `"async"` default to `NEXT_STEP` autoreset,
where every second call only resets and ignores its actions; pass
`vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP}` there.)
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from osc_env.core.checks import as_real_array, check_int, is_integer
from osc_env.envs.base import OscIdBaseEnv
from osc_env.plant.protocol import check_record

#: The most sub-envs (each holds an observation and an action row, and one simulation of the batch).
MAX_ENVS = 65536

#: Info keys kept as one Python object per env: the readings, up to each fall, differ in length.
_RAGGED = ("qpos", "qvel")


class OscIdVectorEnv(VectorEnv):
    """`num_envs` copies of `env_class(**kwargs)` run as one batch.

    Args:
        num_envs: number of parallel envs (>= 1).
        env_class: the single env, `OscIdEnv` (None, the default) or `OscIdArmEnv`.
        nthread: threads for the batched engine (None: one below
            `osc_env.plant.protocol.SINGLE_THREAD_BELOW` envs, all CPUs from there).
        **kwargs: the options of the single env (see its docstring); checked
            by it, so an unknown one is a TypeError.
    """

    metadata = {"autoreset_mode": AutoresetMode.SAME_STEP, "render_modes": []}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        env_class: type[OscIdBaseEnv] | None = None,
        nthread: int | None = None,
        **kwargs: Any,
    ) -> None:
        num_envs = check_int("num_envs", num_envs, low=1, high=MAX_ENVS)
        nthread = check_int("nthread", nthread, low=0, optional=True)
        if kwargs.get("render_mode") is not None:
            raise ValueError("the vector env does not render; make a single env with render_mode='rgb_array'")
        if kwargs.get("randomize"):
            raise ValueError(
                "randomize draws one robot per env, which one batched plant cannot hold; "
                "use gym.make_vec(..., vectorization_mode='sync') for randomised robots"
            )
        if env_class is None:
            from osc_env.envs.chain import OscIdEnv

            env_class = OscIdEnv
        self.env = env_class(**kwargs)
        # Refused now, not at the first step: the readings of all the envs at the peak of one batch.
        check_record(self.env.record, int(num_envs), self.env.config.steps, self.env.n_links)
        self.num_envs = int(num_envs)
        self.nthread = nthread
        self.single_action_space = self.env.action_space
        self.single_observation_space = self.env.observation_space
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.render_mode = None
        self._rngs: list[np.random.Generator] | None = None
        self._reset_info: dict[str, Any] = self.env.reset_info()

    def reset(
        self, *, seed: int | list[int | None] | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset every sub-env; `seed`: None, an int s (sub-env i gets s + i) or one seed per sub-env."""
        if seed is None or isinstance(seed, (int, np.integer)) and is_integer(seed, 0):
            seeds: list[int | None] = [None if seed is None else int(seed) + i for i in range(self.num_envs)]
        elif isinstance(seed, (list, tuple)):
            if len(seed) != self.num_envs:
                raise ValueError(f"seed list must have {self.num_envs} entries (one per sub-env), got {len(seed)}")
            seeds = list(seed)
        else:
            raise ValueError(f"seed must be None, a non-negative integer or a list of {self.num_envs}, got {seed!r}")
        for s in seeds:
            if s is not None and not is_integer(s, 0):
                raise ValueError(f"seeds must be non-negative integers or None, got {s!r}")
        seeds = [None if s is None else int(s) for s in seeds]  # numpy integers as Python ints (Gymnasium's rule)
        super().reset(seed=seeds[0])
        obs, info = self.env.reset(seed=seeds[0], options=options)
        # One generator per sub-env, seeded as a single env's `np_random` would be.
        self._rngs = [seeding.np_random(None if s is None else int(s))[0] for s in seeds]
        self._reset_info = info
        infos: dict[str, Any] = {}
        for i in range(self.num_envs):
            infos = self._add_info(infos, info, i)
        return np.tile(obs, (self.num_envs, 1)), infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        a = as_real_array("actions", actions, what=f"an {self.action_space.shape} array of mass factors")
        if a.shape != self.action_space.shape:
            raise ValueError(f"actions must have shape {self.action_space.shape}, got shape {a.shape}")
        checked = np.array([self.env.check_action(row) for row in a])
        if self._rngs is None:  # stepped before any reset: fresh entropy, as Gymnasium's envs do
            self._rngs = [seeding.np_random(None)[0] for _ in range(self.num_envs)]
        seeds = [self.env.noise_seed(rng) for rng in self._rngs] if self.env.config.noisy else None
        results = self.env.experiment.run_batch(checked, seeds=seeds, record=self.env.record, nthread=self.nthread)
        rewards = np.array([self.env.score(r) for r in results], dtype=np.float64)
        terminated = np.ones(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        infos: dict[str, Any] = {}
        if self.env.record:  # readings up to each fall differ in length: one object per env
            infos["final_info"] = {key: np.full(self.num_envs, None, dtype=object) for key in _RAGGED}
        for i, r in enumerate(results):
            infos = self._add_info(infos, {"final_obs": self.env.observe(r), "final_info": self.env.describe(r)}, i)
            infos = self._add_info(infos, self._reset_info, i)
        obs = np.zeros((self.num_envs, *self.env.observation_space.shape), dtype=np.float32)
        return obs, rewards, terminated, truncated, infos

    def close_extras(self, **kwargs: Any) -> None:
        self.env.close()


def make_vector(num_envs: int = 1, **kwargs: Any) -> OscIdVectorEnv:
    """The `vector_entry_point` of the chain ids."""
    return OscIdVectorEnv(num_envs, **kwargs)


def make_arm_vector(num_envs: int = 1, **kwargs: Any) -> OscIdVectorEnv:
    """The `vector_entry_point` of the arm ids."""
    from osc_env.envs.arm import OscIdArmEnv

    return OscIdVectorEnv(num_envs, env_class=OscIdArmEnv, **kwargs)


__all__ = ["OscIdVectorEnv", "make_arm_vector", "make_vector"]

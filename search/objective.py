"""The objective adapter: an env id (or an `Experiment`) as f(factors) -> value.

The value is `osc_env.scoring.objective` (the env's negative reward: the mean
measured frequency when the arm stands, a graded penalty above 100 when it
falls), so every strategy minimises exactly what an RL agent maximises. Each
call counts experiments and falls; `evaluate_batch` runs many factor vectors
in one call of the batched engine.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from osc_env.experiment import Experiment, ExperimentResult
from osc_env.scoring import DEFAULT_FALL_PENALTY, check_fall_penalty, objective
from search.response.estimator import Kinematics


class Objective:
    """f(factors) for one plant, counting experiments and falls.

    Args:
        target: a registered env id (e.g. "OscId-3dof") or an `Experiment`.
        env_kwargs: options for the env (as for `gym.make`) when `target` is
            an id.
        fall_penalty: P of the graded fall penalty; taken from the env's
            options when `target` is an id and the options name one.
        nthread: threads for the batched engine (None: all CPUs).
        seed: seeds the env's reset (which draws the true robot when the env
            has `randomize` on) and the stream of per-experiment sensor-noise
            seeds (used only when the env has noise on).
    """

    def __init__(
        self,
        target: str | Experiment,
        *,
        env_kwargs: dict[str, Any] | None = None,
        fall_penalty: float | None = None,
        nthread: int | None = None,
        seed: int = 0,
    ) -> None:
        if isinstance(target, Experiment):
            if env_kwargs:
                raise ValueError("env_kwargs apply only when the target is an env id")
            self.experiment = target
            penalty = DEFAULT_FALL_PENALTY if fall_penalty is None else fall_penalty
        else:
            import gymnasium as gym

            import osc_env  # noqa: F401  (registers the ids)

            if target not in gym.registry:
                raise ValueError(f"unknown env id {target!r}; registered OscId ids: {sorted(osc_env.ENV_IDS)}")
            env = gym.make(target, **(env_kwargs or {})).unwrapped
            env.reset(seed=seed)  # with `randomize`, this draws the run's true robot
            self.experiment = env.experiment
            penalty = env.fall_penalty if fall_penalty is None else fall_penalty
        self.fall_penalty = check_fall_penalty(penalty)
        self.n_links = self.experiment.n
        self.nthread = nthread
        self._noise_seeds = np.random.default_rng(seed)
        self.experiments = 0
        self.falls = 0

    @property
    def kinematics(self) -> Kinematics:
        """What a searcher may know of the robot besides its readings: link lengths, timestep, gravity.

        Never masses, inertias or the true parameters.
        """
        exp = self.experiment
        return Kinematics(exp.params.lengths.copy(), float(exp.config.timestep), float(exp.lumped.g))

    def value(self, result: ExperimentResult) -> float:
        return objective(result, steps=self.experiment.config.steps, fall_penalty=self.fall_penalty)

    def __call__(self, factors: np.ndarray) -> float:
        """Objective of one factor vector, (2n - 1,)."""
        result = self.experiment.run(factors, seed=self._next_seeds(1)[0])
        self._count([result])
        return self.value(result)

    def run_batch(self, factors: np.ndarray, *, record: bool = False) -> list[ExperimentResult]:
        """Full results for a batch of factor vectors, (k, 2n - 1), counted; `record` keeps the readings."""
        x = np.atleast_2d(factors)
        results = self.experiment.run_batch(x, seeds=self._next_seeds(len(x)), record=record, nthread=self.nthread)
        self._count(results)
        return results

    def _next_seeds(self, count: int) -> list[int | None]:
        if not self.experiment.config.noisy:
            return [None] * count
        return [int(s) for s in self._noise_seeds.integers(2**63 - 1, size=count)]

    def evaluate_batch(self, factors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Values (k,) and falls (k,) of a batch of factor vectors, (k, 2n - 1)."""
        results = self.run_batch(factors)
        values = np.array([self.value(r) for r in results])
        fell = np.array([r.fell for r in results], dtype=bool)
        return values, fell

    def _count(self, results: list[ExperimentResult]) -> None:
        self.experiments += len(results)
        self.falls += sum(r.fell for r in results)

"""The objective adapter: an env id (or an experiment) as f(factors) -> value, with all experiment accounting.

The value is `osc_env.core.scoring.objective` (the env's negative reward: the mean
measured frequency when the arm stands, a graded penalty above 100 when it
falls), so every strategy minimises exactly what an RL agent maximises. Every
experiment any search runs goes through here and is counted: `evaluate_batch`
(many factor vectors in one call of the batched engine), `__call__` (one),
and `excite` (the excitation experiment of the identification baselines).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from osc_env.core.scoring import DEFAULT_FALL_PENALTY, check_fall_penalty, objective
from osc_env.core.space import FactorSpace
from osc_env.plant.protocol import PlantExperiment
from osc_env.plant.result import ExperimentResult
from search.base import Outcome, Readings

if TYPE_CHECKING:
    from search.response.estimator import Kinematics


class Objective:
    """f(factors) for one plant, counting experiments and falls.

    Args:
        target: a registered env id (e.g. "OscId-3dof", "OscId-ur5e") or an
            experiment: any plant of the protocol
            (`osc_env.plant.protocol.PlantExperiment`: the chain's
            `Experiment`, the arm's `ArmExperiment`), or a wrapper of one
            with its `config`, `space`, `run` and `run_batch` (and
            `shortened`, for a strategy that shortens its experiments).
        env_kwargs: options for the env (as for `gym.make`) when `target` is
            an id.
        fall_penalty: P of the graded fall penalty; taken from the env's
            options when `target` is an id and the options name one.
        nthread: threads for the batched engine (None: the plant's choice,
            `osc_env.plant.protocol.batch_threads`).
        seed: seeds the env's reset (which draws the true robot when the env
            has `randomize` on) and the stream of per-experiment sensor-noise
            seeds (used only when the env has noise on).
    """

    def __init__(
        self,
        target: str | PlantExperiment,
        *,
        env_kwargs: dict[str, Any] | None = None,
        fall_penalty: float | None = None,
        nthread: int | None = None,
        seed: int = 0,
    ) -> None:
        self.experiment: PlantExperiment
        if not isinstance(target, str):
            if env_kwargs:
                raise ValueError("env_kwargs apply only when the target is an env id")
            self.experiment = target
            penalty = DEFAULT_FALL_PENALTY if fall_penalty is None else fall_penalty
        else:
            import gymnasium as gym

            import osc_env

            osc_env.register_envs()
            from osc_env.envs.base import OscIdBaseEnv

            osc_ids = osc_env.one_experiment_ids()
            if target not in gym.registry:
                raise ValueError(f"unknown env id {target!r}; registered OscId ids: {osc_ids}")
            env = gym.make(target, **(env_kwargs or {})).unwrapped
            if not isinstance(env, OscIdBaseEnv):
                env.close()
                raise ValueError(f"{target!r} is not a one-experiment OscId env; choose one of {osc_ids}")
            env.reset(seed=seed)  # with `randomize`, this draws the run's true robot
            self.experiment = env.experiment
            penalty = env.fall_penalty if fall_penalty is None else fall_penalty
        self.fall_penalty = check_fall_penalty(penalty)
        self.nthread = nthread
        self._noise_seeds = np.random.default_rng(seed)
        self.experiments = 0
        self.falls = 0

    @property
    def space(self) -> FactorSpace:
        """The factor space of the experiment."""
        space: FactorSpace = self.experiment.space
        return space

    @property
    def n_links(self) -> int:
        """Links of the chain (the space's `chain`); a ValueError for a general arm."""
        if self.space.chain is None:
            raise ValueError("this objective's experiment is not a planar chain (space.chain is None)")
        return self.space.chain

    @property
    def kinematics(self) -> Kinematics:
        """What a searcher may know of the robot besides its readings: link lengths, timestep, gravity.

        Never masses, inertias or the true parameters (`response-fit` needs
        these to write the closed-loop equations; `secant` reads the
        timestep). A ValueError for an experiment that is not a planar chain.
        """
        from osc_env.chain.experiment import Experiment
        from search.response.estimator import Kinematics

        exp = self.experiment
        if not isinstance(exp, Experiment):
            raise ValueError("kinematics are defined for a planar chain only (space.chain is None)")
        return Kinematics(np.array(exp.params.lengths, dtype=float), float(exp.config.timestep), float(exp.lumped.g))

    def value(self, result: ExperimentResult, *, steps: int | None = None) -> float:
        """The objective value of one result of an experiment of `steps` steps (None: the plant's own)."""
        steps = self.experiment.config.steps if steps is None else steps
        return objective(result, steps=steps, fall_penalty=self.fall_penalty)

    def __call__(self, factors: np.ndarray) -> float:
        """Objective of one factor vector, (dim,)."""
        result = self.experiment.run(factors, seed=self._next_seeds(1)[0])
        self._count([result])
        return self.value(result)

    def run_batch(
        self,
        factors: np.ndarray,
        *,
        record: bool = False,
        steps: int | None = None,
        push: np.ndarray | None = None,
    ) -> list[ExperimentResult]:
        """Full results for a batch of factor vectors, (k, dim), counted.

        `steps` shortens every experiment of the batch to that many steps (at
        most the plant's; None: the plant's own horizon): the plant's
        `shortened` copy runs them, so an experiment ended there stood.
        `push` is each experiment's initial joint velocities, (k, n), or (n,)
        for all (None: the plant's default push); the plant checks it
        (`PlantExperiment.check_push`: finite and resolved; on an arm also
        `ArmExperiment.max_push`) and refuses it in one ValueError.
        """
        x = np.atleast_2d(factors)
        exp = self.experiment if steps is None else self.experiment.shortened(steps)
        results = exp.run_batch(x, pushes=push, seeds=self._next_seeds(len(x)), record=record, nthread=self.nthread)
        self._count(results)
        return list(results)

    def _next_seeds(self, count: int) -> list[int | None]:
        if not self.experiment.config.noisy:
            return [None] * count
        return [int(s) for s in self._noise_seeds.integers(2**63 - 1, size=count)]

    def evaluate_batch(
        self,
        factors: np.ndarray,
        *,
        record: bool = False,
        steps: int | None = None,
        push: np.ndarray | None = None,
    ) -> Outcome:
        """Values (k,), falls (k,) and, with `record`, the sensor readings of a batch (k, dim).

        `steps` and `push`: as for `run_batch` (the values are those of experiments of that length and push).
        """
        results = self.run_batch(factors, record=record, steps=steps, push=push)
        values = np.array([self.value(r, steps=steps) for r in results])
        fell = np.array([r.fell for r in results], dtype=bool)
        records = None
        if record:
            dt = float(self.experiment.config.timestep)
            records = []
            for r in results:
                assert r.qpos is not None and r.qvel is not None  # recorded
                records.append(Readings(r.factors.copy(), r.qpos, r.qvel, r.fall_step, dt))
        return Outcome(values, fell, records)

    def excite(self, config: Any, rng: np.random.Generator) -> Any:
        """Run the excitation experiment (`osc_env.chain.excitation.run_excitation`) on this plant, counted as one.

        Args:
            config: an `osc_env.chain.excitation.ExcitationConfig`.
            rng: the generator of the trajectory and the recorded noise.
        """
        from osc_env.chain.excitation import run_excitation
        from osc_env.chain.experiment import Experiment

        exp = self.experiment
        if not isinstance(exp, Experiment):
            raise ValueError("the excitation experiment runs on a planar chain only (space.chain is None)")
        data = run_excitation(exp.params, config=config, model=exp.model, rng=rng)
        self.experiments += 1
        return data

    def _count(self, results: Sequence[ExperimentResult]) -> None:
        self.experiments += len(results)
        self.falls += sum(r.fell for r in results)

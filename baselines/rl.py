"""Reinforcement-learning baselines: PPO and SAC from stable-baselines3.

An OscId episode is one experiment (docs/method.md section 4), so the problem is a
contextual bandit with a single context: the observation at reset is always
zeros, the policy's action is a factor vector, the reward is the env's
(`-mean frequency` standing, a graded penalty of -100 to -200 fallen). The
identified factor vector is the trained policy's *deterministic* action at
that observation (PPO: the Gaussian mean, clipped; SAC: tanh of the mean).

Actions are rescaled to [-1, 1]: a = -1 is the box's low corner, a = +1 its
high corner (`osc_env.envs.wrappers.UnitBox`, the mapping of `UnitAction`).
The box is the env's [0.5, 2.5] when training on an env id, and the
strategy's own (drawn per seed by the benchmark) when run as a strategy, so
the optimum never sits at a = 0 by construction.

Experiments run through `baselines.bandit.BanditVecEnv`, a stable-baselines3
`VecEnv` that evaluates the actions of all its `n_envs` copies in one call of
the batched engine and counts every one of them: budget = environment steps =
experiments, enforced (a step beyond the budget raises).

Full runs (documented, not in CI):

    python -m baselines.rl --algo ppo --env OscId-1dof --budget 8192 --seed 0 --save runs/ppo_1dof
    python -m baselines.rl --algo sac --env OscId-1dof --budget 4096 --seed 0 --save runs/sac_1dof
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3 import PPO, SAC
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.callbacks import BaseCallback

from baselines.bandit import BanditVecEnv, BudgetExceeded, greedy_factors
from osc_env.core.scoring import max_gravity_error
from osc_env.core.space import FactorSpace
from osc_env.plant.protocol import FACTOR_HIGH, FACTOR_LOW
from search.base import Evaluation, Identifier, SearchResult
from search.bench.store import atomic_write
from search.objective import Objective

__all__ = ["BanditVecEnv", "BudgetExceeded", "PPOStrategy", "SACStrategy", "TrainResult", "main", "train"]

ALGOS: dict[str, type[BaseAlgorithm]] = {"ppo": PPO, "sac": SAC}

#: Defaults tuned for one-step episodes on 2 cores (small nets, short rollouts).
DEFAULT_HYPERPARAMS: dict[str, dict[str, Any]] = {
    "ppo": {
        "n_steps": 4,  # per env; 16 envs -> 64 experiments per update
        "batch_size": 32,
        "n_epochs": 10,
        "learning_rate": 3e-3,
        "gamma": 0.0,  # every episode is one step: there is no future to discount
        "gae_lambda": 1.0,
        "ent_coef": 0.0,
        # A small initial std (0.05 in [-1, 1] units): exploring far below the
        # cliff costs -100 to -200 a sample and pushes the mean away from it.
        "policy_kwargs": {"net_arch": [32, 32], "log_std_init": -3.0},
    },
    "sac": {
        "learning_starts": 32,
        "batch_size": 64,
        "buffer_size": 100_000,
        "learning_rate": 1e-3,
        "gamma": 0.0,
        "train_freq": 1,
        "gradient_steps": 8,  # per environment step of n_envs experiments
        # A fixed small entropy weight: the automatic one keeps the policy wide,
        # and a wide policy keeps its mean far above the cliff (measured: it
        # parked at the box's top, f = 2.5, for 2048 experiments).
        "ent_coef": 1e-3,
        "policy_kwargs": {"net_arch": [64, 64]},
    },
}


@dataclass
class TrainResult:
    """A trained policy and what it cost.

    Attributes:
        model: the trained stable-baselines3 model.
        factors: (dim,) the identified factors (greedy action).
        experiments: training experiments used.
        falls: training experiments that fell.
        history: every training experiment.
        seconds: wall time of training.
        curve: (k, 3) rows of (experiments so far, mean reward of the last
            rollout, max abs(f_g - 1) of the greedy action), one per update.
    """

    model: BaseAlgorithm
    factors: np.ndarray
    experiments: int
    falls: int
    history: list[Evaluation]
    seconds: float
    curve: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def summary(self, **run: Any) -> dict[str, Any]:
        """The run's keys (`run`: algo, seed, budget, ...) and what it cost and identified, as plain numbers."""
        cost = {"experiments": self.experiments, "falls": self.falls, "seconds": round(self.seconds, 1)}
        return {**run, **cost, "factors": self.factors.tolist()}


class TrainingCallback(BaseCallback):
    """Every `every` experiments: a curve row (experiments, recent mean reward, greedy gravity error), and with
    `show` a tqdm bar over the `total` experiments with the same figures."""

    def __init__(self, space: FactorSpace, total: int, *, every: int = 64, show: bool = False) -> None:
        super().__init__()
        self.space, self.total, self.every, self.show = space, total, every, show
        self.rows: list[tuple[float, float, float]] = []
        self.last = 0
        self.bar: Any = None

    def _on_training_start(self) -> None:
        if self.show:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=self.total, unit="exp", desc=type(self.model).__name__)

    def _on_step(self) -> bool:
        n = self.num_timesteps
        if self.bar is not None:
            self.bar.update(n - self.bar.n)
        if n - self.last >= self.every:
            self.last = n
            env: BanditVecEnv = self.training_env  # type: ignore[assignment]
            greedy = greedy_factors(self.model, env.box)
            reward = -float(np.mean([e.value for e in env.history[-self.every :]]))
            self.rows.append((float(n), reward, max_gravity_error(greedy, self.space)))
            if self.bar is not None:
                self.bar.set_postfix(reward=f"{reward:.3g}", greedy=np.array2string(greedy, precision=4))
        return True

    def _on_training_end(self) -> None:
        if self.bar is not None:
            self.bar.close()


def train(
    algo: str,
    objective: Objective,
    *,
    budget: int,
    low: np.ndarray | None = None,
    high: np.ndarray | None = None,
    seed: int = 0,
    n_envs: int = 16,
    save_path: str | Path | None = None,
    progress: bool = False,
    verbose: int = 0,
    hyperparams: dict[str, Any] | None = None,
) -> TrainResult:
    """Train PPO or SAC on one plant within `budget` experiments.

    Args:
        algo: "ppo" or "sac".
        objective: the plant (an `Objective`; counts experiments).
        budget: the most training experiments (= environment steps). PPO
            trains whole rollouts of `n_steps * n_envs`, so it uses the
            largest multiple of that within the budget; SAC a multiple of
            `n_envs`.
        low: (dim,) factor box; None for the env's `FACTOR_LOW`.
        high: (dim,) factor box; None for the env's `FACTOR_HIGH`.
        seed: seeds the algorithm (torch, numpy, action noise).
        n_envs: experiments per environment step (one batch).
        save_path: where to save the model (`.zip` added by SB3) and a
            `.json` summary; None to save nothing.
        progress: show a tqdm progress bar.
        verbose: stable-baselines3 verbosity (1 prints its rollout tables).
        hyperparams: overrides of `DEFAULT_HYPERPARAMS[algo]`.
    """
    if algo not in ALGOS:
        raise ValueError(f"unknown algo {algo!r}; choose one of {sorted(ALGOS)}")
    dim = objective.space.dim
    low = np.full(dim, FACTOR_LOW) if low is None else np.asarray(low, dtype=float)
    high = np.full(dim, FACTOR_HIGH) if high is None else np.asarray(high, dtype=float)
    params = {**DEFAULT_HYPERPARAMS[algo], **(hyperparams or {})}
    # PPO learns from whole rollouts of n_steps x n_envs experiments, SAC from steps of n_envs.
    batch = int(params["n_steps"]) * n_envs if algo == "ppo" else n_envs
    total = (budget // batch) * batch
    if total < batch:
        what = f"one rollout ({params['n_steps']} steps x {n_envs} envs)" if algo == "ppo" else f"n_envs = {n_envs}"
        raise ValueError(f"{algo.upper()} needs a budget of at least {what} = {batch} experiments, got {budget}")
    if algo == "ppo":
        params["batch_size"] = min(int(params["batch_size"]), batch)
    else:
        params["learning_starts"] = min(int(params["learning_starts"]), max(total - n_envs, 0))
    env = BanditVecEnv(objective, low, high, n_envs=n_envs, budget=total)
    model = ALGOS[algo]("MlpPolicy", env, seed=seed, verbose=verbose, device="cpu", **params)
    curve = TrainingCallback(objective.space, total, every=max(n_envs, 64), show=progress)
    start = time.time()
    model.learn(total_timesteps=total, callback=curve, progress_bar=False)
    history = list(env.history)
    curve_rows = np.array(curve.rows, dtype=float).reshape(-1, 3)
    result = TrainResult(model, greedy_factors(model, env.box), env.experiments, sum(e.fell for e in history), history,
                         time.time() - start, curve_rows)  # fmt: skip
    if save_path is not None:
        save(result, save_path, algo=algo, seed=seed, budget=budget)
    return result


def save(result: TrainResult, path: str | Path, *, algo: str, seed: int, budget: int) -> Path:
    """Save the model (`path.zip`) and a JSON summary (`path.json`, `TrainResult.summary`); returns the zip path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    result.model.save(path)
    summary = {**result.summary(algo=algo, seed=seed, budget=budget), "curve": result.curve.tolist()}
    atomic_write(path.with_suffix(".json"), lambda fh: json.dump(summary, fh, indent=2))
    return path.with_suffix(".zip")


class RLStrategy(Identifier):
    """An RL algorithm as an `Identifier`: train within the budget, report the greedy action.

    Budget = environment steps = experiments: training uses all but one
    (rounded down to whole PPO rollouts or SAC batches), and the last one
    measures the greedy factor vector so the row has a value and a fall
    flag. Falls count every training experiment that fell, plus the check.

    Options:
        n_envs: experiments per environment step (default 16).
        save_path: save the trained model there (None: not saved).
        progress: show a progress bar (default False).
        hyperparams: overrides of `DEFAULT_HYPERPARAMS`.
    """

    algo: str = ""

    def __init__(
        self,
        *,
        n_envs: int = 16,
        save_path: str | None = None,
        progress: bool = False,
        hyperparams: dict[str, Any] | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.n_envs = int(n_envs)
        self.options = {"save_path": save_path, "progress": bool(progress), "hyperparams": hyperparams}
        self.trained: TrainResult | None = None
        self.check: Evaluation | None = None

    def identify(self, objective: Any) -> SearchResult:
        """Train on `objective` within the budget, then measure the greedy factors once."""
        if objective.space != self.space:
            raise ValueError(f"strategy built for factors {self.space.names}, objective has {objective.space.names}")
        box = {"low": self.low, "high": self.high}
        run = {"budget": self.budget - 1, "seed": self.seed, "n_envs": self.n_envs}
        self.trained = train(self.algo, objective, **box, **run, **self.options)  # type: ignore[arg-type]
        self.history.extend(self.trained.history)
        out = objective.evaluate_batch(self.trained.factors[None])
        self.check = Evaluation(self.trained.factors.copy(), float(out.values[0]), bool(out.fell[0]))
        self.history.append(self.check)
        return self.result

    def best_at(self, k: int) -> Evaluation | None:
        """None during training (samples are exploration, not answers); the greedy check at the end."""
        if self.check is None or k < len(self.history):
            return None
        return self.check

    @property
    def result(self) -> SearchResult:
        if self.check is None:
            return super().result
        falls = sum(e.fell for e in self.history)
        return SearchResult(self.check.factors.copy(), self.check.value, len(self.history), falls, list(self.history))


class PPOStrategy(RLStrategy):
    """PPO (stable-baselines3) on the one-step bandit; see `RLStrategy`."""

    algo = "ppo"


class SACStrategy(RLStrategy):
    """SAC (stable-baselines3) on the one-step bandit; see `RLStrategy`."""

    algo = "sac"


PROG = "python -m baselines.rl"


def build_parser() -> argparse.ArgumentParser:
    from oscid.options import Parser, int_at_least

    parser = Parser(prog=PROG, description=__doc__.splitlines()[0])
    parser.add_argument("--algo", choices=sorted(ALGOS), required=True, help="the stable-baselines3 algorithm")
    parser.add_argument("--env", default="OscId-1dof", help="one-experiment env id (default OscId-1dof)")
    parser.add_argument(
        "--budget", type=int_at_least(1), default=2000, help="experiments (= environment steps), default 2000"
    )
    parser.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the learner and the env (default 0)")
    parser.add_argument("--n-envs", type=int_at_least(1), default=16, help="parallel envs per step (default 16)")
    parser.add_argument(
        "--steps", type=int_at_least(1), default=None, help="env option: steps per experiment (default 5000)"
    )
    parser.add_argument(
        "--save", default=None, help="path to save the model (.zip) and summary (.json); its folder must exist"
    )
    parser.add_argument("--verbose", type=int, choices=(0, 1, 2), default=0, help="stable-baselines3 verbosity")
    return parser


def _main(argv: list[str] | None) -> int:
    from oscid.options import CliError, check_out_folder

    args = build_parser().parse_args(argv)
    import osc_env

    ids = osc_env.one_experiment_ids()
    if args.env not in ids:
        raise CliError(f"--env must be a one-experiment OscId env, one of {ids}, got {args.env!r}")
    if args.save is not None:
        check_out_folder("--save", args.save)
    env_kwargs = {} if args.steps is None else {"steps": args.steps}
    objective = Objective(args.env, env_kwargs=env_kwargs)
    run = {"budget": args.budget, "seed": args.seed, "n_envs": args.n_envs, "verbose": args.verbose}
    result = train(args.algo, objective, **run, save_path=args.save, progress=True)
    check = objective.run_batch(result.factors[None])[0]
    error = max_gravity_error(result.factors, objective.space)
    summary = result.summary(algo=args.algo, env=args.env, budget=args.budget, seed=args.seed)
    checked = {"check_fell": bool(check.fell), "check_frequency": check.frequency.tolist()}
    print(json.dumps({**summary, "max_gravity_error": error, **checked, "reached_1e-2": bool(error <= 1e-2)}, indent=2))
    if not math.isfinite(float(np.sum(result.factors))):
        raise RuntimeError(f"non-finite factors {result.factors.tolist()}")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line: train one algorithm on one env and print what it identified (exit 2 on bad input)."""
    from oscid.options import run_cli

    return run_cli(PROG, _main, argv)


if __name__ == "__main__":
    raise SystemExit(main())

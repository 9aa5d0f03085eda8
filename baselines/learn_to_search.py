"""Learning to search: PPO on `OscIdSearch-*` sessions, compared with bisection on unseen robots.

Training draws robots from the env's seeded generator (`reset(seed=seed)`
once, then the env's own stream); evaluation draws *unseen* robots from
`reset(seed=EVAL_SEED_BASE + i)`, a seed range training never uses, and runs
on each robot, with the same budget of K experiments:

- the trained PPO policy (deterministic actions), one session;
- the `bisection` strategy (`search/strategies/bisection.py`,
  `coriolis="hold"`) driven through `SessionObjective`, which runs its factor
  vectors on the same robot in the same nominal coordinates as the env.

Both answers are scored the same way: the standing experiment with the
lowest mean frequency, its error max_a |true_factor_a - 1|, and the falls.

Full run (documented, not in CI):

    python -m baselines.learn_to_search --env OscIdSearch-1dof --session-length 12 \
        --train-experiments 20000 --eval-robots 20 --save runs/l2s_1dof
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import gymnasium as gym
import numpy as np
from gymnasium.wrappers import RescaleAction

import osc_env  # noqa: F401  (registers the ids)
from baselines.session_eval import EVAL_SEED_BASE, SessionObjective, SessionScore, run_bisection
from osc_env.envs.search import OscIdSearchEnv
from search.bench.store import atomic_write

if TYPE_CHECKING:
    from stable_baselines3 import PPO

__all__ = ["SessionObjective", "SessionScore", "compare", "main", "run_bisection", "run_policy", "train"]

#: PPO settings for K-step sessions (small nets; 2 cores).
PPO_DEFAULTS: dict[str, Any] = {
    "n_steps": 192,
    "batch_size": 64,
    "n_epochs": 10,
    "learning_rate": 1e-3,
    "gamma": 1.0,  # the return telescopes to the session's final precision
    "gae_lambda": 0.95,
    "ent_coef": 0.0,
    "policy_kwargs": {"net_arch": [64, 64], "log_std_init": -1.0},
}


def run_policy(env: gym.Env, model: PPO, seed: int) -> SessionScore:
    """One deterministic session of the trained policy on the robot drawn by `reset(seed=seed)`."""
    obs, _ = env.reset(seed=seed)
    info: dict[str, Any] = {}
    done = False
    while not done:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, terminated, truncated, info = env.step(action)
        done = terminated or truncated
    return SessionScore(float(info["best_error"]), int(info["falls"]), int(info["experiments"]))


def make_env(env_id: str, env_kwargs: dict[str, Any]) -> gym.Env:
    """The search env with actions rescaled to [-1, 1] (no TimeLimit: the env truncates itself)."""
    return RescaleAction(gym.make(env_id, **env_kwargs).unwrapped, -1.0, 1.0)


def train(
    env_id: str,
    *,
    experiments: int,
    seed: int = 0,
    n_envs: int = 2,
    env_kwargs: dict[str, Any] | None = None,
    save_path: str | Path | None = None,
    verbose: int = 0,
    hyperparams: dict[str, Any] | None = None,
) -> PPO:
    """Train PPO on `env_id` sessions for about `experiments` experiments (= env steps)."""
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv

    kwargs = env_kwargs or {}
    vec = DummyVecEnv([lambda: make_env(env_id, kwargs) for _ in range(n_envs)])
    vec.seed(seed)
    params = {**PPO_DEFAULTS, **(hyperparams or {})}
    params["n_steps"] = min(int(params["n_steps"]), max(experiments // n_envs, 2))
    params["batch_size"] = min(int(params["batch_size"]), params["n_steps"] * n_envs)
    model = PPO("MlpPolicy", vec, seed=seed, verbose=verbose, device="cpu", **params)
    model.learn(total_timesteps=experiments, progress_bar=False)
    if save_path is not None:
        Path(save_path).parent.mkdir(parents=True, exist_ok=True)
        model.save(save_path)
    return model


def compare(env_id: str, model: PPO, *, robots: int, env_kwargs: dict[str, Any] | None = None) -> dict[str, Any]:
    """PPO sessions against bisection on `robots` unseen robots; per-method summaries and rows."""
    kwargs = env_kwargs or {}
    policy_env = make_env(env_id, kwargs)
    bisect_env: OscIdSearchEnv = gym.make(env_id, **kwargs).unwrapped  # type: ignore[assignment]
    rows = []
    for i in range(robots):
        seed = EVAL_SEED_BASE + i
        p = run_policy(policy_env, model, seed)
        b = run_bisection(bisect_env, seed)
        rows.append(
            {
                "seed": seed,
                "ppo_error": p.error,
                "ppo_falls": p.falls,
                "bisection_error": b.error,
                "bisection_falls": b.falls,
                "bisection_experiments": b.experiments,
            }
        )

    def summary(key: str) -> dict[str, float]:
        err = np.array([r[f"{key}_error"] for r in rows])
        falls = np.array([r[f"{key}_falls"] for r in rows])
        return {
            "median_error": float(np.median(err)),
            "mean_log10_error": float(np.mean(np.log10(err + 1e-12))),
            "max_error": float(err.max()),
            "within_1e-2": float(np.mean(err <= 1e-2)),
            "mean_falls": float(falls.mean()),
        }

    return {"ppo": summary("ppo"), "bisection": summary("bisection"), "rows": rows}


PROG = "python -m baselines.learn_to_search"


def build_parser() -> argparse.ArgumentParser:
    from oscid.options import Parser, finite_at_least, int_at_least

    parser = Parser(prog=PROG, description="PPO on OscIdSearch sessions vs bisection on unseen robots")
    parser.add_argument("--env", default="OscIdSearch-1dof", help="learn-to-search env id (default OscIdSearch-1dof)")
    parser.add_argument(
        "--session-length", type=int_at_least(1), default=12, help="experiments per session (default 12)"
    )
    parser.add_argument("--steps", type=int_at_least(1), default=5000, help="steps per experiment (default 5000)")
    parser.add_argument(
        "--fall-cost", type=finite_at_least(0.0), default=0.5, help="env option fall_cost: reward lost per fall"
    )
    parser.add_argument(
        "--train-experiments", type=int_at_least(1), default=20000, help="training experiments (default 20000)"
    )
    parser.add_argument(
        "--eval-robots", type=int_at_least(1), default=20, help="unseen robots to compare on (default 20)"
    )
    parser.add_argument("--seed", type=int_at_least(0), default=0, help="seed of training (default 0)")
    parser.add_argument("--n-envs", type=int_at_least(1), default=2, help="parallel sessions (default 2)")
    parser.add_argument(
        "--save", default=None, help="path for the model (.zip) and the comparison (.json); its folder must exist"
    )
    parser.add_argument("--verbose", type=int, choices=(0, 1, 2), default=1, help="stable-baselines3 verbosity")
    return parser


def _main(argv: list[str] | None) -> int:
    from oscid.options import CliError, check_out_folder

    if argv and argv[0] == "evaluate":
        from baselines.session_eval import evaluate_main

        return evaluate_main(argv[1:])
    if argv and argv[0] == "curves":
        from baselines.session_eval import curves_main

        return curves_main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.env not in osc_env.SEARCH_ENV_IDS:
        raise CliError(f"--env must be one of {sorted(osc_env.SEARCH_ENV_IDS)}, got {args.env!r}")
    if args.save is not None:
        check_out_folder("--save", args.save)
    env_kwargs = {"session_length": args.session_length, "steps": args.steps, "fall_cost": args.fall_cost}
    gym.make(args.env, **env_kwargs)  # bad options fail here, in one line, before any training
    start = time.time()
    model = train(
        args.env,
        experiments=args.train_experiments,
        seed=args.seed,
        n_envs=args.n_envs,
        env_kwargs=env_kwargs,
        save_path=args.save,
        verbose=args.verbose,
    )
    trained = time.time() - start
    out = compare(args.env, model, robots=args.eval_robots, env_kwargs=env_kwargs)
    out.update(
        {
            "env": args.env,
            "env_kwargs": env_kwargs,
            "train_experiments": args.train_experiments,
            "train_seconds": round(trained, 1),
            "seed": args.seed,
        }
    )
    text = json.dumps({k: v for k, v in out.items() if k != "rows"}, indent=2)
    print(text)
    if args.save is not None:
        atomic_write(Path(args.save).with_suffix(".json"), lambda fh: json.dump(out, fh, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line (exit 2 on bad input).

    `evaluate ...`: the shipped learned searcher against bisection, secant
    and response-fit on unseen robots (`baselines.session_eval`); `curves
    --out F.png [--json R.json ...]`: the shipped searchers' training curves;
    otherwise train PPO on sessions and compare it with bisection.
    """
    from oscid.options import run_cli

    return run_cli(PROG, _main, sys.argv[1:] if argv is None else argv)


if __name__ == "__main__":
    raise SystemExit(main())

"""How long one 5000-step experiment takes through `env.step`, for 1-, 2- and 3-DOF.

Prints one `name: value` line per figure. Run: `python benchmarks/env_step.py`.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import osc_env


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=10, help="experiments per env (default 10)")
    args = parser.parse_args()
    for env_id, n in sorted(osc_env.ENV_IDS.items()):
        env = gym.make(env_id)
        env.reset(seed=0)
        action = np.concatenate([np.full(n, 1.1), np.ones(n - 1)])
        env.step(action)  # warm-up
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            env.step(action)
            times.append(time.perf_counter() - t0)
        steps = env.unwrapped.config.steps
        best, median = min(times), float(np.median(times))
        print(f"env_step_{n}dof_s_per_experiment_median: {median:.4f}")
        print(f"env_step_{n}dof_s_per_experiment_best: {best:.4f}")
        print(f"env_step_{n}dof_us_per_step: {1e6 * median / steps:.2f}")


if __name__ == "__main__":
    main()

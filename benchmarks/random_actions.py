"""10^5 random actions across the three envs, through the batched engine: count non-finite outputs.

Actions are drawn uniformly from each env's action box by a seeded generator
(a third of them from the box's edges and the neighbourhood of 1.0, where the
arm is neutral), run in batches of `--batch` with `Experiment.run_batch`, and
turned into observations and rewards exactly as `env.step` does. Prints one
`name: value` line per figure; `nonfinite_total: 0` is the claim.
"""

from __future__ import annotations

import argparse
import sys
import time

import gymnasium as gym
import numpy as np
from tqdm import tqdm

import osc_env


def draw_actions(rng: np.random.Generator, low: np.ndarray, high: np.ndarray, count: int) -> np.ndarray:
    a = rng.uniform(low, high, (count, len(low)))
    edge = rng.random(count) < 1 / 6
    a[edge] = np.where(rng.random((int(edge.sum()), len(low))) < 0.5, low, high)
    near = (rng.random(count) < 1 / 6) & ~edge
    a[near] = np.clip(1.0 + rng.normal(0.0, 1e-3, (int(near.sum()), len(low))), low, high)
    return a


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--count", type=int, default=100_000, help="actions in all (default 100000)")
    parser.add_argument("--batch", type=int, default=1024, help="experiments per batched call (default 1024)")
    parser.add_argument("--steps", type=int, default=5000, help="steps per experiment (default 5000)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    ids = sorted(osc_env.ENV_IDS)
    per_env = [args.count // len(ids) + (i < args.count % len(ids)) for i in range(len(ids))]
    total_bad = 0
    t0 = time.perf_counter()
    with tqdm(total=args.count, file=sys.stderr, desc="random actions") as bar:
        for env_id, count in zip(ids, per_env, strict=True):
            env = gym.make(env_id, steps=args.steps).unwrapped
            space = env.action_space
            bad = falls = 0
            done = 0
            while done < count:
                k = min(args.batch, count - done)
                actions = draw_actions(rng, space.low, space.high, k)
                for r in env.experiment.run_batch(actions):
                    obs, reward = env.observe(r), env.score(r)
                    finite = np.all(np.isfinite(obs)) and np.isfinite(reward)
                    finite = finite and all(np.all(np.isfinite(x)) for x in (r.frequency, r.periods, r.amplitude))
                    bad += not finite
                    falls += r.fell
                done += k
                bar.update(k)
            print(f"{env_id}_actions: {count}")
            print(f"{env_id}_falls: {falls}")
            print(f"{env_id}_nonfinite: {bad}")
            total_bad += bad
    print(f"actions_total: {args.count}")
    print(f"wall_s: {time.perf_counter() - t0:.1f}")
    print(f"nonfinite_total: {total_bad}")
    return 0 if total_bad == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())

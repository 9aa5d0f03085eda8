"""Identification error of the classical baselines next to the oscillation method, noiseless and noisy.

For each env, noise level and seed: least squares (plain and physically
consistent), `mujoco-sysid` and the oscillation method (`bisection`, budget
as given) run on the same plant with the same sensor noise; printed as a
markdown table of max |f_g - 1| (gravity factors) and max |f_c - 1|
(Coriolis), median over seeds, plus the least-squares condition number.

Noise levels (std of zero-mean Gaussian noise per sample):

| level | angle (rad) | rate (rad/s) | torque (N m) |
|-------|-------------|--------------|--------------|
| none  | 0           | 0            | 0            |
| low   | 1e-4        | 1e-3         | 1e-2         |
| high  | 1e-3        | 1e-2         | 1e-1         |

Angle and rate noise go into both the oscillation experiments (env options
`angle_noise`, `rate_noise`) and the excitation; torque noise only into the
excitation (the oscillation method measures no torque).

    python -m benchmarks.baselines_noise --envs OscId-1dof OscId-3dof --seeds 3 --budget 200
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numpy as np

LEVELS: dict[str, tuple[float, float, float]] = {
    "none": (0.0, 0.0, 0.0),
    "low": (1e-4, 1e-3, 1e-2),
    "high": (1e-3, 1e-2, 1e-1),
}


def run_one(method: str, env_id: str, level: str, seed: int, budget: int) -> dict[str, Any]:
    from search.base import make_strategy
    from search.objective import Objective

    angle, rate, torque = LEVELS[level]
    objective = Objective(env_id, env_kwargs={"angle_noise": angle, "rate_noise": rate}, seed=seed)
    n = objective.n_links
    rng = np.random.default_rng(seed)
    dim = 2 * n - 1
    low, high = rng.uniform(0.5, 0.9, dim), rng.uniform(1.6, 2.5, dim)
    options: dict[str, Any] = {}
    name = method
    if method.startswith("least-squares"):
        name = "least-squares"
        options = {"consistent": method.endswith("consistent"), "torque_noise": torque}
    elif method == "mujoco-sysid":
        options = {"torque_noise": torque}
    strategy = make_strategy(name, n_links=n, low=low, high=high,
                             budget=2 if name != "bisection" else budget, seed=seed, **options)
    start = time.time()
    result = strategy.optimize(objective)
    f = result.best_factors
    row = {
        "method": method, "env": env_id, "level": level, "seed": seed,
        "gravity_error": float(np.max(np.abs(f[:n] - 1.0))),
        "coriolis_error": float(np.max(np.abs(f[n:] - 1.0))) if n > 1 else float("nan"),
        "experiments": result.experiments, "falls": result.falls, "seconds": time.time() - start,
    }
    est = getattr(strategy, "estimate", None)
    if est is not None and hasattr(est, "condition"):
        row["condition"] = est.condition
    return row


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["OscId-1dof", "OscId-3dof"])
    parser.add_argument("--levels", nargs="+", default=list(LEVELS), choices=list(LEVELS))
    parser.add_argument("--methods", nargs="+",
                        default=["least-squares-plain", "least-squares-consistent", "mujoco-sysid", "bisection"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--budget", type=int, default=200, help="experiments for the oscillation method")
    args = parser.parse_args(argv)
    rows = []
    for env_id in args.envs:
        for level in args.levels:
            for method in args.methods:
                for seed in range(args.seeds):
                    try:
                        rows.append(run_one(method, env_id, level, seed, args.budget))
                    except RuntimeError as exc:  # a solver failure is reported, never hidden
                        rows.append({"method": method, "env": env_id, "level": level, "seed": seed,
                                     "error": str(exc)[:80]})
                    print(rows[-1], flush=True)
    print("\n| env | noise | method | experiments | max abs(f_g - 1) (median) | max abs(f_c - 1) (median) | "
          "cond(Y) | failures |")
    print("|---|---|---|---|---|---|---|---|")
    for env_id in args.envs:
        for level in args.levels:
            for method in args.methods:
                group = [r for r in rows if (r["env"], r["level"], r["method"]) == (env_id, level, method)]
                ok = [r for r in group if "error" not in r]
                if not ok:
                    print(f"| {env_id} | {level} | {method} | - | - | - | - | {len(group)} |")
                    continue
                g = np.median([r["gravity_error"] for r in ok])
                c = np.median([r["coriolis_error"] for r in ok])
                cond = np.median([r["condition"] for r in ok]) if "condition" in ok[0] else float("nan")
                exps = int(np.median([r["experiments"] for r in ok]))
                print(f"| {env_id} | {level} | {method} | {exps} | {g:.2e} | {c:.2e} | {cond:.3g} | "
                      f"{len(group) - len(ok)} |")


if __name__ == "__main__":
    main()

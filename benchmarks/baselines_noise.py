"""Identification error of the classical baselines next to the oscillation method, noiseless and noisy.

For each env, noise level and seed (in the search box `oscid bench` draws
for that seed): least squares (plain and physically consistent),
`mujoco-sysid` and the oscillation method (`bisection`, budget as given)
run on the same plant with the same sensor noise; printed as a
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
    from osc_env.core.scoring import max_coriolis_error, max_gravity_error
    from search.base import run_search
    from search.bench.box import draw_box
    from search.objective import Objective
    from search.registry import make_strategy

    angle, rate, torque = LEVELS[level]
    objective = Objective(env_id, env_kwargs={"angle_noise": angle, "rate_noise": rate}, seed=seed)
    space = objective.space
    low, high = draw_box(seed, space.dim)  # the benchmark's box of this seed
    options: dict[str, Any] = {}
    name = method
    if method.startswith("least-squares"):
        name = "least-squares"
        options = {"consistent": method.endswith("consistent"), "torque_noise": torque}
    elif method == "mujoco-sysid":
        options = {"torque_noise": torque}
    strategy = make_strategy(
        name, space=space, low=low, high=high, budget=2 if name != "bisection" else budget, seed=seed, **options
    )
    start = time.time()
    result = run_search(strategy, objective)
    f = result.best_factors
    row = {
        "method": method,
        "env": env_id,
        "level": level,
        "seed": seed,
        "gravity_error": max_gravity_error(f, space),
        "coriolis_error": max_coriolis_error(f, space),
        "experiments": result.experiments,
        "falls": result.falls,
        "seconds": time.time() - start,
    }
    est = getattr(strategy, "estimate", None)
    if est is not None and hasattr(est, "condition"):
        row["condition"] = est.condition
    return row


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["OscId-1dof", "OscId-3dof"])
    parser.add_argument("--levels", nargs="+", default=list(LEVELS), choices=list(LEVELS))
    parser.add_argument(
        "--methods", nargs="+", default=["least-squares-plain", "least-squares-consistent", "mujoco-sysid", "bisection"]
    )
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
                        rows.append(
                            {"method": method, "env": env_id, "level": level, "seed": seed, "error": str(exc)[:80]}
                        )
                    print(rows[-1], flush=True)
    print(
        "\n| env | noise | method | experiments | max abs(f_g - 1) (median) | max abs(f_c - 1) (median) | "
        "cond(Y) | failures |"
    )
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
                print(
                    f"| {env_id} | {level} | {method} | {exps} | {g:.2e} | {c:.2e} | {cond:.3g} | "
                    f"{len(group) - len(ok)} |"
                )


if __name__ == "__main__":
    main()

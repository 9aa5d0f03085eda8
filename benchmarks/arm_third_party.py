"""`response-fit` on arm MJCFs the project did not write, as shipped: noiseless, budget 12, seeds 0..2.

    python benchmarks/arm_third_party.py [--seeds 3] [--budget 12] [--arms panda xarm7 ...]

The models are robosuite's robot files (found with `importlib.util.find_spec`,
without importing robosuite; nothing is downloaded: a package that is not
installed is said so and skipped). Each runs as `gym.make("OscId-arm",
model=<its path>)` with no option, in the benchmark's per-seed box
(`search.bench.box.draw_box`). Printed per arm and seed: the max |f - 1| over
the identifiable bodies, the experiments, the falls and the fit's reported
std; a body the experiment cannot see is NaN by design and not scored.
"""

from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import numpy as np

from search.bench.box import draw_box
from search.objective import Objective
from search.registry import make_strategy

ARMS = ("panda", "xarm7", "kinova3", "iiwa", "jaco", "sawyer", "ur5e")


def robosuite_robots() -> Path | None:
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0]) / "models" / "assets" / "robots"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--budget", type=int, default=12)
    ap.add_argument("--arms", nargs="+", default=list(ARMS))
    args = ap.parse_args()
    root = robosuite_robots()
    if root is None:
        raise SystemExit("robosuite is not installed (pip install robosuite): its robot MJCFs are the models here")
    print("| arm (robosuite) | seed | n | unseen | max error (identifiable) | experiments | falls | max std |")
    print("|---|---|---|---|---|---|---|---|")
    for name in args.arms:
        path = root / name / "robot.xml"
        for seed in range(args.seeds):
            try:
                objective = Objective("OscId-arm", env_kwargs={"model": str(path)}, seed=seed)
            except ValueError as exc:
                print(f"| {name} | {seed} | - | - | refused: {str(exc)[:80]} | - | - | - |")
                break
            space = objective.space
            low, high = draw_box(seed, space.dim)
            strategy = make_strategy("response-fit", space=space, low=low, high=high, budget=args.budget, seed=seed)
            result = strategy.optimize(objective)  # type: ignore[attr-defined]
            seen = np.array(space.gravity)
            err = float(np.max(np.abs(result.best_factors[seen] - 1.0)))
            std = float(np.max(result.uncertainty[seen]))
            unseen = ",".join(n for n, s in zip(space.names, seen, strict=True) if not s) or "-"
            print(
                f"| {name} | {seed} | {space.dim} | {unseen} | {err:.2e} | {result.experiments} | {result.falls} "
                f"| {std:.1e} |",
                flush=True,
            )


if __name__ == "__main__":
    main()

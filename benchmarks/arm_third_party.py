"""`response-fit` on arm MJCFs the project did not write, as shipped: noiseless, budget 12, seeds 0..2.

    python benchmarks/arm_third_party.py [--seeds 3] [--budget 12] [--arms panda xarm7 ...] [--out FILE]

The models are robosuite's robot files (found with `importlib.util.find_spec`,
without importing robosuite; nothing is downloaded: a package that is not
installed is said so and skipped): every one that `benchmarks/any_arm.py`
loads as a serial arm, baxter with its left arm held (`lock`, as there).
Each runs as `gym.make("OscId-arm", model=<its path>)` with no other option,
in the benchmark's per-seed box (`search.bench.box.draw_box`). Printed per
arm and seed: the factor combinations no gravity torque sees
(`blind_combinations`: beyond the unseen bodies), the max |f - 1| over the
identifiable bodies, the experiments, the falls, the steps the experiments ran (shortest and
longest: the strategy shortens them before unstable modes tip the arm) and
the fit's largest reported std; a body the experiment cannot see is NaN by
design and not scored.

With `--out FILE` every finished run is kept in FILE (JSON, rewritten whole
through a temporary file after each run) and a later call with the same
FILE prints the runs it holds instead of running them again: the arms can
be run one call at a time and an interrupted run resumed. Delete FILE after
changing the code.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.any_arm import BAXTER_LEFT
from search.bench.box import draw_box
from search.objective import Objective
from search.registry import make_strategy

ARMS = ("panda", "xarm7", "kinova3", "iiwa", "jaco", "sawyer", "ur5e", "spot_arm", "baxter")
#: Options beyond the model path: baxter has two arms; its left one is held (benchmarks/any_arm.py).
OPTIONS: dict[str, dict[str, Any]] = {"baxter": {"lock": BAXTER_LEFT}}
HEADER = (
    "| arm (robosuite) | seed | n | unseen | gravity-blind combination | max error (identifiable) | experiments "
    "| falls | steps per experiment | max std |\n|---|---|---|---|---|---|---|---|---|---|"
)


def robosuite_robots() -> Path | None:
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0]) / "models" / "assets" / "robots"


def run_one(path: Path, name: str, seed: int, budget: int) -> dict[str, Any]:
    """One run of `response-fit` on one arm and seed, as a table row's fields."""
    options = {"model": str(path), **OPTIONS.get(name, {})}
    try:
        objective = Objective("OscId-arm", env_kwargs=options, seed=seed)
    except ValueError as exc:
        return {"refused": str(exc)[:80]}
    space = objective.space
    low, high = draw_box(seed, space.dim)
    strategy = make_strategy("response-fit", space=space, low=low, high=high, budget=budget, seed=seed)
    steps: list[int] = []
    run_batch = objective.run_batch

    def counted(factors: np.ndarray, **kwargs: Any) -> Any:
        results = run_batch(factors, **kwargs)
        steps.extend(r.steps_run for r in results)
        return results

    objective.run_batch = counted  # type: ignore[method-assign]
    result = strategy.optimize(objective)  # type: ignore[attr-defined]
    seen = np.array(space.gravity)
    return {
        "n": space.dim,
        "unseen": ",".join(n for n, s in zip(space.names, seen, strict=True) if not s) or "-",
        "blind": blind_combinations(objective.experiment.arm.gravity_blind(), space.names),  # type: ignore[attr-defined]
        "error": float(np.max(np.abs(result.best_factors[seen] - 1.0))),
        "experiments": result.experiments,
        "falls": result.falls,
        "steps": [min(steps), max(steps)],
        "std": float(np.max(result.uncertainty[seen])),
    }


def blind_combinations(blind: np.ndarray, names: tuple[str, ...]) -> str:
    """The gravity-blind directions (`ArmModel.gravity_blind`) that combine bodies, as text; "-" if none."""
    parts = []
    for d in blind:
        if np.max(np.abs(d)) < 1 - 1e-9:  # a single body's own direction is the unseen column's
            d = d * np.sign(d[np.flatnonzero(np.abs(d) > 1e-6)[0]])  # first term positive
            parts.append(" ".join(f"{c:+.2f} {n}" for c, n in zip(d, names, strict=True) if abs(c) > 1e-6))
    return "; ".join(parts) or "-"


def row(name: str, seed: int, r: dict[str, Any]) -> str:
    if "refused" in r:
        return f"| {name} | {seed} | - | - | - | refused: {r['refused']} | - | - | - | - |"
    lo, hi = r["steps"]
    return (
        f"| {name} | {seed} | {r['n']} | {r['unseen']} | {r['blind']} | {r['error']:.2e} | {r['experiments']} "
        f"| {r['falls']} "
        f"| {lo}-{hi} | {r['std']:.1e} |"
    )


def load(path: Path | None) -> dict[str, Any]:
    if path is None or not path.exists():
        return {}
    kept: dict[str, Any] = json.loads(path.read_text())
    return kept


def save(path: Path, kept: dict[str, Any]) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump(kept, f, indent=1, sort_keys=True)
    os.replace(tmp, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--budget", type=int, default=12)
    ap.add_argument("--arms", nargs="+", default=list(ARMS))
    ap.add_argument("--out", type=Path, default=None, help="keep finished runs here and skip them next time")
    args = ap.parse_args()
    if args.seeds < 1 or args.budget < 1:
        ap.error(f"--seeds and --budget must be at least 1, got {args.seeds} and {args.budget}")
    root = robosuite_robots()
    if root is None:
        raise SystemExit("robosuite is not installed (pip install robosuite): its robot MJCFs are the models here")
    unknown = [a for a in args.arms if not (root / a / "robot.xml").is_file()]
    if unknown:
        ap.error(f"no robosuite robot {unknown[0]!r}; robosuite has {sorted(p.name for p in root.iterdir())}")
    kept = load(args.out)
    print(HEADER)
    for name in args.arms:
        for seed in range(args.seeds):
            key = f"{name}/{seed}/{args.budget}"
            if key not in kept:
                kept[key] = run_one(root / name / "robot.xml", name, seed, args.budget)
                if args.out is not None:
                    save(args.out, kept)
            print(row(name, seed, kept[key]), flush=True)
            if "refused" in kept[key]:
                break


if __name__ == "__main__":
    main()

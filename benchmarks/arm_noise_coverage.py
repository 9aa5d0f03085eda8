"""Whether `response-fit`'s reported std on the arms covers its error under noise.

    python benchmarks/arm_noise_coverage.py [--noise 1e-4] [--seeds 3] [--budget 30]

Runs `response-fit` on OscId-ur5e and OscId-iiwa14 as `python -m search.bench
--noise L` does (the same per-seed box and env options), one run after
another, printing each as it ends: the max |f - 1| over the identifiable
bodies, its max off the arm's gravity-blind span (`split_error`), the
falls, and per body |f - 1| / std (inf std: the fit says it does not
know). Then, over the bodies with a finite std: their number, the mean
of |f - 1| / std (about 0.8 for a normal error whose std is right), and the
share within 2 std.
"""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from search.base import SearchResult
from search.bench.box import draw_box
from search.bench.plan import noise_options
from search.bench.store import BenchError
from search.objective import Objective
from search.registry import make_strategy

ENVS = ("OscId-ur5e", "OscId-iiwa14")


def fit(env: str, options: dict[str, Any], seed: int, budget: int) -> tuple[Objective, SearchResult]:
    """One `response-fit` run on `env` with `options`, as `python -m search.bench` runs it (the seed's box)."""
    objective = Objective(env, env_kwargs=options, nthread=1, seed=seed)
    space = objective.space
    low, high = draw_box(seed, space.dim)
    strategy = make_strategy("response-fit", space=space, low=low, high=high, budget=budget, seed=seed)
    return objective, strategy.optimize(objective)  # type: ignore[attr-defined]


def split_error(objective: Objective, result: SearchResult) -> tuple[float, float]:
    """The identifiable bodies' error's length along the arm's gravity-blind span and its max |f - 1| off it.

    The span is `osc_env.arm.model.ArmModel.gravity_blind` (the answer key's
    masses: a benchmark's, never the searcher's).
    """
    seen = np.array(objective.space.gravity, dtype=bool)
    err = np.where(seen, result.best_factors - 1.0, 0.0)
    blind = objective.experiment.arm.gravity_blind()  # type: ignore[attr-defined]
    along = blind.T @ (blind @ err)
    return float(np.linalg.norm(along)), float(np.max(np.abs(err - along)[seen]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--noise", type=float, default=1e-4)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--budget", type=int, default=30)
    args = ap.parse_args()
    if args.seeds < 1:
        ap.error(f"--seeds must be at least 1, got {args.seeds}")
    ratios: list[float] = []
    unknown = 0
    print(
        "| env | seed | max error | max error off the blind span | falls | experiments | per body: abs(error) / std |"
    )
    print("|---|---|---|---|---|---|---|")
    for env in ENVS:
        for seed in range(args.seeds):
            try:
                objective, result = fit(env, noise_options(args.noise, {}), seed, args.budget)
            except (ValueError, BenchError) as exc:
                ap.error(str(exc))
            seen = np.array(objective.space.gravity, dtype=bool)
            err = np.abs(result.best_factors[seen] - 1.0)
            std = np.asarray(result.uncertainty)[seen]
            finite = np.isfinite(std)
            ratios += list(err[finite] / std[finite])
            unknown += int(np.sum(~finite))
            shown = " ".join("inf" if not np.isfinite(s) else f"{e / s:.2g}" for e, s in zip(err, std, strict=True))
            off = split_error(objective, result)[1]
            line = f"| {env} | {seed} | {np.nanmax(err):.3g} | {off:.3g} | {result.falls} | {result.experiments} "
            line += f"| {shown} |"
            print(line, flush=True)
    r = np.array(ratios)
    print(
        f"\nbodies with a finite std: {len(r)} (std inf: {unknown}); mean |error| / std {np.mean(r):.2f}; "
        f"within 2 std: {np.mean(r <= 2.0):.0%}"
    )


if __name__ == "__main__":
    main()

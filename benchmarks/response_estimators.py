"""Refit the experiments `response-fit` ran with each estimator of `search.response.estimator`: same data.

    python benchmarks/response_estimators.py OscId-3dof --noise 1e-4 --budget 10 --seeds 5

Per seed (the benchmark's box and noise seeds), `response-fit` runs its own
design with the default estimator; its recorded readings are then refitted
with "naive", "filtered" and "iv". Prints, per estimator, the median
[min, max] over seeds of the max gravity error and the median of
max |error| / std (about 1 when the standard deviations are honest).
"""

from __future__ import annotations

import argparse

import numpy as np

from search.base import Outcome, Readings
from search.bench import draw_box
from search.bench.cli import noise_options
from search.objective import Objective
from search.registry import make_strategy
from search.response.estimator import METHODS, fit


class Recorded(Objective):
    """The objective, keeping the readings it hands over (`response-fit` itself keeps only its sums)."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self.recordings: list[Readings] = []

    def evaluate_batch(self, factors: np.ndarray, *, record: bool = False) -> Outcome:
        out = super().evaluate_batch(factors, record=record)
        self.recordings += list(out.records or [])
        return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("env")
    parser.add_argument("--noise", type=float, default=1e-4)
    parser.add_argument("--budget", type=int, default=10)
    parser.add_argument("--seeds", type=int, default=5)
    args = parser.parse_args(argv)
    errors: dict[str, list[float]] = {m: [] for m in METHODS}
    ratios: dict[str, list[float]] = {m: [] for m in METHODS}
    for seed in range(args.seeds):
        objective = Recorded(args.env, env_kwargs=noise_options(args.noise, {}), seed=seed, nthread=1)
        space = objective.space
        n = objective.n_links
        low, high = draw_box(seed, space.dim)
        strategy = make_strategy("response-fit", space=space, low=low, high=high, budget=args.budget, seed=seed)
        strategy.optimize(objective)  # type: ignore[attr-defined]
        for method in METHODS:
            est = fit(objective.recordings, objective.kinematics, method=method)
            err = np.abs(est.factors[:n] - 1.0)
            errors[method].append(float(err.max()))
            ratios[method].append(float(np.max(err / est.std[:n])))
    for method in METHODS:
        e = errors[method]
        print(
            f"{args.env} --noise {args.noise:g}, {args.budget} experiments, {method:8s}: max gravity error "
            f"{np.median(e):.2e} [{min(e):.1e}, {max(e):.1e}], max |error|/std {np.median(ratios[method]):.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

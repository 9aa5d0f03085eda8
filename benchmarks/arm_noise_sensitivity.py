"""How far each noise moves `response-fit`'s arm estimate, along and off the arm's gravity-blind directions.

    python benchmarks/arm_noise_sensitivity.py [--envs OscId-ur5e OscId-iiwa14] [--seeds 1] [--budget 30]

For each arm and seed, `response-fit` runs as `python -m search.bench` runs
it (the seed's box), under torque noise alone (1e-9, 1e-7 and 1e-5 N m) and
under `--noise L` (angle L rad, rate 10 L rad/s, torque 100 L N m) at L =
1e-8, 1e-6 and 1e-4, one run after another, each printed as it ends: the
max |f - 1| over the identifiable bodies, that error's length along the
arm's gravity-blind span (`osc_env.arm.model.ArmModel.gravity_blind`: the
factor directions no gravity torque sees at any angle), the max |f - 1| of
what is left off that span, and the max error per N m of torque noise.
An estimate limited by the noise moves in proportion to it (the ratio
stays); one held at the box's edge no longer does.
"""

from __future__ import annotations

import argparse

import numpy as np
from arm_noise_coverage import fit, split_error

from search.bench.plan import noise_options
from search.bench.store import BenchError
from search.objective import Objective

ENVS = ("OscId-ur5e", "OscId-iiwa14")
#: (label, env options): each noise alone, then the bench's three together.
LEVELS = [(f"torque {t:g} N m", {"torque_noise": t}) for t in (1e-9, 1e-7, 1e-5)] + [
    (f"--noise {level:g}", noise_options(level, {})) for level in (1e-8, 1e-6, 1e-4)
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--envs", nargs="+", default=list(ENVS))
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--budget", type=int, default=30)
    args = ap.parse_args()
    if args.seeds < 1 or args.budget < 1:
        ap.error(f"--seeds and --budget must be at least 1, got {args.seeds} and {args.budget}")
    for env in args.envs:  # refused before any run: an id that is not an arm has no gravity-blind span
        try:
            if Objective(env).space.chain is not None:
                ap.error(f"--envs takes arms; {env!r} is a planar chain")
        except ValueError as exc:
            ap.error(str(exc))
    print("| env | seed | noise | max error | along the blind span | max error off it | error per N m | falls |")
    print("|---|---|---|---|---|---|---|---|")
    for env in args.envs:
        for seed in range(args.seeds):
            for label, options in LEVELS:
                try:
                    objective, result = fit(env, options, seed, args.budget)
                except (ValueError, BenchError) as exc:
                    ap.error(str(exc))
                seen = np.array(objective.space.gravity, dtype=bool)
                worst = float(np.max(np.abs(result.best_factors[seen] - 1.0)))
                along, off = split_error(objective, result)
                print(
                    f"| {env} | {seed} | {label} | {worst:.3g} | {along:.3g} | {off:.3g} "
                    f"| {worst / options['torque_noise']:.3g} | {result.falls} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()

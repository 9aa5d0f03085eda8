"""`response-fit` on a shipped arm with joint friction and damping, noiseless: each experiment's push and estimate.

    python benchmarks/arm_friction.py [--env OscId-ur5e] [--budget 12] [--frictionloss 0.5] [--damping 0.5]
                                      [--steps 2000] [--seed 0]

Prints per experiment the push response-fit chose, whether the arm fell and
the estimate, then the compensation error of the answer
(`osc_env.core.scoring.max_compensation_error`, scored with the truth) and
the falls. The box is [0.7, 1.5] for every factor.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from osc_env.core.scoring import max_compensation_error
from search.objective import Objective
from search.registry import make_strategy


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="OscId-ur5e")
    p.add_argument("--budget", type=int, default=12)
    p.add_argument("--frictionloss", type=float, default=0.5)
    p.add_argument("--damping", type=float, default=0.5)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    kw = {"frictionloss": args.frictionloss, "damping": args.damping, "steps": args.steps}
    start = time.perf_counter()
    obj = Objective(args.env, env_kwargs=kw, seed=args.seed)
    n = obj.space.dim
    s = make_strategy(
        "response-fit", space=obj.space, low=np.full(n, 0.7), high=np.full(n, 1.5), budget=args.budget, seed=args.seed
    )

    def show(st) -> None:  # noqa: ANN001
        est = st.estimates[-1] if st.estimates else None
        push = st.push()
        print(
            f"{len(st.history):3d}  push {np.round(push, 3).tolist() if push is not None else 'default'}  "
            f"fell {st.history[-1].fell}  estimate {None if est is None else np.round(est.factors, 5).tolist()}",
            flush=True,
        )

    res = s.optimize(obj, callback=show)
    f = np.where(np.isnan(res.best_factors), 1.0, res.best_factors)
    err = max_compensation_error(f, obj.experiment.workspace_torques)
    print(f"{args.env} {kw}: compensation error {err:.3g}, falls {res.falls}, {time.perf_counter() - start:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

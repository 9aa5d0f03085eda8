"""How joint friction moves the 1-DOF fall boundary, measured and predicted.

The fall boundary f* is the smallest gravity factor at which the arm does not
fall within the horizon. Without friction it sits at 1.0 (docs/method.md section
5), up to the finite horizon. Measured here by a refining grid on the batched
engine (each level 64 factors, 4 levels: resolution about 1e-7 of the
bracket), next to the linear theory:

* Coulomb friction F (MuJoCo `frictionloss`): below 1.0 the arm is a negative
  spring, J thetadd = k theta - F sign(thetad) with k = g phi (1 - f). The push
  v0 stops at theta_s where J v0^2 / 2 = F theta_s - k theta_s^2 / 2, and static
  friction holds it there if k theta_s <= F. Both hold iff k <= F^2 / (J v0^2),
  so the boundary moves to f* = 1 - F^2 / (g phi J v0^2).
* Viscous damping b: the cliff of the linearisation stays at 1.0, but the
  divergence slows to lambda = (sqrt(b^2 + 4 J k) - b) / (2 J); the arm still
  falls, only later, and the finite horizon hides the slowest falls. The
  prediction solves theta(T) = window for the linear motion from the push.

Prints a markdown table. Run: `python benchmarks/friction_boundary.py`.
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from osc_env.chain.experiment import DEFAULT_PUSH, Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams


def measured_boundary(exp: Experiment, lo: float, hi: float, *, points: int = 64, levels: int = 4) -> float:
    """Smallest standing factor, bracketed by refining grids in [lo, hi]."""
    for _ in range(levels):
        grid = np.linspace(lo, hi, points)
        fell = np.array([r.fell for r in exp.run_batch(grid[:, None])])
        if fell.all() or not fell.any():
            raise RuntimeError(f"no boundary inside [{lo}, {hi}] (all fell: {bool(fell.all())})")
        first_standing = int(np.argmax(~fell))
        # Falls are monotone in f near the boundary; bracket the first change.
        lo, hi = grid[max(first_standing - 1, 0)], grid[first_standing]
    return float(hi)


def coulomb_prediction(exp: Experiment, friction: float, v0: float) -> float:
    lumped = exp.lumped
    return 1.0 - friction**2 / (lumped.g * lumped.phi[0] * lumped.diag[0] * v0**2)


def viscous_prediction(exp: Experiment, damping: float, v0: float) -> float:
    """Solve theta(T) = window for J thetadd + b thetad - k theta = 0, theta(0) = 0, thetad(0) = v0."""
    lumped, cfg = exp.lumped, exp.config
    j, horizon, window = lumped.diag[0], cfg.steps * cfg.timestep, cfg.fall_window

    def reach(one_minus_f: float) -> float:
        k = lumped.g * lumped.phi[0] * one_minus_f
        disc = math.sqrt(damping**2 + 4 * j * k)
        l1, l2 = (-damping + disc) / (2 * j), (-damping - disc) / (2 * j)
        return v0 / (l1 - l2) * (math.exp(l1 * horizon) - math.exp(l2 * horizon))

    lo, hi = 1e-12, 1.0  # in 1 - f
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if reach(mid) < window else (lo, mid)
    return 1.0 - hi


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frictionloss", type=float, nargs="*", default=[0.0, 1e-4, 3e-4, 1e-3, 2e-3])
    parser.add_argument("--damping", type=float, nargs="*", default=[0.001, 0.01, 0.05])
    args = parser.parse_args()
    v0 = DEFAULT_PUSH
    print("| friction | level | measured f* | linear theory f* | 1 - f* measured | 1 - f* theory |")
    print("|---|---|---|---|---|---|")
    for f_loss in args.frictionloss:
        exp = Experiment(ChainParams.make(1), ExperimentConfig(frictionloss=f_loss))
        theory = coulomb_prediction(exp, f_loss, v0) if f_loss > 0 else viscous_prediction(exp, 0.0, v0)
        kind = "Coulomb (N m)" if f_loss > 0 else "none"
        got = measured_boundary(exp, max(theory - 0.05, 0.5), 1.001)
        print(f"| {kind} | {f_loss:g} | {got:.6f} | {theory:.6f} | {1 - got:.2e} | {1 - theory:.2e} |")
    for b in args.damping:
        exp = Experiment(ChainParams.make(1), ExperimentConfig(damping=b))
        theory = viscous_prediction(exp, b, v0)
        got = measured_boundary(exp, max(theory - 0.05, 0.5), 1.001)
        print(f"| viscous (N m s/rad) | {b:g} | {got:.6f} | {theory:.6f} | {1 - got:.2e} | {1 - theory:.2e} |")


if __name__ == "__main__":
    main()

"""The Cramér-Rao bound of an arm's experiments: what no unbiased estimator of the factors can beat (docs/method.md
section 13, the noise floor).

For an arm experiment (`osc_env.arm.experiment.ArmExperiment`) and its
designs (factors, steps, push, noise seed, fall step: as a run of
`response-fit` chose them), the Fisher information of the unknowns the
searcher does not know, from the closed loop linearised along each design's
own simulated trajectory, and from it the bound on each factor and on the
gravity-compensation error (`osc_env.core.scoring.max_compensation_error`).

The unknowns (`unknown_names`): the factors theta (n), the nominal psi (ten
inertial parameters per body, Pinocchio's order, as `search.response.arm_rows`),
the joints' armature (n) and, where the plant has them (or `friction=True`),
their viscous and Coulomb friction (n each). The plant's body b is
pi_b = theta_b psi_b; the truth is theta = 1, psi = the plant's own parameters.

The step the linearisation follows is MuJoCo's semi-implicit Euler step of
the experiment, written as the force balance of `arm_rows` with noise

    r = Y(q, v, (v' - v) / h) pi + a (v' - v) / h + d v' + c sign(v')
        - sum_b f_b Y_b(q~, v~, 0) psi_b - w = 0,    q' = q + h v'

(q~, v~ the readings, w the torque noise), linearised in the state x = (q, v),
the readings and the unknowns at every step of the simulated trajectory, so
that x_{k+1} = A_k x_k + G_k y_k + P_k phi + B_k w_k with readings
y_k = x_k + e_k. The readings are known inputs of the loop, so the Kalman
filter of that model (reading noise R, torque noise Q = sigma_tau^2 I, the
initial state known) turns the sensitivities of its one-step predictions,
m_{k+1} = A_k (I - K_k) m_k + P_k, into the information
sum_k m_k^T S_k^{-1} m_k (S_k the innovation covariance): the information
of the means, the covariance's own dependence on the unknowns left out.
The loop and the filter live in `search.response.crlb_loop`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from osc_env.core.checks import check_int, show
from search.response.crlb_loop import (
    Design,
    Linearised,
    Pins,
    fold,
    has_friction,
    information_root,
    linearise,
    noise_covariances,
    simulate,
    square,
)
from search.response.threads import one_blas_thread

__all__ = [
    "Bound",
    "Design",
    "Linearised",
    "Pins",
    "bound",
    "check_design",
    "check_plant",
    "factor_information",
    "factor_root",
    "fold",
    "has_friction",
    "information_root",
    "linearise",
    "noise_covariances",
    "simulate",
    "summarise",
    "unknown_names",
]

#: A factor direction whose square-root information, the nuisances profiled out, is below this share of the best-seen
#: factor's is one the data never sees (its bound is infinite).
SEEN_TOL = 1e-8
#: Nuisance directions below this fraction of the largest (columns scaled to unit norm) are gauge directions.
GAUGE_TOL = 1e-11
#: Gaussian draws of the factor error behind the expected compensation bound (seeded).
DRAWS = 4000


@dataclass(frozen=True)
class Bound:
    """The bound of a set of designs.

    Attributes:
        names: the unknowns (`unknown_names`).
        root: (p, p) the square-root information: information = root^T root.
        factor_information: (n, n) the factors' information with every other unknown profiled out.
        covariance: (n, n) its pseudo-inverse on the span the data sees (`seen`): the factors' bound.
        seen: (k, n) an orthonormal basis of the factor directions the data sees.
        factor_std: (n,) each factor's 1-sigma bound, inf for a factor with a component the data never sees.
        compensation: the expected compensation error of an efficient estimator (docs/method.md section 13);
            inf when a gravity torque reads a factor direction the data never sees.
        compensation_sigma: the largest 1-sigma error of one (sample, joint)'s gravity torque, relative to the
            largest gravity torque.
        steps: the transitions the information comes from.
    """

    names: tuple[str, ...]
    root: np.ndarray
    factor_information: np.ndarray
    covariance: np.ndarray
    seen: np.ndarray
    factor_std: np.ndarray
    compensation: float
    compensation_sigma: float
    steps: int

    def std_along(self, direction: np.ndarray) -> float:
        """The 1-sigma bound of the factors' error along `direction` (n,): sqrt(d^T C d), inf when it has a component
        (beyond 1e-6 of its length) the data never sees."""
        d = np.asarray(direction, dtype=float)
        if d.shape != (self.covariance.shape[0],):
            raise ValueError(f"direction must have shape ({self.covariance.shape[0]},), got {d.shape}")
        off = d - self.seen.T @ (self.seen @ d)
        if float(np.linalg.norm(off)) > 1e-6 * float(np.linalg.norm(d)):
            return math.inf
        return float(np.sqrt(max(float(d @ self.covariance @ d), 0.0)))


def unknown_names(exp: Any, friction: bool | None = None) -> tuple[str, ...]:
    """The unknowns of `exp`, in the information's order: theta per body, psi (ten per body), armature per joint,
    with friction (None: `has_friction`) viscous and Coulomb friction per joint."""
    names = list(exp.arm.factor_names)
    out = [f"theta[{b}]" for b in names]
    out += [f"psi[{b}][{i}]" for b in names for i in range(10)]
    out += [f"armature[{j}]" for j in range(exp.n)]
    if has_friction(exp) if friction is None else friction:
        out += [f"viscous[{j}]" for j in range(exp.n)] + [f"coulomb[{j}]" for j in range(exp.n)]
    return tuple(out)


def check_plant(exp: Any) -> None:
    """A ValueError, one line, for an experiment the linearisation does not reproduce: not an arm, a control delay,
    a torque limit, substeps, an integrator other than MuJoCo's Euler, or no reading noise (angle and rate)."""
    if not hasattr(exp, "arm") or not hasattr(exp, "joints"):
        raise TypeError(f"the Cramér-Rao bound needs an arm experiment (ArmExperiment), got {type(exp).__name__}")
    cfg = exp.config
    if cfg.delay or cfg.torque_limit is not None or cfg.substeps != 1 or cfg.integrator != "euler":
        raise ValueError(
            f"the bound's linearisation is the Euler step with the current readings' compensation; got "
            f"delay={cfg.delay!r}, torque_limit={cfg.torque_limit!r}, substeps={cfg.substeps!r}, "
            f"integrator={cfg.integrator!r} (use delay=0, no torque limit, substeps=1, integrator='euler')"
        )
    if not (cfg.angle_noise > 0 and cfg.rate_noise > 0):
        raise ValueError(
            f"the bound needs reading noise on angles and rates, got angle_noise={cfg.angle_noise!r}, "
            f"rate_noise={cfg.rate_noise!r} (noiseless readings have no finite bound: give both > 0)"
        )


def check_design(exp: Any, design: object) -> Design:
    """`design` as a `Design` of `exp` (factors (n,) finite and positive, steps in [1, plant steps], the plant's
    push check, a seed, a fall step within the steps), or a one-line TypeError / ValueError naming the bad value."""
    if not isinstance(design, Design):
        raise TypeError(f"a design must be a Design, got {type(design).__name__}")
    n = exp.n
    f = np.asarray(design.factors, dtype=float) if _numeric(design.factors) else None
    if f is None or f.shape != (n,) or not np.all(np.isfinite(f)) or not np.all(f > 0):
        raise ValueError(f"design factors must be {n} finite positive numbers, got {show(design.factors)}")
    steps = check_int("steps", design.steps, low=1, high=int(exp.config.steps))
    push = exp.check_push(design.push)
    seed = design.seed
    if seed is not None:
        seed = check_int("seed", seed, low=0)
    elif exp.config.noisy:
        raise ValueError("the plant is noisy: a design needs its noise seed (seed=None given)")
    fall = design.fall_step
    if fall is not None:
        fall = check_int("fall_step", fall, low=1, high=steps)
    return Design(f, steps, push, seed, fall)


def _numeric(value: object) -> bool:
    try:
        np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return False
    return True


def factor_information(root: np.ndarray, n: int) -> np.ndarray:
    """The factors' information (n, n) from the square-root information `root` (p, p) whose first n columns are
    the factors: `factor_root`^T `factor_root`."""
    r = factor_root(root, n)
    return np.asarray(r.T @ r)


def factor_root(root: np.ndarray, n: int) -> np.ndarray:
    """The factors' square-root information (p, n): the factor columns of `root` (p, p) with every other unknown
    profiled out (projected off the nuisances' span, the nuisance columns scaled to unit norm and their gauge
    directions, below `GAUGE_TOL`, dropped)."""
    theta, nuis = root[:, :n], root[:, n:]
    norms = np.linalg.norm(nuis, axis=0)
    live = norms > 0
    scaled = nuis[:, live] / norms[live]
    if scaled.shape[1]:
        u, sv, _ = np.linalg.svd(scaled, full_matrices=False)
        u = u[:, sv > GAUGE_TOL * sv[0]] if sv[0] > 0 else u[:, :0]
        theta = theta - u @ (u.T @ theta)
    return np.asarray(theta)


def bound(
    exp: Any,
    designs: Sequence[Design],
    *,
    friction: bool | None = None,
    torques: np.ndarray | None = None,
    draws: int = DRAWS,
    seed: int = 0,
) -> Bound:
    """The Cramér-Rao bound of `designs` on `exp`: each factor's, and the compensation error's.

    Args:
        exp: the `ArmExperiment` (`check_plant`).
        designs: the experiments (`Design`, `check_design`), at least one.
        friction: the joints' friction among the unknowns (None: `has_friction`).
        torques: (n, m) the bodies' gravity torques the compensation error is judged on (default
            `exp.workspace_torques`).
        draws: Gaussian draws behind the expected compensation error (seeded by `seed`).

    Returns:
        The `Bound`.

    Raises:
        TypeError / ValueError: one line, for a plant `check_plant` refuses, a bad design, no designs, bad `draws`.
    """
    check_plant(exp)
    if isinstance(designs, Design) or not isinstance(designs, Sequence) or isinstance(designs, str):
        raise TypeError(f"designs must be a sequence of Design, got {type(designs).__name__}")
    if not designs:
        raise ValueError("the bound needs at least one design, got none")
    draws = check_int("draws", draws, low=1, high=10**6)
    checked = [check_design(exp, d) for d in designs]
    names = unknown_names(exp, friction)
    fric = len(names) > 12 * exp.n
    pins = Pins(exp)
    r, qw = noise_covariances(exp)
    root = np.zeros((0, len(names)))
    total = 0
    with one_blas_thread():  # many small factorisations: BLAS threads only compete for the cores
        for d in checked:
            lin = linearise(exp, d, fric, pins)
            total += len(lin.A)
            root = fold(root, [information_root(lin, r, qw)])
    return summarise(exp, square(root, len(names)), names, total, torques=torques, draws=draws, seed=seed)


def summarise(
    exp: Any,
    root: np.ndarray,
    names: tuple[str, ...],
    steps: int,
    *,
    torques: np.ndarray | None = None,
    draws: int = DRAWS,
    seed: int = 0,
) -> Bound:
    """The `Bound` of a square-root information `root` (p, p) of unknowns `names` (`bound`'s last step)."""
    n = exp.n
    froot = factor_root(root, n)
    info = froot.T @ froot
    top = float(np.max(np.linalg.norm(froot, axis=0)))
    _, sv, vt = np.linalg.svd(froot)  # in square-root form, nothing squared; froot is (p, n), p > n
    # seen: the directions that keep SEEN_TOL of the best-seen factor's square-root information
    keep = sv > SEEN_TOL * top if top > 0 else np.zeros(n, dtype=bool)
    w = sv**2
    vec = vt.T
    seen, unseen = vec[:, keep], vec[:, ~keep]
    cov = (seen / w[keep]) @ seen.T
    blind_part = np.linalg.norm(unseen, axis=1) if unseen.shape[1] else np.zeros(n)
    std = np.where(blind_part > 1e-6, math.inf, np.sqrt(np.maximum(np.diag(cov), 0.0)))
    t = np.asarray(exp.workspace_torques if torques is None else torques, dtype=float)
    if t.ndim != 2 or t.shape[0] != n:
        raise ValueError(f"torques must have shape ({n}, m), got {t.shape}")
    ref = float(np.max(np.abs(np.ones(n) @ t)))
    if not ref > 0:
        raise ValueError("the arm's gravity torques are all zero at every sample: no compensation error is defined")
    sees_unseen = unseen.shape[1] and float(np.max(np.abs(unseen.T @ t))) > 1e-9 * ref
    if sees_unseen:
        comp = sigma = math.inf
    else:
        proj = seen.T @ t  # (k, m): the torques' coordinates on the seen span
        sigma = float(np.sqrt(np.max(np.sum((proj / np.sqrt(w[keep])[:, None]) ** 2, axis=0)))) / ref
        z = np.random.default_rng(seed).standard_normal((draws, seen.shape[1])) / np.sqrt(w[keep])
        comp = float(np.mean(np.max(np.abs(z @ proj), axis=1))) / ref
    return Bound(names, root, info, cov, seen.T, std, comp, sigma, steps)

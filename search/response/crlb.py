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
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numba import njit

from osc_env.arm.kernels import estimate_bias
from osc_env.core.checks import check_int, show
from search.response.arm_rows import kinematics_of, require_pinocchio, true_parameters
from search.response.threads import one_blas_thread

#: A factor direction keeps less than this share of its information once the nuisances are profiled out: the data
#: never sees it (its bound is infinite).
SEEN_TOL = 1e-8
#: Nuisance directions below this fraction of the largest (columns scaled to unit norm) are gauge directions.
GAUGE_TOL = 1e-11
#: Steps whose whitened rows are folded into the square-root information at once.
BLOCK = 250
#: Gaussian draws of the factor error behind the expected compensation bound (seeded).
DRAWS = 4000


@dataclass(frozen=True)
class Design:
    """One experiment as a run chose and ran it.

    Attributes:
        factors: (n,) the compensation's factors.
        steps: its length in steps (at most the plant's).
        push: (n,) its initial joint velocities (rad/s).
        seed: its noise seed (`ArmExperiment.run_batch`'s seeds; required when the plant is noisy).
        fall_step: the step at which it fell, or None if it stood.
    """

    factors: np.ndarray
    steps: int
    push: np.ndarray
    seed: int | None = None
    fall_step: int | None = None


@dataclass(frozen=True)
class Linearised:
    """One design's loop linearised along its simulated trajectory (T transitions, state x = (q, v), 2n).

    x_{k+1} = A[k] x_k + G[k] y_k + P[k] phi + B[k] w_k, y_k = x_k + e_k.

    Attributes:
        A: (T, 2n, 2n) the plant's open-loop step.
        G: (T, 2n, 2n) the step's response to the readings (through the compensation).
        P: (T, 2n, p) its response to the unknowns (`unknown_names` order).
        B: (T, 2n, n) its response to the torque noise.
        q, v: (T + 1, n) the true trajectory linearised about.
    """

    A: np.ndarray
    G: np.ndarray
    P: np.ndarray
    B: np.ndarray
    q: np.ndarray
    v: np.ndarray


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


def has_friction(exp: Any) -> bool:
    """Whether the plant's joints have damping or friction loss (then both are unknowns by default)."""
    j = exp.joints()
    return bool(np.any(j["damping"] > 0) or np.any(j["frictionloss"] > 0))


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


class _Pin:
    """Pinocchio models of the arm: the plant (its true inertias) and a compensation model (rescaled per design)."""

    def __init__(self, exp: Any) -> None:
        self.pin = pin = require_pinocchio()
        ids = np.asarray(exp.arm.body_ids, dtype=int)
        kin = kinematics_of(exp.model, ids, exp.arm.pose.qpos)
        self.n = n = kin.n
        self.pi = true_parameters(exp.model, ids)
        self.plant = kin.pinocchio_model()
        for k in range(n):
            self.plant.inertias[k + 1] = pin.Inertia.FromDynamicParameters(self.pi[10 * k : 10 * k + 10])
        self.plant_data = self.plant.createData()
        self.comp = kin.pinocchio_model()
        self.comp_data = self.comp.createData()
        self._lower = np.tril(np.ones((n, n), dtype=bool), -1)

    def scale(self, factors: np.ndarray) -> None:
        """The compensation model's body b = factors[b] times the plant's."""
        for k in range(self.n):
            p = self.pi[10 * k : 10 * k + 10] * float(factors[k])
            self.comp.inertias[k + 1] = self.pin.Inertia.FromDynamicParameters(p)

    def derivatives(self, model: Any, data: Any, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> tuple[Any, ...]:
        """(d tau / dq, d tau / dv, M) of RNEA (M symmetrised: Pinocchio fills its upper triangle)."""
        dq, dv, m = self.pin.computeRNEADerivatives(model, data, q, v, a)
        m = np.array(m)
        m[self._lower] = m.T[self._lower]
        return np.array(dq), np.array(dv), m

    def regressor(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        return np.array(self.pin.computeJointTorqueRegressor(self.plant, self.plant_data, q, v, a))


def simulate(
    exp: Any, design: Design, plant: mujoco.MjModel | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The design's true trajectory and readings, as `exp` runs it (the same noise streams and compensation).

    Args:
        exp: the `ArmExperiment`.
        design: a checked `Design`; a fallen one is kept up to the step before its fall.
        plant: the model stepped (default `exp.model`); the compensation is always `exp.model`'s bodies
            scaled by the factors (a test perturbs the plant behind it).

    Returns:
        q, v: (T + 1, n) the true angles (absolute) and rates; yq, yv: (T + 1, n) their readings.
    """
    cfg, n = exp.config, exp.n
    m = exp.model
    plant = m if plant is None else plant
    last = design.steps if design.fall_step is None else design.fall_step - 1
    d, r = mujoco.MjData(plant), mujoco.MjData(m)
    d.qpos[:n] = exp.arm.pose.qpos
    d.qvel[:n] = design.push
    ids = np.asarray(exp.arm.body_ids, dtype=np.int64)
    if cfg.sensor_noisy:
        z = np.random.default_rng(design.seed).standard_normal((last + 1, 2, n))
    else:
        z = np.zeros((last + 1, 2, n))
    if cfg.torque_noise > 0:
        assert design.seed is not None  # `check_design`: a noisy plant's design has its seed
        wt = cfg.torque_noise * np.random.default_rng([design.seed, 1]).standard_normal((max(last, 1), n))
    else:
        wt = np.zeros((max(last, 1), n))
    q, v = np.zeros((last + 1, n)), np.zeros((last + 1, n))
    yq, yv = np.zeros((last + 1, n)), np.zeros((last + 1, n))
    for k in range(last + 1):
        q[k], v[k] = d.qpos[:n], d.qvel[:n]
        yq[k] = q[k] + cfg.angle_noise * z[k, 0]
        yv[k] = v[k] + cfg.rate_noise * z[k, 1]
        if k == last:
            break
        r.qpos[:n], r.qvel[:n] = yq[k], yv[k]
        mujoco.mj_fwdPosition(m, r)  # the kinematics and bias `estimate_bias` reads
        mujoco.mj_fwdVelocity(m, r)
        d.qfrc_applied[:n] = estimate_bias(m, r, ids, design.factors) + wt[k]
        mujoco.mj_step(plant, d)
    return q, v, yq, yv


def linearise(exp: Any, design: Design, friction: bool | None = None) -> Linearised:
    """The design's loop linearised along its simulated trajectory (`simulate`), in `unknown_names` order.

    Args:
        exp: the `ArmExperiment` (`check_plant` conditions, noise aside).
        design: a checked `Design`.
        friction: the joints' friction among the unknowns (None: `has_friction`).
    """
    return _linearise(exp, _Pin(exp), design, friction)


def _linearise(exp: Any, pins: _Pin, design: Design, friction: bool | None) -> Linearised:
    n, h = exp.n, float(exp.config.timestep)
    fric = has_friction(exp) if friction is None else bool(friction)
    p = 12 * n + (2 * n if fric else 0)
    joints = exp.joints()
    q, v, yq, yv = simulate(exp, design)
    steps = len(q) - 1
    pins.scale(design.factors)
    acc = (v[1:] - v[:-1]) / h
    zero = np.zeros(n)
    dq, dv, mass = np.zeros((steps, n, n)), np.zeros((steps, n, n)), np.zeros((steps, n, n))
    cq, cv = np.zeros((steps, n, n)), np.zeros((steps, n, n))
    yp, yc = np.zeros((steps, n, 10 * n)), np.zeros((steps, n, 10 * n))
    for k in range(steps):  # Pinocchio, one step at a time; the rest at once
        dq[k], dv[k], mass[k] = pins.derivatives(pins.plant, pins.plant_data, q[k], v[k], acc[k])
        cq[k], cv[k], _ = pins.derivatives(pins.comp, pins.comp_data, yq[k], yv[k], zero)
        yp[k] = pins.regressor(q[k], v[k], acc[k])
        yc[k] = pins.regressor(yq[k], yv[k], zero)
    idx = np.arange(n)
    mass[:, idx, idx] += joints["armature"]
    c = 4 * n
    dr = np.zeros((steps, n, c + p + n))  # d r / d [x, y, phi], then d r / d w = -I
    dr[:, :, :n] = dq
    dr[:, :, n : 2 * n] = dv - mass / h
    dr[:, :, 2 * n : 3 * n] = -cq
    dr[:, :, 3 * n : 4 * n] = -cv
    pi, f = pins.pi.reshape(n, 10), design.factors
    yp_b, yc_b = yp.reshape(steps, n, n, 10), yc.reshape(steps, n, n, 10)
    dr[:, :, c : c + n] = np.einsum("tibj,bj->tib", yp_b, pi)
    dr[:, :, c + n : c + 11 * n] = (yp_b - f[None, None, :, None] * yc_b).reshape(steps, n, 10 * n)
    dr[:, idx, c + 11 * n + idx] = acc
    if fric:
        dr[:, idx, c + 12 * n + idx] = v[1:]
        dr[:, idx, c + 13 * n + idx] = np.sign(v[1:])
    dr[:, idx, c + p + idx] = -1.0
    kmat = mass / h
    kmat[:, idx, idx] += joints["damping"]
    dvn = -np.linalg.solve(kmat, dr)  # d v' / d [x, y, phi, w], (T, n, .)
    A = np.zeros((steps, 2 * n, 2 * n))
    A[:, n:], A[:, :n] = dvn[:, :, : 2 * n], h * dvn[:, :, : 2 * n]
    A[:, idx, idx] += 1.0
    G = np.concatenate([h * dvn[:, :, 2 * n : c], dvn[:, :, 2 * n : c]], axis=1)
    P = np.concatenate([h * dvn[:, :, c : c + p], dvn[:, :, c : c + p]], axis=1)
    B = np.concatenate([h * dvn[:, :, c + p :], dvn[:, :, c + p :]], axis=1)
    return Linearised(A, G, P, B, q, v)


def noise_covariances(exp: Any) -> tuple[np.ndarray, np.ndarray]:
    """(R, Q): the readings' covariance (2n, 2n), angle then rate noise, and the torque noise's (n, n)."""
    cfg, n = exp.config, exp.n
    r = np.diag(np.concatenate([np.full(n, cfg.angle_noise**2), np.full(n, cfg.rate_noise**2)]))
    return r, np.eye(n) * cfg.torque_noise**2


def information_root(lin: Linearised, r: np.ndarray, qw: np.ndarray) -> np.ndarray:
    """The square-root Fisher information (p, p) of one linearised design (the Kalman filter of the module's
    docstring, its whitened sensitivities folded into an upper triangle by QR, nothing squared).

    Args:
        lin: the design's `Linearised` loop.
        r: (2n, 2n) the readings' noise covariance; qw: (n, n) the torque noise's (`noise_covariances`).
    """
    p = lin.P.shape[2]
    rows = _whitened_sensitivities(lin.A, lin.P, lin.B, np.asarray(r, dtype=float), np.asarray(qw, dtype=float))
    root = np.zeros((0, p))
    for start in range(0, len(rows), BLOCK):
        root = _fold(root, [rows[start : start + BLOCK].reshape(-1, p)])
    return _square(root, p)


@njit(cache=True)
def _whitened_sensitivities(
    a: np.ndarray, p: np.ndarray, b: np.ndarray, r: np.ndarray, qw: np.ndarray
) -> np.ndarray:  # pragma: no cover (compiled)
    """(T, 2n, p): L_k^-1 m_k for k = 1..T (S_k = L_k L_k^T), the filter of `information_root` (m_0 = 0)."""
    steps, nx, npar = p.shape
    cov = np.zeros((nx, nx))
    m = np.zeros((nx, npar))
    out = np.zeros((steps, nx, npar))
    eye = np.eye(nx)
    for k in range(steps):
        s = cov + r
        gain = np.linalg.solve(s, cov).T  # cov S^-1 (both symmetric)
        post = eye - gain
        m = a[k] @ (post @ m) + p[k]
        cov = a[k] @ (post @ cov) @ a[k].T + b[k] @ qw @ b[k].T
        cov = 0.5 * (cov + cov.T)
        chol = np.linalg.cholesky(cov + r)
        out[k] = np.linalg.solve(chol, m)
    return out


def _fold(root: np.ndarray, rows: Sequence[np.ndarray]) -> np.ndarray:
    stack = np.vstack([root, *rows])
    if stack.shape[0] <= stack.shape[1]:
        return stack
    return np.asarray(np.linalg.qr(stack, mode="r"))


def _square(root: np.ndarray, p: int) -> np.ndarray:
    out = np.zeros((p, p))
    out[: min(p, len(root))] = root[:p]
    return out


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
    pins = _Pin(exp)
    r, qw = noise_covariances(exp)
    root = np.zeros((0, len(names)))
    total = 0
    with one_blas_thread():  # many small factorisations: BLAS threads only compete for the cores
        for d in checked:
            lin = _linearise(exp, pins, d, fric)
            total += len(lin.A)
            root = _fold(root, [information_root(lin, r, qw)])
    return summarise(exp, _square(root, len(names)), names, total, torques=torques, draws=draws, seed=seed)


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

"""The loop of an arm experiment linearised along its simulated trajectory, and its Fisher information by Kalman
filter: the machinery of `search.response.crlb` (docs/method.md section 13, the noise floor).

The step is MuJoCo's semi-implicit Euler step of the experiment, written as the force balance of
`search.response.arm_rows` with the noise in it (`search.response.crlb`'s docstring), linearised in the state
x = (q, v), the readings and the unknowns: x_{k+1} = A_k x_k + G_k y_k + P_k phi + B_k w_k, y_k = x_k + e_k.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numba import njit

from osc_env.arm.kernels import estimate_bias
from search.response.arm_rows import kinematics_of, require_pinocchio, true_parameters

#: Steps whose whitened rows are folded into the square-root information at once.
BLOCK = 250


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


def has_friction(exp: Any) -> bool:
    """Whether the plant's joints have damping or friction loss (then both are unknowns by default)."""
    j = exp.joints()
    return bool(np.any(j["damping"] > 0) or np.any(j["frictionloss"] > 0))


class Pins:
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


def linearise(exp: Any, design: Design, friction: bool | None = None, pins: Pins | None = None) -> Linearised:
    """The design's loop linearised along its simulated trajectory (`simulate`), its unknowns in
    `search.response.crlb.unknown_names` order.

    Args:
        exp: the `ArmExperiment` (`search.response.crlb.check_plant` conditions, noise aside).
        design: a checked `Design` (`search.response.crlb.check_design`).
        friction: the joints' friction among the unknowns (None: `has_friction`).
        pins: the arm's `Pins` (built here if not given; one per arm serves every design).
    """
    pins = Pins(exp) if pins is None else pins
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
        root = fold(root, [rows[start : start + BLOCK].reshape(-1, p)])
    return square(root, p)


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


def fold(root: np.ndarray, rows: Sequence[np.ndarray]) -> np.ndarray:
    stack = np.vstack([root, *rows])
    if stack.shape[0] <= stack.shape[1]:
        return stack
    return np.asarray(np.linalg.qr(stack, mode="r"))


def square(root: np.ndarray, p: int) -> np.ndarray:
    out = np.zeros((p, p))
    out[: min(p, len(root))] = root[:p]
    return out

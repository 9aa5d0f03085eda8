"""The per-body bias of an arm with scaled bodies: MuJoCo's own kinematics, compiled (docs/method.md section 10)."""

from __future__ import annotations

import mujoco
import numpy as np
from numba import njit


@njit(cache=True)
def _mul_inert(i: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover (compiled)
    """MuJoCo's `mju_mulInertVec`: the 10-vector inertia i times the motion 6-vector v."""
    out[0] = i[0] * v[0] + i[3] * v[1] + i[4] * v[2] - i[8] * v[4] + i[7] * v[5]
    out[1] = i[3] * v[0] + i[1] * v[1] + i[5] * v[2] + i[8] * v[3] - i[6] * v[5]
    out[2] = i[4] * v[0] + i[5] * v[1] + i[2] * v[2] - i[7] * v[3] + i[6] * v[4]
    out[3] = i[8] * v[1] - i[7] * v[2] + i[9] * v[3]
    out[4] = i[6] * v[2] - i[8] * v[0] + i[9] * v[4]
    out[5] = i[7] * v[0] - i[6] * v[1] + i[9] * v[5]


@njit(cache=True)
def compensate(
    cinert: np.ndarray,
    cvel: np.ndarray,
    cdof: np.ndarray,
    cdof_dot: np.ndarray,
    qvel: np.ndarray,
    bias: np.ndarray,
    weights: np.ndarray,
    body_ids: np.ndarray,
    gravity: np.ndarray,
    sims: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover (compiled)
    """out[s] = bias[s] + sum_b weights[s, b] bias_b(s) for the simulations `sims`: the estimate model's bias.

    bias_b is body b's own term of `mj_rne` (zero joint acceleration), from
    MuJoCo's c-frame kinematics of the state: with the bias acceleration
    cacc_k = -gravity + sum_{j <= k} cdof_dot_j qvel_j, the body's wrench is
    w_k = I_k cacc_k + cvel_k x* (I_k cvel_k), and joint i feels
    cdof_i . sum_{k >= i} w_k. With bias = MuJoCo's `qfrc_bias` (the true
    model) and weights = f - 1 the result is the bias of the model with every
    body scaled by f, and exactly `qfrc_bias` at f = 1.

    Args:
        cinert: (N, nbody, 10) MuJoCo `cinert`.
        cvel: (N, nbody, 6) `cvel`.
        cdof: (N, n, 6) `cdof`.
        cdof_dot: (N, n, 6) `cdof_dot`.
        qvel: (N, n) joint velocities.
        bias: (N, n) `qfrc_bias`.
        weights: (N, n) one weight per moving body.
        body_ids: (n,) the moving bodies in chain order (body k carries dof k).
        gravity: (3,) `opt.gravity`.
        sims: (S,) the simulations to compute.
        out: (N, n) written at rows `sims`.
    """
    n = body_ids.shape[0]
    cacc = np.empty(6)
    a = np.empty(6)
    c = np.empty(6)
    w = np.empty((n, 6))
    for s in sims:
        cacc[:3] = 0.0
        cacc[3:] = -gravity
        for k in range(n):
            b = body_ids[k]
            for r in range(6):
                cacc[r] += cdof_dot[s, k, r] * qvel[s, k]
            _mul_inert(cinert[s, b], cacc, a)
            _mul_inert(cinert[s, b], cvel[s, b], c)
            v = cvel[s, b]
            wk = weights[s, k]
            # a + v x* c, the spatial force cross product
            w[k, 0] = wk * (a[0] + v[1] * c[2] - v[2] * c[1] + v[4] * c[5] - v[5] * c[4])
            w[k, 1] = wk * (a[1] + v[2] * c[0] - v[0] * c[2] + v[5] * c[3] - v[3] * c[5])
            w[k, 2] = wk * (a[2] + v[0] * c[1] - v[1] * c[0] + v[3] * c[4] - v[4] * c[3])
            w[k, 3] = wk * (a[3] + v[1] * c[5] - v[2] * c[4])
            w[k, 4] = wk * (a[4] + v[2] * c[3] - v[0] * c[5])
            w[k, 5] = wk * (a[5] + v[0] * c[4] - v[1] * c[3])
        for r in range(6):
            a[r] = 0.0
        for k in range(n - 1, -1, -1):
            t = 0.0
            for r in range(6):
                a[r] += w[k, r]
                t += cdof[s, k, r] * a[r]
            out[s, k] = bias[s, k] + t


def estimate_bias(model: mujoco.MjModel, data: mujoco.MjData, body_ids: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """The bias of the model with the moving bodies scaled by `factors`, at `data`'s state (after mj_forward), (n,).

    One simulation's `compensate`; `data` must hold the kinematics of the
    state (mj_forward or the stages up to velocity).
    """
    n = len(body_ids)
    out = np.zeros((1, n))
    compensate(
        data.cinert[None],
        data.cvel[None],
        data.cdof[None],
        data.cdof_dot[None],
        data.qvel[None, :n],
        data.qfrc_bias[None, :n],
        (np.asarray(factors, dtype=float) - 1.0)[None],
        np.asarray(body_ids, dtype=np.int64),
        np.array(model.opt.gravity),
        np.zeros(1, dtype=np.int64),
        out,
    )
    return out[0]

"""Estimate the optimum factors from recorded readings of closed-loop experiments.

The closed-loop equations (`search.response.regressor`) are linear and
homogeneous in the unknowns; fixing the first diagonal inertia J_1 = 1 makes
them an ordinary linear problem y = X theta + residual. Three estimators of
it, all exact without noise:

- `"naive"`: least squares on the raw per-step equations, accelerations from
  differenced rate readings. Under noise the differenced rate noise (variance
  2 sigma_v^2 / dt^2, about 2e-3 rad^2/s^4 at 1e-3 rad/s and 1/60 s) swamps
  the accelerations (about 1e-2 rad/s^2) and, sitting in regressor columns
  too, biases the fit (errors in variables).
- `"filtered"`: least squares on the equations low-pass filtered in time (a
  Hann FIR kernel, 'valid' part only, so every filtered row is a linear
  combination of exact rows). The differenced rate noise has a spectrum
  rising like omega^2 while the oscillation sits at a few rad/s, so the
  filter removes nearly all of it; what is left still biases the inertia
  columns a little.
- `"iv"` (default): the filtered equations solved with instrumental
  variables: the instruments are the same filtered rows built from the angle
  readings alone (rates and accelerations from differenced angles), whose
  noise is independent of the rate readings' noise that enters X and y, so
  the estimate is consistent; the actuator noise is white and enters only as
  the residual. The kernel's span is chosen per experiment from the angle
  readings' spectrum (`band_limit`).

The uncertainty is the sandwich covariance of the (IV or least-squares)
estimate with a batch-means estimate of the residual correlation (blocks of
several kernel spans, all joints together), carried to each factor by the
delta method: f_g* = phi / psi, f_c* = kappa / kappa'. It models the noise
from the residuals themselves; no noise level is given.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import oaconvolve

from search.base import Readings
from search.response.regressor import closed_loop_rows, n_unknowns, unknown_slices

Recording = Readings  # the old name of the readings of one experiment (`search.base.Readings`)

METHODS = ("naive", "filtered", "iv")


@dataclass(frozen=True)
class Kinematics:
    """What the estimator knows of the robot: no masses, no inertias.

    Attributes:
        lengths: (n,) link lengths (m).
        timestep: seconds per step.
        gravity: m/s^2.
    """

    lengths: np.ndarray
    timestep: float
    gravity: float

    @property
    def n(self) -> int:
        return len(self.lengths)


@dataclass(frozen=True)
class Estimate:
    """The estimated optimum and its uncertainty.

    Attributes:
        factors: (2n - 1,) the estimated optimum [f_g1..f_gn, f_c2..f_cn].
        std: (2n - 1,) one standard deviation per factor (inf where the data
            cannot tell).
        unknowns: (5n - 2,) the homogeneous unknowns scaled to J_1 = 1.
        rows: equations used.
    """

    factors: np.ndarray
    std: np.ndarray
    unknowns: np.ndarray
    rows: int


def hann_kernel(length: int) -> np.ndarray:
    """A Hann low-pass FIR kernel of odd `length` (>= 1) samples, summing to 1."""
    length = max(1, int(length) | 1)
    if length == 1:
        return np.ones(1)
    k = np.hanning(length + 2)[1:-1]
    return k / k.sum()


def band_limit(qpos: np.ndarray, timestep: float, *, fraction: float = 0.995) -> float:
    """The frequency (rad/s) below which `fraction` of the absolute angles' power lies.

    Args:
        qpos: (T + 1, n) angle readings.
        timestep: seconds per step.
        fraction: share of the (mean-removed) power to enclose.
    """
    theta = np.cumsum(qpos, axis=1)
    x = theta - theta.mean(axis=0)
    power = (np.abs(np.fft.rfft(x, axis=0)) ** 2).sum(axis=1)
    if len(power) < 2 or power.sum() <= 0:
        return np.pi / timestep
    cum = np.cumsum(power) / power.sum()
    k = int(np.searchsorted(cum, fraction))
    freq = 2 * np.pi * np.fft.rfftfreq(len(x), d=timestep)
    return float(freq[min(max(k, 1), len(freq) - 1)])


def kernel_length(qpos: np.ndarray, timestep: float, *, span: float = 1.0) -> int:
    """Hann kernel length for one experiment: its first zero at 3x the band limit, times `span`.

    The Hann kernel of L samples has its first spectral zero at 4 pi / (L dt);
    putting it at three times `band_limit` keeps the oscillation in the
    passband and removes the differenced-rate noise above it.
    """
    w = max(band_limit(qpos, timestep), 0.05)
    length = int(round(span * 4 * np.pi / (3 * w * timestep)))
    return int(np.clip(length, 1, max(1, (len(qpos) - 3) // 4))) | 1


def _abs(x: np.ndarray) -> np.ndarray:
    return np.cumsum(x, axis=1)


def experiment_rows(
    rec: Readings, kin: Kinematics, *, method: str, length: int, friction: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Filtered regressor rows of one experiment: X (K, n, p) and the instruments Z (or None).

    Uses steps k = 1 .. T - 1 (the angle-based accelerations need k - 1).
    With `friction`, 2n columns are appended for unknown joint friction of
    the plant, on joint i's row: viscous damping D_i times v_{k+1, i} (MuJoCo's
    Euler integrates damping implicitly) and Coulomb friction F_i times
    sign(v_{k+1, i}) (exact while the joint slides, not while it sticks).
    """
    dt, g = kin.timestep, kin.gravity
    q, v = np.asarray(rec.qpos, float), np.asarray(rec.qvel, float)
    th, om = _abs(q), _abs(v)
    k = slice(1, len(q) - 1)
    alpha = (om[2:] - om[1:-1]) / dt
    x = closed_loop_rows(kin.lengths, g, rec.factors, th[k], om[k], alpha, th[k], om[k])
    kern = hann_kernel(1 if method == "naive" else length)
    z = None
    if method == "iv":
        om_q = (th[1:-1] - th[:-2]) / dt  # true rate v_k = (q_k - q_{k-1}) / dt under semi-implicit Euler
        alpha_q = (th[2:] - 2 * th[1:-1] + th[:-2]) / dt**2
        z = closed_loop_rows(kin.lengths, g, rec.factors, th[k], om_q, alpha_q, th[k], om_q)
    if friction:
        n = kin.n
        eye = np.eye(n)[None, :, :]
        v_next = v[2:]
        x = np.concatenate([x, eye * v_next[:, None, :], eye * np.sign(v_next)[:, None, :]], axis=2)
        if z is not None:
            vq_next = (q[2:] - q[1:-1]) / dt
            z = np.concatenate([z, eye * vq_next[:, None, :], eye * np.sign(vq_next)[:, None, :]], axis=2)
    if len(kern) > 1:
        x = oaconvolve(x, kern[:, None, None], mode="valid", axes=0)
        if z is not None:
            z = oaconvolve(z, kern[:, None, None], mode="valid", axes=0)
    return x, z


def check_recordings(records: Sequence[Readings], kin: Kinematics) -> None:
    n = kin.n
    if len(records) == 0:
        raise ValueError("need at least one recorded experiment, got none")
    for i, r in enumerate(records):
        q, v = np.asarray(r.qpos), np.asarray(r.qvel)
        if q.ndim != 2 or q.shape[1] != n or v.shape != q.shape:
            raise ValueError(f"recording {i}: qpos and qvel must both be (T + 1, {n}), got {q.shape} and {v.shape}")
        if np.asarray(r.factors).shape != (2 * n - 1,):
            raise ValueError(f"recording {i}: factors must have shape ({2 * n - 1},), got {np.shape(r.factors)}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise ValueError(f"recording {i}: readings must be finite")


@dataclass(frozen=True)
class Moments:
    """One experiment's share of the fit: everything `solve` needs, computed once.

    Attributes:
        cross: (p, p) Z^T X over the experiment's filtered equations.
        blocks: (B, p, p) Z^T X over consecutive time blocks (several kernel
            spans, all joints), for the batch-means covariance: the block's
            score at the unknowns theta is blocks[b, 1:] @ theta.
        rows: equations used.
    """

    cross: np.ndarray
    blocks: np.ndarray
    rows: int


def moments(
    rec: Readings, kin: Kinematics, *, method: str = "iv", span: float = 1.0, friction: bool = False
) -> Moments | None:
    """The `Moments` of one recorded experiment (None when it has too few steps to filter)."""
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}")
    check_recordings([rec], kin)
    length = kernel_length(rec.qpos, kin.timestep, span=span)
    x, z = experiment_rows(rec, kin, method=method, length=length, friction=friction)
    if len(x) == 0:
        return None
    z = x if z is None else z
    b = max(4 * length, 20)
    edges = list(range(0, len(x), b)) + [len(x)]
    if len(edges) > 2 and edges[-1] - edges[-2] < b // 2:  # a short tail joins the last block
        edges.pop(-2)
    blocks = np.stack([np.einsum("kip,kiq->pq", z[i:j], x[i:j]) for i, j in zip(edges[:-1], edges[1:], strict=True)])
    return Moments(blocks.sum(axis=0), blocks, len(x) * kin.n)


def fit(
    records: Sequence[Readings],
    kin: Kinematics,
    *,
    method: str = "iv",
    span: float = 1.0,
    min_steps: int = 20,
    friction: bool = False,
) -> Estimate:
    """Estimate the optimum factors from several recorded experiments, pooled.

    Args:
        records: the experiments (at least two distinct values of every
            gravity factor are needed to tell truth from nominal).
        kin: the known kinematics, timestep and gravity.
        method: "iv" (default), "filtered" or "naive" (see the module).
        span: multiplies every experiment's kernel length (1.0: first
            spectral zero at 3x its band limit).
        min_steps: experiments with fewer recorded steps are left out.
        friction: also fit unknown viscous and Coulomb joint friction of the
            plant (2n more unknowns, see `experiment_rows`).

    Returns:
        The estimate; factors are NaN and std inf where the pooled data
        cannot separate truth from nominal.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}")
    check_recordings(records, kin)
    parts = [moments(r, kin, method=method, span=span, friction=friction) for r in records if len(r.qpos) >= min_steps]
    return solve([m for m in parts if m is not None], kin.n)


def solve(parts: Sequence[Moments], n: int) -> Estimate:
    """The pooled estimate from experiments' `Moments` (J_1 = 1), with its sandwich uncertainty."""
    p = parts[0].cross.shape[0] if parts else n_unknowns(n)
    nan = np.full(2 * n - 1, np.nan)
    rows = sum(m.rows for m in parts)
    if not parts:
        return Estimate(nan, np.full(2 * n - 1, np.inf), np.full(p, np.nan), 0)
    cross = np.sum([m.cross for m in parts], axis=0)
    # J_1 = 1: its column moves to the left side.
    a_mat, b_vec = cross[1:, 1:], -cross[1:, 0]
    scale = np.sqrt(np.abs(np.diag(a_mat)))
    scale[scale == 0] = 1.0
    a_s = a_mat / scale[:, None] / scale[None, :]
    cond = np.linalg.cond(a_s)
    if not np.isfinite(cond) or cond > 1e14:
        return Estimate(nan, np.full(2 * n - 1, np.inf), np.full(p, np.nan), rows)
    a_inv = np.linalg.inv(a_s) / scale[:, None] / scale[None, :]
    theta = np.concatenate([[1.0], a_inv @ b_vec])
    # Sandwich covariance, batch means over time blocks (all joints of a block together).
    scores = np.concatenate([m.blocks[:, 1:, :] @ theta for m in parts])  # (B, p - 1)
    meat = scores.T @ scores
    cov = np.zeros((p, p))
    cov[1:, 1:] = a_inv @ meat @ a_inv.T
    return Estimate(*_ratios(theta, cov, n), theta, rows)


def _ratios(theta: np.ndarray, cov: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """f_g* = phi / psi and f_c* = kappa / kappa' with delta-method standard deviations."""
    s = unknown_slices(n)
    pairs = [(s["phi"].start + a, s["psi"].start + a) for a in range(n)]
    pairs += [(s["kappa"].start + c, s["kappa_nominal"].start + c) for c in range(n - 1)]
    f = np.empty(len(pairs))
    sd = np.empty(len(pairs))
    for i, (num, den) in enumerate(pairs):
        with np.errstate(divide="ignore", invalid="ignore"):
            f[i] = theta[num] / theta[den]
            grad = np.zeros(len(theta))
            grad[num] = 1.0 / theta[den]
            grad[den] = -theta[num] / theta[den] ** 2
            var = grad @ cov @ grad
        sd[i] = np.sqrt(var) if np.isfinite(var) and var >= 0 else np.inf
        if not np.isfinite(f[i]):
            f[i], sd[i] = np.nan, np.inf
    return f, sd

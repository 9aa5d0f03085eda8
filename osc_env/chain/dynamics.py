"""The closed-form lumped model of the chain (docs/method.md sections 3 and 5).

Lumped parameters, with M_k = sum of m_j for j > k:

    phi_k = m_k c_k + l_k M_k               gravity parameter of link k
    H_ab  = l_a phi_b            (a < b)    coupling between links a and b
    J_a   = I_a + m_a c_a^2 + l_a^2 M_a     diagonal

The bias force (MuJoCo's `qfrc_bias`) in absolute angles theta:

    Q_a = sum_{b != a} H_ab sin(theta_a - theta_b) thetadot_b^2 - g phi_a sin(theta_a)
    b_i = sum_{a >= i} Q_a

Mass factors, 2n - 1 of them, in the order `[f_g1 .. f_gn, f_c2 .. f_cn]`:
f_g[a] scales phi_a in the gravity term and f_c[b] scales every H_ab with
a < b (and its mirror H_ba). With all factors 1 the compensation is the bias.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

import numpy as np

from osc_env.chain.robot import GRAVITY, ChainParams
from osc_env.core.checks import as_real_array


def n_factors(n: int) -> int:
    """Number of mass factors of an n-link chain: n gravity + (n - 1) Coriolis."""
    return 2 * n - 1


def factor_names(n: int) -> list[str]:
    """Names of the factors in action order, e.g. `['f_g1', 'f_g2', 'f_c2']`."""
    return [f"f_g{k}" for k in range(1, n + 1)] + [f"f_c{k}" for k in range(2, n + 1)]


@dataclass(frozen=True)
class Lumped:
    """Lumped (base) parameters of a chain.

    Attributes:
        phi: (n,) gravity parameters.
        coupling: (n, n) symmetric H, zero diagonal.
        diag: (n,) J.
        g: gravity (m/s^2).
    """

    phi: np.ndarray
    coupling: np.ndarray
    diag: np.ndarray
    g: float = GRAVITY

    @property
    def n(self) -> int:
        return len(self.phi)

    @classmethod
    def of(cls, params: ChainParams, *, g: float = GRAVITY) -> Lumped:
        n = params.n
        m, length, c, inertia = params.masses, params.lengths, params.coms, params.inertias
        beyond = np.array([m[k + 1 :].sum() for k in range(n)])  # M_k
        phi = m * c + length * beyond
        coupling = np.zeros((n, n))
        for a in range(n):
            for b in range(a + 1, n):
                coupling[a, b] = coupling[b, a] = length[a] * phi[b]
        diag = inertia + m * c**2 + length**2 * beyond
        return cls(phi, coupling, diag, float(g))

    def mass_matrix_upright(self) -> np.ndarray:
        """(n, n) joint-space inertia at q = 0: A = T^T D T."""
        d = self.coupling + np.diag(self.diag)
        t = np.tril(np.ones((self.n, self.n)))
        return t.T @ d @ t

    def rate_jitter(
        self, factors: np.ndarray, *, angle_noise: float, torque_noise: float, timestep: float
    ) -> np.ndarray:
        """The standard deviation (rad/s) of one step's change of each joint rate from process noise, (N, n).

        For N factor vectors (N, 2n - 1), the chain's `osc_env.arm.model.ArmModel.rate_jitter`: the torque
        noise, and the angle noise through the compensation's gravity stiffness G(f) = g sum_a f_g[a] phi_a
        u_a u_a^T (a reading off by dq moves the compensation by G dq), both white per step, accelerate the
        chain by A^-1 of them for one step: covariance dt^2 A^-1 (s_t^2 I + s_q^2 G G^T) A^-T with A the
        chain's inertia upright. Noises whose squares leave the float range are computed in units of the
        larger one (a band of 1e300 N m is finite or inf, never an OverflowError).
        """
        f = np.atleast_2d(np.asarray(factors, dtype=float))
        n = self.n
        s = max(float(torque_noise), float(angle_noise))
        if s == 0.0:
            return np.zeros((len(f), n))
        ai = np.linalg.inv(self.mass_matrix_upright())
        t = np.tril(np.ones((n, n)))
        g = np.einsum("ai,ka,aj->kij", t, self.g * self.phi[None] * f[:, :n], t)  # (N, n, n): T^T diag(.) T
        tn, an = float(torque_noise) / s, float(angle_noise) / s
        cov = tn * tn * (ai @ ai.T)[None] + an * an * (ai @ g @ np.transpose(g, (0, 2, 1)) @ ai.T)
        with np.errstate(over="ignore"):
            return timestep * s * np.sqrt(np.diagonal(cov, axis1=1, axis2=2))

    def stiffness(self, factors: Sequence[float] | np.ndarray) -> np.ndarray:
        """(n, n) closed-loop stiffness K(f) = g sum_a (f_g[a] - 1) phi_a u_a u_a^T."""
        f = check_factors(factors, self.n)
        k = np.zeros((self.n, self.n))
        for a in range(self.n):
            u = np.zeros(self.n)
            u[: a + 1] = 1.0
            k += self.g * (f[a] - 1.0) * self.phi[a] * np.outer(u, u)
        return k

    def linear_modes(self, factors: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Modal frequencies and shapes of the compensated arm, linearised upright.

        The closed loop is A qddot = -K(f) q, so omega^2 are the eigenvalues of
        A^-1 K. Coriolis factors drop out (quadratic in velocity).

        Returns:
            omega2: (n,) squared frequencies (rad^2/s^2), ascending; a negative
                value is an unstable mode (the arm falls).
            shapes: (n, n) column k is mode k in joint coordinates, unit norm,
                largest-magnitude entry positive.
        """
        a_mat = self.mass_matrix_upright()
        vals, vecs = np.linalg.eig(np.linalg.solve(a_mat, self.stiffness(factors)))
        # A^-1 K is similar to a symmetric matrix (A is positive definite), so
        # its spectrum is real; drop round-off imaginary parts.
        vals, vecs = vals.real, vecs.real
        order = np.argsort(vals)
        vals, vecs = vals[order], vecs[:, order]
        vecs = vecs / np.linalg.norm(vecs, axis=0)
        signs = np.sign(vecs[np.argmax(np.abs(vecs), axis=0), np.arange(self.n)])
        return vals, vecs * signs

    def linear_frequencies(self, factors: Sequence[float] | np.ndarray) -> np.ndarray:
        """(n,) modal frequencies in rad/s; NaN-free: unstable modes give 0.0."""
        omega2, _ = self.linear_modes(factors)
        return np.sqrt(np.clip(omega2, 0.0, None))


def check_factors(factors: Any, n: int) -> np.ndarray:
    """One factor vector as a finite (2n - 1,) float array, or a ValueError."""
    f = as_real_array("factors", factors, what=f"{n_factors(n)} numbers")
    if f.shape != (n_factors(n),):
        raise ValueError(
            f"factors must have shape ({n_factors(n)},) for a {n}-link chain "
            f"({', '.join(factor_names(n))}), got shape {f.shape}"
        )
    if not np.all(np.isfinite(f)):
        raise ValueError(f"factors must be finite, got {f.tolist()}")
    return f


def scaled_terms(lumped: Lumped, factors: np.ndarray) -> tuple[Any, Any]:
    """The factor-scaled coefficients of the compensation kernels.

    Args:
        lumped: the model's lumped parameters.
        factors: (2n - 1,) for one experiment or (N, 2n - 1) for a batch.

    Returns:
        gphi: g f_g[a] phi_a; a list of n floats, or an (n, N) array.
        coupling: f_c[max(a, b)] H_ab (zero diagonal); n lists of n floats,
            or an (n, n, N) array.
    """
    n = lumped.n
    f = np.atleast_2d(factors).T  # (2n - 1, N)
    gphi = (lumped.g * lumped.phi)[:, None] * f[:n]
    # f_c[k] for link k = 2..n sits at row n + k - 2; f_c of the later link of each pair.
    later = np.maximum.outer(np.arange(n), np.arange(n))
    fc = np.vstack([np.ones((1, f.shape[1])), f[n:]])  # row k: factor of link k + 1 (row 0 unused)
    coupling = lumped.coupling[:, :, None] * fc[later]
    if np.ndim(factors) == 1:
        return gphi[:, 0].tolist(), coupling[:, :, 0].tolist()
    return gphi, coupling


def kernel_columns(s: np.ndarray, c: np.ndarray, w2: np.ndarray, gphi: np.ndarray, coupling: np.ndarray) -> np.ndarray:
    """Joint torques b_i for a batch, from absolute-angle sines and cosines.

    Args:
        s, c: (n, N) sin and cos of the absolute angles theta_a.
        w2: (n, N) squared absolute rates thetadot_a^2.
        gphi: (n, N) g f_g[a] phi_a.
        coupling: (n, n, N) f_c[max(a, b)] H_ab.

    Returns:
        (n, N) torques. `scalar_compensator(n)` performs the same
        floating-point operations in the same order for one state, so both
        agree to the bit.
    """
    d = s[:, None, :] * c[None, :, :] - c[:, None, :] * s[None, :, :]  # sin(theta_a - theta_b)
    terms = coupling * d
    terms *= w2[None, :, :]
    q_abs = terms.sum(axis=1) - gphi * s  # numpy sums a non-innermost axis in index order
    return np.cumsum(q_abs[::-1], axis=0)[::-1]


@cache
def scalar_compensator(n: int) -> Callable[[list[float], list[list[float]]], Callable[..., tuple[float, ...]]]:
    """The single-experiment hot path: `kernel_columns` unrolled for n links, on Python floats.

    Returns `make(gphi, coupling)`, which binds the coefficients of
    `scaled_terms` for one factor vector and returns `torque(q, v)`: relative
    joint angles and rates (n floats each) to the n joint torques. The code is
    generated once per n, straight-line, and performs the floating-point
    operations of `kernel_columns` (and `osc_env.chain.batch.cumulative`) in the
    same order, so one experiment and a batch agree to the bit.
    """
    idx = range(n)
    body = [
        f"    {', '.join(f'G{a}' for a in idx)}, = gphi",
        *(f"    {', '.join(f'H{a}_{b}' for b in idx)}, = coupling[{a}]" for a in idx),
        "    def torque(q, v):",
        f"        {', '.join(f'q{a}' for a in idx)}, = q",
        f"        {', '.join(f'v{a}' for a in idx)}, = v",
        "        t0 = q0",
        "        r0 = v0",
        *(f"        t{a} = t{a - 1} + q{a}" for a in idx if a),
        *(f"        r{a} = r{a - 1} + v{a}" for a in idx if a),
        *(f"        s{a} = sin(t{a})\n        c{a} = cos(t{a})\n        w{a} = r{a} * r{a}" for a in idx),
    ]
    for a in reversed(idx):
        terms = " + ".join(f"H{a}_{b} * (s{a} * c{b} - c{a} * s{b}) * w{b}" for b in idx)
        body.append(f"        Q{a} = ({terms}) - G{a} * s{a}")
        body.append(f"        T{a} = Q{a}" if a == n - 1 else f"        T{a} = T{a + 1} + Q{a}")
    body.append(f"        return ({', '.join(f'T{a}' for a in idx)},)")
    body.append("    return torque")
    namespace: dict[str, Any] = {"sin": math.sin, "cos": math.cos}
    exec("def make(gphi, coupling):\n" + "\n".join(body), namespace)  # noqa: S102 - generated from n only
    return namespace["make"]


def compensation(lumped: Lumped, q: np.ndarray, qdot: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """Compensation torque for a batch of states and factor vectors.

    Args:
        lumped: lumped parameters of the model.
        q: (N, n) or (n,) relative joint angles.
        qdot: same shape, joint rates.
        factors: (N, 2n - 1) or (2n - 1,) mass factors, broadcast against q.

    Returns:
        (N, n) or (n,) torques; with all factors 1 this is `qfrc_bias`.
    """
    q = np.asarray(q, dtype=float)
    qdot = np.asarray(qdot, dtype=float)
    factors = np.asarray(factors, dtype=float)
    n = lumped.n
    if q.shape[-1:] != (n,) or qdot.shape != q.shape:
        raise ValueError(f"q and qdot must both have shape (N, {n}) or ({n},), got {q.shape} and {qdot.shape}")
    if factors.shape[-1:] != (n_factors(n),):
        raise ValueError(f"factors must end in {n_factors(n)} entries, got shape {factors.shape}")
    lead = np.broadcast_shapes(q.shape[:-1], factors.shape[:-1])
    q2 = np.broadcast_to(q, lead + (n,)).reshape(-1, n)
    qd2 = np.broadcast_to(qdot, lead + (n,)).reshape(-1, n)
    f2 = np.broadcast_to(factors, lead + (n_factors(n),)).reshape(-1, n_factors(n))
    theta = np.cumsum(q2.T, axis=0)
    w = np.cumsum(qd2.T, axis=0)
    gphi, coupling = scaled_terms(lumped, f2)
    tau = kernel_columns(np.sin(theta), np.cos(theta), w * w, gphi, coupling)
    return tau.T.reshape(lead + (n,))

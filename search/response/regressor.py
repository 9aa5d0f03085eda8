"""The closed loop's equations, linear and homogeneous in the unknowns (docs/method.md section 9).

MuJoCo's semi-implicit Euler obeys, at every step k and without linearising,

    M(q_k; truth) (v_{k+1} - v_k) / dt + bias(q_k, v_k; truth) = tau_k + w_k
    tau_k = bias(q~_k, v~_k; estimate)            (the compensation, from the readings)

with w_k the actuator noise. A searcher that does not know the optimum models
the estimate as the action times an unknown nominal: gravity parameters
f_g[a] psi_a and couplings f_c[b] l_a kappa'_b (a < b); the truth has gravity
parameters phi_a, couplings l_a kappa_b and diagonal inertias J_a. Only the
kinematics (link lengths), the timestep and gravity are known. In absolute
angles theta (rates omega, accelerations alpha) link a's equation is

    J_a alpha_a + sum_{b != a} l_min(a,b) kappa_max(a,b) [cos(th_a - th_b) alpha_b + sin(th_a - th_b) om_b^2]
      - g phi_a sin th_a
      - sum_{b != a} f_c[max(a,b)] l_min(a,b) kappa'_max(a,b) sin(th~_a - th~_b) om~_b^2
      + g f_g[a] psi_a sin th~_a  =  (T^-T w)_a

and the joint-space equations are T^T of these (cumulative sums from the
tip), whose residual is the white actuator noise itself. The unknown vector,
`UNKNOWN_ORDER`, is [J (n), phi (n), kappa (n - 1), psi (n), kappa' (n - 1)];
the optimum is f_g* = phi / psi and f_c* = kappa / kappa'.
"""

from __future__ import annotations

import numpy as np

UNKNOWN_ORDER = ("J", "phi", "kappa", "psi", "kappa_nominal")


def n_unknowns(n: int) -> int:
    """Unknowns of an n-link chain: J, phi, psi (n each), kappa, kappa' (n - 1 each)."""
    return 5 * n - 2


def unknown_slices(n: int) -> dict[str, slice]:
    """Where each group of `UNKNOWN_ORDER` sits in the unknown vector."""
    sizes = {"J": n, "phi": n, "kappa": n - 1, "psi": n, "kappa_nominal": n - 1}
    out, start = {}, 0
    for name in UNKNOWN_ORDER:
        out[name] = slice(start, start + sizes[name])
        start += sizes[name]
    return out


def _coupling_terms(lengths: np.ndarray, theta: np.ndarray, alpha: np.ndarray | None, w2: np.ndarray) -> np.ndarray:
    """Per link a and coupling owner c (c = 1..n-1): sum over b with max(a, b) = c of l_min [cos alpha_b + sin w2_b].

    Args:
        lengths: (n,) link lengths.
        theta: (T, n) absolute angles.
        alpha: (T, n) absolute accelerations, or None to leave the cos-alpha (inertia) part out.
        w2: (T, n) squared absolute rates.

    Returns:
        (T, n, n - 1) the regressor of kappa_c in link a's absolute equation.
    """
    steps, n = theta.shape
    out = np.zeros((steps, n, max(n - 1, 0)))
    for c in range(1, n):
        for a in range(n):
            partners = [c] if a < c else (list(range(c)) if a == c else [])
            for b in partners:
                d = theta[:, a] - theta[:, b]
                term = np.sin(d) * w2[:, b]
                if alpha is not None:
                    term = term + np.cos(d) * alpha[:, b]
                out[:, a, c - 1] += lengths[min(a, b)] * term
    return out


def closed_loop_rows(
    lengths: np.ndarray,
    g: float,
    factors: np.ndarray,
    theta: np.ndarray,
    omega: np.ndarray,
    alpha: np.ndarray,
    theta_read: np.ndarray,
    omega_read: np.ndarray,
) -> np.ndarray:
    """Joint-space regressor rows of one experiment, (T, n, 5n - 2).

    Row (k, i) times the unknown vector is joint i's actuator noise at step k
    (exactly zero without noise when the plant states are the true ones).

    Args:
        lengths: (n,) link lengths (known kinematics).
        g: gravity (m/s^2).
        factors: (2n - 1,) the experiment's action.
        theta, omega, alpha: (T, n) the plant's absolute angles, rates and
            accelerations (v_{k+1} - v_k) / dt as the estimator sees them.
        theta_read, omega_read: (T, n) the absolute angles and rates the
            controller read (the compensation was computed from these).
    """
    steps, n = theta.shape
    s = unknown_slices(n)
    rows = np.zeros((steps, n, n_unknowns(n)))
    idx = np.arange(n)
    rows[:, idx, s["J"].start + idx] = alpha
    rows[:, idx, s["phi"].start + idx] = -g * np.sin(theta)
    rows[:, idx, s["psi"].start + idx] = g * factors[:n] * np.sin(theta_read)
    if n > 1:
        rows[:, :, s["kappa"]] = _coupling_terms(lengths, theta, alpha, omega**2)
        rows[:, :, s["kappa_nominal"]] = -factors[n:] * _coupling_terms(lengths, theta_read, None, omega_read**2)
    # Joint i's torque is the sum of the absolute equations of links a >= i.
    return np.cumsum(rows[:, ::-1], axis=1)[:, ::-1]

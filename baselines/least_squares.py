"""Classical least-squares identification of the lumped parameters (docs/method.md section 7).

The anchor the oscillation method is measured against: one exciting
experiment on the same MuJoCo plant, a regressor linear in the same lumped
parameters, and a cvxpy solve, plain and physically consistent.

## The excitation experiment

`osc_env.chain.excitation` (shared with `baselines.sysid`): computed-torque
tracking of a sum of sines about upright, recorded with seeded sensor noise.
With noise on, every column of the regressor and the torque are passed
through the same zero-phase low-pass (4th-order Butterworth, forward and
backward, 2 Hz by default; two cutoff periods of edge transient are dropped
at both ends): a linear filter applied to both sides keeps tau = Y pi exact
while removing the high-frequency part of the differentiated noise.

## The regressor

With absolute angles theta_a = q_1 + ... + q_a (docs/method.md section 2),

    Q_a   = J_a thetadd_a - g phi_a sin(theta_a)
            + sum_{b != a} H_ab [cos(theta_a - theta_b) thetadd_b + sin(theta_a - theta_b) thetad_b^2]
    tau_i = sum_{a >= i} Q_a,

linear in pi = [J_1..J_n, phi_1..phi_n, H_ab (a < b, row-major)], so
tau = Y(q, qdot, qddot) pi with Y of shape (n T, 2n + n(n-1)/2) (the samples
stacked time-major). `tests/test_least_squares.py` checks Y pi against
MuJoCo's `qfrc_inverse`.

## The solves (cvxpy, default solver)

- plain: minimise ||Y pi - tau||^2 over all of pi, no constraints;
- consistent: the chain's structure and physical consistency. With the
  lengths l known (geometry), pi is written through per-link mass m_k, first
  moment s_k = m_k c_k and second moment about the joint j_k = I_k + m_k c_k^2:
  phi_k = s_k + l_k M_k, J_k = j_k + l_k^2 M_k, H_ab = l_a phi_b
  (M_k = sum_{j > k} m_j), all linear; constraints m_k >= 0, 0 <= s_k <=
  l_k m_k (the centre of mass lies on the link) and s_k^2 <= m_k j_k (I_k >=
  0, a second-order cone). Not every (m, s, j) is identifiable (e.g. s_{n-1}
  and m_n only enter as phi_{n-1}); the lumped estimate is.

Both solve the same problem reduced by a QR factorisation (Y = Q R: minimise
||R pi - Q^T tau||, the same minimiser, a (p, p) problem instead of
(nT, p)). A status other than optimal raises `RuntimeError`; nothing is
returned silently.

## From estimate to factors

f_g[a] = phi_a_est / phi_a_true. f_c[b] scales every H_ab with a < b, so the
several estimates of link b's couplings are reduced to one factor by the
least-squares scale fit f_c[b] = sum_a H_ab_est H_ab_true / sum_a H_ab_true^2
(for b = 2 that is H_12_est / H_12_true). In the consistent solve
H_ab = l_a phi_b, so f_c[b] = f_g[b] exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from baselines.records import ExcitationIdentifier, lowpass
from osc_env.chain.dynamics import Lumped, n_factors
from osc_env.chain.excitation import ExcitationConfig, ExcitationData
from search.base import SearchResult


def param_names(n: int) -> list[str]:
    """Names of the regressor's parameters in order: J_a, phi_a, H_ab (a < b)."""
    pairs = [f"H_{a + 1}{b + 1}" for a in range(n) for b in range(a + 1, n)]
    return [f"J_{a}" for a in range(1, n + 1)] + [f"phi_{a}" for a in range(1, n + 1)] + pairs


def pack(lumped: Lumped) -> np.ndarray:
    """The lumped parameters as the regressor's parameter vector pi, (2n + n(n-1)/2,)."""
    n = lumped.n
    pairs = [lumped.coupling[a, b] for a in range(n) for b in range(a + 1, n)]
    return np.concatenate([lumped.diag, lumped.phi, pairs])


def regressor(q: np.ndarray, qdot: np.ndarray, qddot: np.ndarray, *, g: float = 9.81) -> np.ndarray:
    """The regressor Y with tau = Y pi, stacked time-major.

    Args:
        q: (T, n) relative joint angles (rad).
        qdot: (T, n) joint rates.
        qddot: (T, n) joint accelerations.
        g: gravity (m/s^2).

    Returns:
        (T n, 2n + n(n-1)/2): row t n + i is joint i's torque at sample t.
    """
    q, qdot, qddot = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qdot, qddot))
    if not (q.shape == qdot.shape == qddot.shape) or q.ndim != 2:
        raise ValueError(f"q, qdot, qddot must share one (T, n) shape, got {q.shape}, {qdot.shape}, {qddot.shape}")
    n = q.shape[1]
    th, w, al = np.cumsum(q, axis=1), np.cumsum(qdot, axis=1), np.cumsum(qddot, axis=1)
    # Columns of Q_a (absolute generalised force on link a), (T, n_links, n_params).
    pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
    cols = np.zeros((q.shape[0], n, 2 * n + len(pairs)))
    for a in range(n):
        cols[:, a, a] = al[:, a]
        cols[:, a, n + a] = -g * np.sin(th[:, a])
    for p, (a, b) in enumerate(pairs):
        dab = th[:, a] - th[:, b]
        cols[:, a, 2 * n + p] = np.cos(dab) * al[:, b] + np.sin(dab) * w[:, b] ** 2
        cols[:, b, 2 * n + p] = np.cos(dab) * al[:, a] - np.sin(dab) * w[:, a] ** 2
    # tau_i = sum_{a >= i} Q_a: reverse cumulative sum over links.
    y = np.flip(np.cumsum(np.flip(cols, axis=1), axis=1), axis=1)
    return y.reshape(-1, y.shape[2])


@dataclass(frozen=True)
class LSEstimate:
    """One least-squares identification.

    Attributes:
        pi: (p,) estimated parameters in `param_names` order.
        lumped: the estimate as `Lumped` (phi, coupling, diag).
        factors: (2n - 1,) estimate / truth, `[f_g1..f_gn, f_c2..f_cn]`.
        condition: condition number of the regressor Y (2-norm, unscaled).
        condition_scaled: condition number after scaling Y's columns to unit norm.
        rms_residual: sqrt(mean((Y pi - tau)^2)) (N m).
        consistent: whether the physically consistent solve was used.
        solver: the cvxpy solver that ran.
        status: cvxpy's status ("optimal").
    """

    pi: np.ndarray
    lumped: Lumped
    factors: np.ndarray
    condition: float
    condition_scaled: float
    rms_residual: float
    consistent: bool
    solver: str
    status: str
    extra: dict[str, Any] = field(default_factory=dict)


def to_factors(est: Lumped, truth: Lumped) -> np.ndarray:
    """Factors = estimate / truth, with several H_ab reduced to one f_c[b] by a scale fit."""
    n = truth.n
    f = np.empty(n_factors(n))
    f[:n] = est.phi / truth.phi
    for b in range(1, n):
        h_true, h_est = truth.coupling[:b, b], est.coupling[:b, b]
        f[n + b - 1] = float(h_est @ h_true / (h_true @ h_true))
    return f


def unpack(pi: np.ndarray, n: int, g: float) -> Lumped:
    """A parameter vector in `param_names` order as `Lumped`."""
    coupling = np.zeros((n, n))
    p = 2 * n
    for a in range(n):
        for b in range(a + 1, n):
            coupling[a, b] = coupling[b, a] = pi[p]
            p += 1
    return Lumped(phi=np.array(pi[n : 2 * n]), coupling=coupling, diag=np.array(pi[:n]), g=g)


def identify(
    data: ExcitationData,
    truth: Lumped,
    *,
    lengths: np.ndarray,
    consistent: bool = True,
    solver: str | None = None,
) -> LSEstimate:
    """Least-squares estimate of the lumped parameters from excitation data.

    Args:
        data: the recorded excitation.
        truth: the true lumped parameters (only to express the estimate as factors).
        lengths: (n,) link lengths l_k (m), the known geometry of the consistent solve.
        consistent: add the chain's structure and physical consistency.
        solver: a cvxpy solver name; None for cvxpy's default.

    Raises:
        RuntimeError: if the solver fails or ends in any status but optimal.
    """
    import cvxpy as cp

    n = data.q.shape[1]
    lengths = np.asarray(lengths, dtype=float)
    if lengths.shape != (n,):
        raise ValueError(f"lengths must have shape ({n},), got {lengths.shape}")
    y = regressor(data.q, data.qdot, data.qddot, g=truth.g)
    tau = data.tau.reshape(-1)
    if data.cutoff > 0:
        t_len, p_len = data.q.shape[0], y.shape[1]
        # Drop two cutoff periods at both ends: the filter's edge transients.
        trim = int(math.ceil(2.0 / (data.cutoff * data.timestep)))
        if t_len <= 4 * trim:
            raise ValueError(f"excitation of {t_len} samples is too short for a {data.cutoff} Hz filter")
        keep = slice(trim, t_len - trim)
        y = lowpass(y.reshape(t_len, n, p_len), data.cutoff, data.timestep)[keep].reshape(-1, p_len)
        tau = lowpass(data.tau, data.cutoff, data.timestep)[keep].reshape(-1)
    cond = float(np.linalg.cond(y))
    norms = np.linalg.norm(y, axis=0)
    if np.any(norms == 0):
        zero = [param_names(n)[i] for i in np.flatnonzero(norms == 0)]
        raise RuntimeError(f"regressor has an all-zero column (not excited): {zero}")
    cond_scaled = float(np.linalg.cond(y / norms))
    # Same minimiser on a (p, p) problem: ||Y pi - tau||^2 = ||R pi - Q^T tau||^2 + const.
    qmat, rmat = np.linalg.qr(y / norms)
    rhs = qmat.T @ tau
    p = y.shape[1]
    if consistent:
        m, s, j = cp.Variable(n), cp.Variable(n), cp.Variable(n)
        tail = [cp.sum(m[k + 1 :]) if k + 1 < n else 0.0 for k in range(n)]
        phi = [s[k] + lengths[k] * tail[k] for k in range(n)]
        diag = [j[k] + lengths[k] ** 2 * tail[k] for k in range(n)]
        pairs = [lengths[a] * phi[b] for a in range(n) for b in range(a + 1, n)]
        pi_expr = cp.hstack(diag + phi + pairs)
        constraints = [m >= 0, s >= 0, s <= cp.multiply(lengths, m)]
        constraints += [cp.quad_over_lin(s[k], m[k]) <= j[k] for k in range(n)]
    else:
        pi_var = cp.Variable(p)
        pi_expr = pi_var
        constraints = []
    z = cp.multiply(norms, pi_expr)  # the scaled parameters
    problem = cp.Problem(cp.Minimize(cp.sum_squares(rmat @ z - rhs)), constraints)
    try:
        problem.solve(solver=solver)
    except cp.error.SolverError as exc:
        kind = "consistent" if consistent else "plain"
        name = solver or "default"
        raise RuntimeError(f"cvxpy solver {name} failed on the {kind} least-squares problem: {exc}") from exc
    if problem.status != cp.OPTIMAL:
        raise RuntimeError(
            f"least-squares solve ended with status {problem.status!r} (solver "
            f"{problem.solver_stats.solver_name if problem.solver_stats else solver}); refusing to return an estimate"
        )
    pi = np.asarray(pi_expr.value, dtype=float).reshape(-1)
    if not np.all(np.isfinite(pi)):
        raise RuntimeError(f"least-squares solve returned non-finite parameters {pi.tolist()}")
    est = unpack(pi, n, truth.g)
    resid = y @ pi - tau
    extra: dict[str, Any] = {}
    if consistent:
        extra = {"masses": m.value.copy(), "first_moments": s.value.copy(), "second_moments": j.value.copy()}
    return LSEstimate(
        pi=pi,
        lumped=est,
        factors=to_factors(est, truth),
        condition=cond,
        condition_scaled=cond_scaled,
        rms_residual=float(np.sqrt(np.mean(resid**2))),
        consistent=consistent,
        solver=str(problem.solver_stats.solver_name),
        status=str(problem.status),
        extra=extra,
    )


class ExcitationStrategy(ExcitationIdentifier):
    """Identification of a planar chain from one excitation experiment (`Objective.excite`), as an `Identifier`.

    Cost: 1 experiment (the excitation, `steps` plant steps, 83.3 s by
    default, run and counted by `Objective.excite`), plus 1 oscillation
    experiment with the estimated factors when the budget allows (`verify`),
    so the benchmark row has a measured value and fall flag like every other
    strategy (`ExcitationIdentifier`). Falls count only the oscillation check
    (the tracked excitation never falls; if it would, it raises). Subclasses
    say how to identify (`identify_from`) and may add excitation options
    (`excitation_options`). Needs a planar chain (`space.chain`).

    Options: those of `baselines.records.ExcitationIdentifier` (noise levels, `steps`, `verify`).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if self.space.chain is None:
            raise ValueError(f"{type(self).__name__} identifies a planar chain; this factor space has no chain")
        self.estimate: Any = None
        self.data: ExcitationData | None = None
        # Validate the excitation options now, not after a run.
        ExcitationConfig(steps=self.steps, **self.excitation_options())

    def excitation_options(self) -> dict[str, Any]:
        """Extra `ExcitationConfig` fields of this identification."""
        return {}

    def identify_from(self, data: ExcitationData, objective: Any) -> Any:
        """An estimate with `.factors` from the excitation data."""
        raise NotImplementedError

    def identify(self, objective: Any) -> SearchResult:
        """Excite the objective's plant, identify, and (budget allowing) check the estimate once."""
        if objective.space != self.space:
            raise ValueError(f"strategy built for factors {self.space.names}, objective has {objective.space.names}")
        cfg = ExcitationConfig(steps=self.steps, **self.noise_levels(objective), **self.excitation_options())
        self.data = objective.excite(cfg, self.rng)
        self.estimate = self.identify_from(self.data, objective)
        f = self.estimate.factors
        return self.tell_estimate(objective, f, np.clip(f, self.low, self.high))

    def estimated_factors(self) -> np.ndarray | None:
        return None if self.estimate is None else np.asarray(self.estimate.factors)


class LeastSquaresStrategy(ExcitationStrategy):
    """Classical identification as a strategy: one excitation run, one cvxpy solve.

    Accounting as `ExcitationStrategy`. Options (keyword, besides those of
    `ExcitationStrategy`):
        consistent: physically consistent solve (default True); False: plain.
        filter_hz: low-pass cutoff (Hz) of the regression, see
            `ExcitationConfig`.
        derivatives: "auto", "simulator" or "differences".
        solver: cvxpy solver name (None: cvxpy's default).
    """

    def __new__(cls, **kwargs: Any) -> Any:
        """A serial arm's space (`space.chain` None) gets `baselines.least_squares_arm.ArmLeastSquares`."""
        if cls is not LeastSquaresStrategy or getattr(kwargs.get("space"), "chain", 0) is not None:
            return super().__new__(cls)
        from baselines.least_squares_arm import ArmLeastSquares

        return ArmLeastSquares(**kwargs)  # not a LeastSquaresStrategy: Python does not initialise it again

    @classmethod
    def variants(cls) -> tuple[type, ...]:
        """The classes `__new__` may hand a space to, whose options `make_strategy` accepts too."""
        from baselines.least_squares_arm import ArmLeastSquares

        return (ArmLeastSquares,) if cls is LeastSquaresStrategy else ()

    def __init__(
        self,
        *,
        consistent: bool = True,
        filter_hz: float | None = None,
        derivatives: str = "auto",
        solver: str | None = None,
        **kwargs: Any,
    ) -> None:
        self.consistent = bool(consistent)
        self.filter_hz = filter_hz
        self.derivatives = derivatives
        self.solver = solver
        super().__init__(**kwargs)

    def excitation_options(self) -> dict[str, Any]:
        return {"derivatives": self.derivatives, "filter_hz": self.filter_hz}

    def identify_from(self, data: ExcitationData, objective: Any) -> LSEstimate:
        exp = objective.experiment
        return identify(data, exp.lumped, lengths=exp.params.lengths, consistent=self.consistent, solver=self.solver)

"""Classical least-squares identification of the lumped parameters (docs/method.md section 7).

The anchor the oscillation method is measured against: one exciting
experiment on the same MuJoCo plant, a regressor linear in the same lumped
parameters, and a cvxpy solve, plain and physically consistent.

## The excitation experiment

A tracked trajectory about upright (the method's own configuration): each
absolute link angle follows a sum of three sinusoids,

    theta_des_a(t) = sum_k A_ak sin(w_ak t + p_ak),   |theta_des_a| <= `amplitude` (0.8 rad),

with frequencies drawn in [0.2, 1.2] Hz, weights and phases from the seeded
generator, differenced into joint angles (so no link nears the fall
window). It is tracked by computed torque on a *nominal* model (the known
lengths with the paper's default 1 kg slender rods, not the truth):
tau = M_nom(q) (qdd_des + Kp e + Kd edot) + b_nom(q, qdot), through
`mj_inverse` on the nominal model, Kp = w0^2, Kd = 2 w0 (critically damped,
w0 = 8 rad/s). The controller
only has to keep the arm moving richly; the identification uses the torque
that was actually applied, whatever model produced it. The duration is
`steps` plant steps at the plant's timestep (default 5000 steps of 1/60 s,
83.3 s, the same length as one oscillation experiment) and counts as one
experiment.

Recorded per step: q (rad), qdot (rad/s), qddot (rad/s^2) and the applied
torque tau (N m). Derivatives come from one of two sources:

- `"simulator"`: MuJoCo's own `qvel` and `qacc` at the sampled state. Exact;
  the noiseless default.
- `"differences"`: from the recorded angles alone, qdot_k = (q_k - q_{k-1}) /
  dt and qddot_k = (q_{k+1} - 2 q_k + q_{k-1}) / dt^2. With the semi-implicit
  Euler plant these equal MuJoCo's qvel and qacc to rounding (q_k = q_{k-1} +
  dt v_k, v_{k+1} = v_k + dt a_k), so noiseless they are exact too; with
  angle noise they amplify it (by about sqrt(6) / dt^2 for qddot) and the
  regression is low-pass filtered. The default as soon as angle noise is on:
  what a robot with encoders only would do.

Measurement noise (seeded, zero-mean Gaussian, independent per sample and
joint): `angle_noise` is the standard deviation on recorded joint angles in
rad, `rate_noise` on recorded rates in rad/s, `torque_noise` on recorded
torques in N m. Noise enters the recorded data only, never the control
loop. With noise on, every column of the regressor and the torque are passed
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

import mujoco
import numpy as np

from osc_env.checks import is_integer
from osc_env.dynamics import Lumped, n_factors
from osc_env.robot import ChainParams, load_model
from search.base import Evaluation, SearchResult, Strategy, register

DERIVATIVES = ("simulator", "differences", "auto")


@dataclass(frozen=True)
class ExcitationConfig:
    """The excitation experiment and its sensors.

    Attributes:
        steps: plant steps (default 5000: 83.3 s at 1/60 s, one experiment).
        amplitude: bound on each joint's desired angle about upright (rad).
        omega0: bandwidth of the computed-torque tracker (rad/s).
        angle_noise: std of the Gaussian noise on recorded angles (rad).
        rate_noise: std of the Gaussian noise on recorded rates (rad/s); used
            only where the rates are recorded (`derivatives="simulator"`).
        torque_noise: std of the Gaussian noise on recorded torques (N m).
        derivatives: "simulator" (MuJoCo's qvel, qacc), "differences" (from
            the recorded angles) or "auto" (differences when angle_noise > 0,
            else simulator).
        filter_hz: cutoff (Hz) of the zero-phase low-pass applied alike to
            the regressor's columns and the torques; None: 2 Hz when any noise
            is on, no filter otherwise; 0: never filter.
    """

    steps: int = 5000
    amplitude: float = 0.8
    omega0: float = 8.0
    angle_noise: float = 0.0
    rate_noise: float = 0.0
    torque_noise: float = 0.0
    derivatives: str = "auto"
    filter_hz: float | None = None

    def __post_init__(self) -> None:
        if not is_integer(self.steps, 20):
            raise ValueError(f"steps must be an integer >= 20, got {self.steps!r}")
        for name in ("amplitude", "omega0"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive finite number, got {v!r}")
        if not self.amplitude < math.pi / 2:
            raise ValueError(f"amplitude must stay below pi / 2 rad (the fall window), got {self.amplitude!r}")
        for name in ("angle_noise", "rate_noise", "torque_noise"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be a non-negative finite number, got {v!r}")
        if self.derivatives not in DERIVATIVES:
            raise ValueError(f"derivatives must be one of {DERIVATIVES}, got {self.derivatives!r}")
        f = self.filter_hz
        if f is not None and (isinstance(f, bool) or not (isinstance(f, (int, float)) and math.isfinite(f) and f >= 0)):
            raise ValueError(f"filter_hz must be None or a non-negative finite frequency (Hz), got {f!r}")

    @property
    def noisy(self) -> bool:
        return self.angle_noise > 0 or self.rate_noise > 0 or self.torque_noise > 0

    @property
    def source(self) -> str:
        """The derivative source actually used."""
        if self.derivatives == "auto":
            return "differences" if self.angle_noise > 0 else "simulator"
        return self.derivatives

    @property
    def cutoff(self) -> float:
        """The low-pass cutoff actually used (Hz), 0 for none."""
        if self.filter_hz is None:
            return 2.0 if self.noisy else 0.0
        return float(self.filter_hz)


@dataclass(frozen=True)
class ExcitationData:
    """What the excitation experiment recorded; arrays are (T, n).

    Attributes:
        t: (T,) sample times (s).
        q: joint angles (rad), noisy if `angle_noise` > 0.
        qdot: joint rates (rad/s).
        qddot: joint accelerations (rad/s^2).
        tau: applied joint torques (N m), noisy if `torque_noise` > 0.
        source: where qdot and qddot came from ("simulator" or "differences").
        duration: seconds simulated.
        peak_angle: (n,) largest absolute joint angle reached (rad).
        cutoff: low-pass cutoff (Hz) `identify` applies; 0 for none.
        timestep: sample period (s).
    """

    t: np.ndarray
    q: np.ndarray
    qdot: np.ndarray
    qddot: np.ndarray
    tau: np.ndarray
    source: str
    duration: float
    peak_angle: np.ndarray
    cutoff: float = 0.0
    timestep: float = 1 / 60


def desired_trajectory(
    n: int, steps: int, dt: float, amplitude: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sum-of-sines desired joint angles and their first two derivatives, each (steps, n).

    The sines are drawn for the absolute link angles (each bounded by
    `amplitude`, so the arm never nears the fall window) and differenced into
    joint angles.
    """
    t = np.arange(steps) * dt
    freq = 2 * np.pi * rng.uniform(0.2, 1.2, (3, n))
    phase = rng.uniform(0, 2 * np.pi, (3, n))
    weight = rng.uniform(0.5, 1.0, (3, n))
    amp = amplitude * weight / weight.sum(axis=0)  # sum of |A| <= amplitude
    arg = t[:, None, None] * freq[None] + phase[None]
    absolute = [(amp * np.sin(arg)).sum(axis=1), (amp * freq * np.cos(arg)).sum(axis=1),
                (-amp * freq**2 * np.sin(arg)).sum(axis=1)]
    rel = [np.diff(x, axis=1, prepend=0.0) for x in absolute]
    return rel[0], rel[1], rel[2]


def lowpass(x: np.ndarray, cutoff: float, dt: float) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass along axis 0 (scipy's filtfilt).

    Linear, so filtering both sides of tau = Y pi keeps the identity exact.
    """
    from scipy.signal import butter, filtfilt

    nyquist = 0.5 / dt
    if not 0 < cutoff < nyquist:
        raise ValueError(f"filter cutoff must be in (0, {nyquist}) Hz for timestep {dt} s, got {cutoff!r}")
    b, a = butter(4, cutoff / nyquist)
    return filtfilt(b, a, x, axis=0)


def run_excitation(
    params: ChainParams,
    *,
    config: ExcitationConfig | None = None,
    model: mujoco.MjModel | None = None,
    timestep: float = 1 / 60,
    integrator: str = "euler",
    rng: np.random.Generator | None = None,
    nominal: ChainParams | None = None,
) -> ExcitationData:
    """Run the excitation experiment on the plant and record it.

    Args:
        params: the true robot (only to build the plant when `model` is None).
        config: the excitation; None for the defaults.
        model: the plant; None to build it from `params`.
        timestep: plant timestep when `model` is None (s).
        integrator: plant integrator when `model` is None.
        rng: generator for the trajectory and the noise; None for seed 0.
        nominal: the tracker's model; None for the known lengths with the
            paper's default 1 kg rods. Far from the truth (masses off by a
            factor of several) the tracker can lose the arm.

    Raises:
        RuntimeError: if the arm leaves the fall window or the state is not
            finite (the tracker lost the arm).
    """
    cfg = config or ExcitationConfig()
    rng = np.random.default_rng(0) if rng is None else rng
    plant = load_model(params, timestep=timestep, integrator=integrator) if model is None else model
    n, dt = plant.nv, float(plant.opt.timestep)
    if nominal is None:
        nominal = ChainParams.make(n, lengths=params.lengths)
    if nominal.n != n:
        raise ValueError(f"nominal model has {nominal.n} links, the plant {n}")
    tracker = load_model(nominal, timestep=dt)
    dn = mujoco.MjData(tracker)
    d = mujoco.MjData(plant)
    qd, vd, ad = desired_trajectory(n, cfg.steps, dt, cfg.amplitude, rng)
    kp, kd = cfg.omega0**2, 2 * cfg.omega0
    d.qpos[:], d.qvel[:] = qd[0], vd[0]
    q = np.zeros((cfg.steps, n))
    v = np.zeros((cfg.steps, n))
    a = np.zeros((cfg.steps, n))
    tau = np.zeros((cfg.steps, n))
    for k in range(cfg.steps):
        # Computed torque on the nominal model: inverse dynamics of the commanded acceleration.
        dn.qpos[:], dn.qvel[:] = d.qpos, d.qvel
        dn.qacc[:] = ad[k] + kp * (qd[k] - d.qpos) + kd * (vd[k] - d.qvel)
        mujoco.mj_inverse(tracker, dn)
        d.ctrl[:] = dn.qfrc_inverse
        q[k], v[k], tau[k] = d.qpos, d.qvel, d.ctrl
        mujoco.mj_step(plant, d)
        # After mj_step, qacc is the acceleration computed at the sampled (pre-step) state.
        a[k] = d.qacc
        theta = np.cumsum(d.qpos)
        if not (np.all(np.isfinite(d.qvel)) and np.all(np.abs(theta) <= math.pi / 2)):
            raise RuntimeError(
                f"excitation lost the arm at step {k + 1}: absolute angles {theta.tolist()} rad; "
                f"lower amplitude ({cfg.amplitude}) or raise omega0 ({cfg.omega0})"
            )
    t = np.arange(cfg.steps) * dt
    peak = np.max(np.abs(q), axis=0)
    q_meas = q + cfg.angle_noise * rng.standard_normal(q.shape) if cfg.angle_noise > 0 else q
    v_meas = v + cfg.rate_noise * rng.standard_normal(v.shape) if cfg.rate_noise > 0 else v
    tau_meas = tau + cfg.torque_noise * rng.standard_normal(tau.shape) if cfg.torque_noise > 0 else tau
    common = {"duration": cfg.steps * dt, "peak_angle": peak, "cutoff": cfg.cutoff, "timestep": dt}
    if cfg.source == "differences":
        # Semi-implicit Euler: q_k = q_{k-1} + dt v_k and v_{k+1} = v_k + dt a_k, so the
        # backward difference is v_k and the central second difference is a_k, exactly.
        v_d = (q_meas[1:-1] - q_meas[:-2]) / dt
        a_d = (q_meas[2:] - 2 * q_meas[1:-1] + q_meas[:-2]) / dt**2
        return ExcitationData(t[1:-1], q_meas[1:-1], v_d, a_d, tau_meas[1:-1], "differences", **common)
    return ExcitationData(t, q_meas, v_meas, a, tau_meas, "simulator", **common)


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


def noise_from(objective: Any, name: str) -> float:
    """A noise level the objective's experiment declares (config or experiment attribute), else 0."""
    exp = getattr(objective, "experiment", None)
    for holder in (getattr(exp, "config", None), exp):
        v = getattr(holder, name, None)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
    return 0.0


class ExcitationStrategy(Strategy):
    """Identification from one excitation experiment, as a strategy: the shared accounting.

    Cost: 1 experiment (the excitation, `steps` plant steps, 83.3 s by
    default), plus 1 oscillation experiment with the estimated factors when
    the budget allows (`verify`), so the benchmark row has a measured value
    and fall flag like every other strategy. Falls count only the
    oscillation check (the tracked excitation never falls; if it would, it
    raises). Subclasses say how to identify (`identify_from`) and may add
    excitation options (`excitation_options`).

    Options (keyword, after the standard ones):
        angle_noise, rate_noise, torque_noise: std on recorded angles (rad),
            rates (rad/s) and torques (N m); None: what the objective's
            experiment declares, else 0.
        steps: excitation length in plant steps (default 5000).
        verify: run the oscillation check when budget >= 2 (default True).
    """

    def __init__(
        self,
        *,
        angle_noise: float | None = None,
        rate_noise: float | None = None,
        torque_noise: float | None = None,
        steps: int = 5000,
        verify: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.noise = {"angle_noise": angle_noise, "rate_noise": rate_noise, "torque_noise": torque_noise}
        self.steps = steps
        self.verify = bool(verify)
        self.estimate: Any = None
        self.data: ExcitationData | None = None
        # Validate the excitation options now, not after a run.
        ExcitationConfig(steps=steps, **self.excitation_options())

    def excitation_options(self) -> dict[str, Any]:
        """Extra `ExcitationConfig` fields of this identification."""
        return {}

    def identify_from(self, data: ExcitationData, objective: Any) -> Any:
        """An estimate with `.factors` from the excitation data."""
        raise NotImplementedError

    def ask(self) -> np.ndarray:
        raise RuntimeError(f"{self.name} runs its own excitation experiment; call optimize(objective)")

    def optimize(self, objective: Any, *, callback: Any = None) -> SearchResult:
        """Excite the objective's plant, identify, and (budget allowing) check the estimate once."""
        exp = objective.experiment
        if exp.n != self.n_links:
            raise ValueError(f"strategy built for {self.n_links} links, objective has {exp.n}")
        levels = {k: noise_from(objective, k) if v is None else v for k, v in self.noise.items()}
        cfg = ExcitationConfig(steps=self.steps, **levels, **self.excitation_options())
        self.data = run_excitation(exp.params, config=cfg, model=exp.model, rng=self.rng)
        if hasattr(objective, "experiments"):
            objective.experiments += 1  # the excitation run is one experiment
        self.estimate = self.identify_from(self.data, objective)
        f = self.estimate.factors
        # The excitation is one experiment; its "value" is not an oscillation measurement.
        self.history.append(Evaluation(f.copy(), math.inf, False))
        if self.verify and self.remaining > 0:
            x = np.clip(f, self.low, self.high)[None]
            values, fell = objective.evaluate_batch(x)
            self.history.append(Evaluation(x[0].copy(), float(values[0]), bool(fell[0])))
        if callback is not None:
            callback(self)
        return self.result

    def best_at(self, k: int) -> Evaluation | None:
        """The estimate once known (after the excitation, k >= 1); from k = 2 its oscillation check.

        The check carries the measured value and whether the arm fell with the
        estimate (a fallen estimate counts as no estimate in the benchmark).
        """
        if k < 1 or not self.history:
            return None
        return self.history[min(k, len(self.history)) - 1]

    @property
    def result(self) -> SearchResult:
        if self.estimate is None:
            return super().result
        falls = sum(e.fell for e in self.history)
        value = self.history[-1].value
        return SearchResult(self.estimate.factors.copy(), value, len(self.history), falls, list(self.history))


@register("least-squares")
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

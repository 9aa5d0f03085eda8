"""The excitation experiment of the identification baselines (docs/method.md section 7), on the MuJoCo plant.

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

"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from osc_env.chain.robot import ChainParams, load_model
from osc_env.core.checks import check_int, check_real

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
        check_int("steps", self.steps, low=20)
        for name in ("amplitude", "omega0"):
            check_real(name, getattr(self, name), low=0.0, low_open=True, constraint="a positive finite number")
        if not self.amplitude < math.pi / 2:
            raise ValueError(f"amplitude must stay below pi / 2 rad (the fall window), got {self.amplitude!r}")
        for name in ("angle_noise", "rate_noise", "torque_noise"):
            check_real(name, getattr(self, name), low=0.0, constraint="a non-negative finite number")
        if self.derivatives not in DERIVATIVES:
            raise ValueError(f"derivatives must be one of {DERIVATIVES}, got {self.derivatives!r}")
        if self.filter_hz is not None:
            check_real("filter_hz", self.filter_hz, low=0.0, constraint="None or a non-negative finite frequency (Hz)")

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
    absolute = [
        (amp * np.sin(arg)).sum(axis=1),
        (amp * freq * np.cos(arg)).sum(axis=1),
        (-amp * freq**2 * np.sin(arg)).sum(axis=1),
    ]
    rel = [np.diff(x, axis=1, prepend=0.0) for x in absolute]
    return rel[0], rel[1], rel[2]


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

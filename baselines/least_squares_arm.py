"""Classical least squares on a serial arm: one excitation trajectory, the arm's regressor (docs/method.md section 7).

The anchor `response-fit` on arms is measured against, on the same plant:

1. Excitation: a computed-torque tracker (the plant's own inverse dynamics,
   MuJoCo's `qfrc_bias` and `mj_fullM`, gains for a bandwidth `omega0`)
   follows a sum of three sines per joint about the upright pose (amplitude
   `amplitude` rad in all, periods 4-20 s, phases from the seeded
   generator), `steps` steps. Recorded: the angles, rates and applied torques,
   with the objective's sensor and torque noise levels as Gaussian noise on
   the records (the tracker itself sees the true state).
2. Regressor: per body b, the torque its nominal parameters pi_b (the env's
   model: factors relative to it, as the chain baseline's) would need,
   Y_b(q, v, a) pi_b, Pinocchio's joint-torque regressor
   (`search.response.arm_rows`); accelerations are differenced rates
   (exact for MuJoCo's Euler step without noise), the armature is the
   nominal's (the experiment's `nominal` model if it has one, else its
   own). The recorded torque is then tau = sum_b f_b Y_b pi_b + A a:
   linear least squares in the n factors. With noise on, both sides pass the
   same zero-phase low-pass (`baselines.records.lowpass`, 2 Hz).
3. A body whose column vanishes (nothing of it is excited) is NaN.

Cost: 1 experiment (the excitation), plus 1 oscillation experiment at the
estimate when the budget allows (its value and fall are the row's), as
`baselines.least_squares.ExcitationStrategy`.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np

from baselines.records import ExcitationIdentifier, lowpass
from search.base import SearchResult
from search.response.arm_rows import RowBuilder, kinematics_of, true_parameters


def excite(exp: Any, rng: np.random.Generator, *, steps: int, amplitude: float, omega0: float) -> dict[str, np.ndarray]:
    """Run the tracked excitation on the arm experiment's plant: true q, v (steps + 1, n) and torques (steps, n)."""
    m = exp.model
    n = m.nv
    d = mujoco.MjData(m)
    h = float(m.opt.timestep)
    periods = rng.uniform(4.0, 20.0, (3, n))
    phases = rng.uniform(0, 2 * math.pi, (3, n))
    w = 2 * math.pi / periods
    amp = amplitude / 3.0

    def desired(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        arg = w * t + phases
        return (
            exp.arm.pose.qpos + amp * np.sum(np.sin(arg) - np.sin(phases), axis=0),
            amp * np.sum(w * np.cos(arg), axis=0),
            -amp * np.sum(w * w * np.sin(arg), axis=0),
        )

    d.qpos[:], d.qvel[:] = desired(0.0)[0], desired(0.0)[1]
    q, v, tau = np.zeros((steps + 1, n)), np.zeros((steps + 1, n)), np.zeros((steps, n))
    full = np.zeros((n, n))
    kp, kd = omega0**2, 2 * omega0
    for k in range(steps):
        q[k], v[k] = d.qpos, d.qvel
        mujoco.mj_forward(m, d)
        qd, vd, ad = desired(k * h)
        mujoco.mj_fullM(m, d, full)
        tau[k] = full @ (ad + kd * (vd - d.qvel) + kp * (qd - d.qpos)) + d.qfrc_bias
        d.qfrc_applied[:] = tau[k]
        mujoco.mj_step(m, d)
    q[steps], v[steps] = d.qpos, d.qvel
    if not np.all(np.isfinite(q)):
        raise RuntimeError("the excitation diverged")
    return {"q": q, "v": v, "tau": tau}


class ArmLeastSquares(ExcitationIdentifier):
    """`least-squares` on a serial arm (an arm's space is handed here by `LeastSquaresStrategy`).

    Options (keyword): those of `baselines.records.ExcitationIdentifier`
    (angle_noise, rate_noise, torque_noise, steps, verify), amplitude (0.6
    rad), omega0 (8 rad/s), filter_hz (None: 2 Hz with noise on, else none);
    the chain's consistent, derivatives and solver are accepted and have no
    meaning here.
    """

    name = "least-squares"  # the registry's name: the arm variant `LeastSquaresStrategy` hands an arm to

    def __init__(
        self,
        *,
        amplitude: float = 0.6,
        omega0: float = 8.0,
        filter_hz: float | None = None,
        consistent: bool = True,
        derivatives: str = "auto",
        solver: str | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        del consistent, derivatives, solver  # the chain's solve options
        self.amplitude, self.omega0, self.filter_hz = float(amplitude), float(omega0), filter_hz
        self.factors: np.ndarray | None = None

    def identify(self, objective: Any) -> SearchResult:
        """Excite, fit the factors by least squares, and (budget allowing) check the estimate once."""
        exp = objective.experiment
        levels = self.noise_levels(objective)
        data = excite(exp, self.rng, steps=self.steps, amplitude=self.amplitude, omega0=self.omega0)
        objective.experiments += 1  # the excitation is one experiment on the plant
        q = data["q"] + levels["angle_noise"] * self.rng.standard_normal(data["q"].shape)
        v = data["v"] + levels["rate_noise"] * self.rng.standard_normal(data["v"].shape)
        tau = data["tau"] + levels["torque_noise"] * self.rng.standard_normal(data["tau"].shape)
        builder = RowBuilder(kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos))
        h = float(exp.model.opt.timestep)
        n = len(exp.arm.body_ids)
        # The factors' unit: the experiment's `nominal` model if it has one (a plant shifted from its
        # nominal), else its own model (the env's factors are relative to it).
        reference = getattr(exp, "nominal", exp.model)
        nominal = true_parameters(reference, exp.arm.body_ids)
        cols = np.zeros((self.steps, n, n))
        for k in range(self.steps):
            y = builder.regressor(q[k], v[k], (v[k + 1] - v[k]) / h)
            cols[k] = (y * nominal).reshape(n, n, 10).sum(axis=2)
        rhs = tau - ((v[1:] - v[:-1]) / h) * reference.dof_armature
        cutoff = self.filter_hz if self.filter_hz is not None else (2.0 if any(levels.values()) else 0.0)
        if cutoff > 0:
            cols, rhs = lowpass(cols, cutoff, h), lowpass(rhs, cutoff, h)
            edge = int(2 / (cutoff * h))
            cols, rhs = cols[edge:-edge], rhs[edge:-edge]
        x, y = cols.reshape(-1, n), rhs.reshape(-1)
        seen = np.linalg.norm(x, axis=0) > 1e-9 * np.linalg.norm(x, axis=0).max()
        f = np.full(n, np.nan)
        f[seen] = np.linalg.lstsq(x[:, seen], y, rcond=None)[0]
        self.factors = f
        return self.tell_estimate(objective, f, np.clip(np.where(np.isfinite(f), f, 1.0), self.low, self.high))

    def estimated_factors(self) -> np.ndarray | None:
        return self.factors

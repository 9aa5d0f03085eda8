"""One natural-oscillation experiment on the MuJoCo plant (docs/method.md section 4).

1. Reset upright at rest; 2. push (an initial joint-velocity vector);
3. every step send the compensation computed from the current state
   (zero-order hold) and step the plant; 4. stop at a fall (an absolute link
   angle outside the window, or a non-finite state); 5. measure each joint.

`Experiment` is the chain's plant of the experiment protocol
(`osc_env.plant.protocol.PlantExperiment`) and runs without gymnasium: `run`
for one factor vector (a plain MjData loop on Python floats, the fastest path
for one), `run_batch` for many on `mujoco.batch.Batch` (see
`osc_env.chain.batch`), or both on `osc_env.chain.compiled` with
`engine="compiled"`. Both return `ExperimentResult`s that agree to the bit for
the same inputs.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from osc_env.chain.batch import FALL_REASONS, NONFINITE, WINDOW, drift, run_checked
from osc_env.chain.dynamics import Lumped, scalar_compensator, scaled_terms
from osc_env.chain.robot import ChainParams, load_model
from osc_env.core.checks import as_finite_array
from osc_env.core.space import FactorSpace
from osc_env.plant.config import DEFAULT_PUSH, ExperimentConfig, check_seed
from osc_env.plant.measure import check_horizon_resolves, check_resolved
from osc_env.plant.protocol import FACTOR_HIGH, PlantExperiment, check_integrable, unused_stages
from osc_env.plant.result import ExperimentResult, make_result, quiet_mujoco

__all__ = ["DEFAULT_PUSH", "Experiment", "ExperimentConfig", "ExperimentResult", "check_seed", "quiet_mujoco"]


class Experiment(PlantExperiment):
    """The planar chain, its closed-form model and the experiment rules, built once.

    Args:
        params: the true robot.
        config: clock and fall rule.
        push: default initial joint velocities, (n,); None for joint 1 at
            0.01 rad/s.
    """

    def __init__(
        self,
        params: ChainParams,
        config: ExperimentConfig | None = None,
        *,
        push: Sequence[float] | np.ndarray | None = None,
    ) -> None:
        self.params = params
        self.config = config or ExperimentConfig()
        self.n = params.n
        c = self.config
        if c.substeps != 1:
            raise ValueError(f"substeps is for the arm envs; the planar chain steps once per reading, got {c.substeps}")
        self.model = load_model(params, **c.model_options())
        self.model.opt.disableflags |= unused_stages(
            damping=c.uniform("damping"),
            frictionloss=c.uniform("frictionloss"),
            clamp=c.torque_limit is not None,
            limits=False,
            constraints=False,
        )
        self.lumped = Lumped.of(params, g=-float(self.model.opt.gravity[2]))
        top = np.r_[np.full(self.n, FACTOR_HIGH), np.ones(self.n - 1)]
        check_integrable(float(self.lumped.linear_frequencies(top).max()), c.timestep, c.integrator)
        if push is None:
            push = np.zeros(self.n)
            push[0] = DEFAULT_PUSH
        self.push = self.check_push(push)
        self.data = mujoco.MjData(self.model)
        if self.config.engine == "compiled":
            from osc_env.chain import compiled

            compiled.check_reproducible(self)  # a chain it cannot follow is refused here, before any run

    def check_horizon(self) -> None:
        """A ValueError when no gravity factor, even at 2, gives a quarter period over the horizon: every factor
        then reads as the optimum (`osc_env.plant.measure.check_horizon_resolves`, the arm's check). The chain
        env calls it; the plant alone runs any clock (tests of fall reasons use a 5 microsecond one)."""
        c, n = self.config, self.n
        reach = max(
            float(self.lumped.linear_frequencies(np.r_[np.eye(n)[a] + 1.0, np.ones(n - 1)]).max()) for a in range(n)
        )
        check_horizon_resolves(reach, c.steps * c.timestep, c.timestep)

    def with_engine(self, engine: str) -> Experiment:
        """The same experiment (robot, config, default push) on `engine` ("mujoco" or "compiled"): to compare them."""
        return Experiment(self.params, dataclasses.replace(self.config, engine=engine), push=self.push)

    @property
    def space(self) -> FactorSpace:
        """The factor space: 2n - 1 factors of a planar n-link chain."""
        return FactorSpace.for_chain(self.n)

    def linear_frequencies(self, factors: Sequence[float] | np.ndarray) -> np.ndarray:
        """Linear-theory modal frequencies (rad/s) about upright for the factors (`Lumped.linear_frequencies`)."""
        return self.lumped.linear_frequencies(factors)

    def process_noise(self, factors: np.ndarray) -> np.ndarray:
        """(1, N) each experiment's process noise on the rates, for the meter's rate band (`ExperimentConfig.bands`).

        The largest joint's standard deviation of one step's rate change from noisy torques: the torque noise,
        and the angle noise through the compensation (`Lumped.rate_jitter` at the (N, 2n - 1) `factors`). The
        arm's meter has one band per joint (`osc_env.plant.measure.rate_band`); the chain's engines keep one
        per experiment, so it takes the largest. Without torque and angle noise it is 0: the bands are the
        reading noise's, to the bit. Why: docs/method.md section 4.
        """
        c = self.config
        jitter = self.lumped.rate_jitter(
            factors, angle_noise=c.angle_noise, torque_noise=c.torque_noise, timestep=c.timestep
        )
        return jitter.max(axis=1)[None, :]

    def true_params(self) -> dict[str, Any]:
        """The true robot (`ChainParams.as_dict`)."""
        return self.params.as_dict()

    def tip_impulse_push(self, impulse_xz: Sequence[float]) -> np.ndarray:
        """Joint velocities produced by an impulse (N s) at the tip, upright at rest.

        qdot = M^-1 J^T p with the tip's translational Jacobian J at q = 0.
        """
        try:
            p = as_finite_array("impulse_xz", impulse_xz, (2,))
        except ValueError as exc:
            raise ValueError(f"impulse_xz must be 2 finite numbers (x, z), got {impulse_xz!r}") from exc
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)
        jacp = np.zeros((3, self.model.nv))
        tip = d.xpos[self.n] + d.xmat[self.n].reshape(3, 3) @ np.array([0.0, 0.0, self.params.lengths[-1]])
        mujoco.mj_jac(self.model, d, jacp, None, tip, self.n)
        gen = jacp[[0, 2]].T @ p
        qdot = np.zeros(self.model.nv)
        mujoco.mj_solveM(self.model, d, qdot.reshape(1, -1), gen.reshape(1, -1))
        return check_resolved(qdot, self.config.timestep, what=f"tip_impulse {p.tolist()} gives the push")

    def run_one(self, factors: np.ndarray, push: np.ndarray, seed: int | None, record: bool) -> ExperimentResult:
        """One experiment on checked inputs (see `PlantExperiment.run`): a plain MjData loop on Python floats, the
        fastest path for one, or the compiled engine with `engine="compiled"`."""
        if self.config.engine == "compiled":
            from osc_env.chain import compiled

            return compiled.run_checked(self, factors[None], push[None], [seed], record, 1)[0]
        f, p = factors, push
        cfg, n, m, d = self.config, self.n, self.model, self.data
        steps, window = cfg.steps, cfg.fall_window
        sq, sv = cfg.angle_noise, cfg.rate_noise
        # Reading k (k = 0 .. steps) uses noise row k, drawn in one go; the
        # batch draws the same stream chunk by chunk.
        z = np.random.default_rng(seed).standard_normal((steps + 1, 2, n)) if cfg.sensor_noisy else None
        # Torque noise of step k is row k - 1 of its own stream, scaled in numpy as the batch does.
        zt = None
        if cfg.torque_noise > 0:
            assert seed is not None  # check_seed requires one when noise is on
            zt = (cfg.torque_noise * np.random.default_rng([seed, 1]).standard_normal((steps, n))).tolist()
        mujoco.mj_resetData(m, d)
        d.qvel[:] = p
        torque = scalar_compensator(n)(*scaled_terms(self.lumped, f))
        q, v = [0.0] * n, p.tolist()
        if z is not None:
            q = [x + sq * e for x, e in zip(q, z[0, 0].tolist())]  # noqa: B905
            v = [x + sv * e for x, e in zip(v, z[0, 1].tolist())]  # noqa: B905
        q_log, v_log = [q], [v]  # readings 0 .. last, as Python lists: cheaper than array rows
        pending: deque[Sequence[float]] = deque([(0.0,) * n] * cfg.delay)
        fall_step, reason = None, 0
        h = m.opt.timestep
        exits, speeds = drift(p[None], h, window, steps)
        exit_k, speed = float(exits[0]), speeds[0].tolist()
        # Locals, not attribute look-ups, in the hot loop.
        isfinite, mj_step = math.isfinite, mujoco.mj_step
        qpos, qvel, ctrl, delay = d.qpos, d.qvel, d.ctrl, cfg.delay
        with quiet_mujoco() as warned:
            for k in range(1, steps + 1):
                tau: Sequence[float] = torque(q, v)
                if delay:
                    pending.append(tau)
                    tau = pending.popleft()
                if zt is not None:
                    tau = [t + e for t, e in zip(tau, zt[k - 1])]  # noqa: B905
                ctrl[:] = tau
                mj_step(m, d)
                q = qpos.tolist()
                v = qvel.tolist()
                # The fall rule on the true state: an absolute angle outside
                # the window (NaN included), non-finite rates, or a warning.
                th = 0.0
                inside = True
                for qk in q:
                    th = th + qk
                    inside = inside and abs(th) <= window
                if not inside and k >= exit_k:  # past the push's own drift out of the window: take it off
                    th, inside, kh = 0.0, True, k * h
                    for qk, sk in zip(q, speed):  # noqa: B905
                        th = th + qk
                        inside = inside and abs(th - kh * sk) <= window
                bad = bool(warned) or not isfinite(sum(v))
                if bad or not inside:
                    fall_step, reason = k, NONFINITE if bad else WINDOW
                    break
                if z is not None:
                    q = [x + sq * e for x, e in zip(q, z[k, 0].tolist())]  # noqa: B905
                    v = [x + sv * e for x, e in zip(v, z[k, 1].tolist())]  # noqa: B905
                q_log.append(q)
                v_log.append(v)
        qs = np.zeros((steps + 1, n))
        vs = np.zeros((steps + 1, n))
        qs[: len(q_log)] = q_log
        vs[: len(v_log)] = v_log
        return self._result(f, p, qs, vs, fall_step, record, FALL_REASONS[reason])

    def _result(
        self,
        f: np.ndarray,
        p: np.ndarray,
        qs: np.ndarray,
        vs: np.ndarray,
        fall_step: int | None,
        record: bool,
        reason: str | None,
    ) -> ExperimentResult:
        steps = self.config.steps
        last = steps if fall_step is None else fall_step - 1  # last sample measured
        meter = self.config.meter(qs[0, :, None], vs[0, :, None], p[:, None], process=self.process_noise(f))
        valid = np.zeros((steps, 1), dtype=bool)
        valid[:last] = True
        meter.update(qs[1:, :, None], vs[1:, :, None], 1, valid)
        tq, tv = (qs[: last + 1], vs[: last + 1]) if record else (None, None)
        return make_result(meter.results(), 0, f, p, fall_step, steps, tq, tv, fall_reason=reason)

    def run_checked(
        self, factors: np.ndarray, pushes: np.ndarray, seeds: list[int | None], record: bool, nthread: int | None
    ) -> list[ExperimentResult]:
        """N experiments on `mujoco.batch.Batch` (`osc_env.chain.batch`), or with `config.engine == "compiled"` on
        `osc_env.chain.compiled` (nthread: its threads; None for all from `compiled.PARALLEL_FROM` simulations up)."""
        if self.config.engine == "compiled":
            from osc_env.chain import compiled

            return compiled.run_checked(self, factors, pushes, seeds, record, nthread)
        return run_checked(self, factors, pushes, seeds, record, nthread)

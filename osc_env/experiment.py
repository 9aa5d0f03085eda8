"""One natural-oscillation experiment on the MuJoCo plant (METHOD.md section 4).

1. Reset upright at rest; 2. push (an initial joint-velocity vector);
3. every step send the compensation computed from the current state
   (zero-order hold) and step the plant; 4. stop at a fall (an absolute link
   angle outside the window, or a non-finite state); 5. measure each joint.

`Experiment` runs without gymnasium: `run` for one factor vector (a plain
MjData loop on Python floats, the fastest path for one), `run_batch` for many
on `mujoco.batch.Batch` (see `osc_env.batch`). Both return `ExperimentResult`
records that agree to the bit for the same inputs.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field

import mujoco
import numpy as np

from osc_env.checks import is_integer
from osc_env.dynamics import Lumped, check_factors, n_factors, scalar_compensator, scaled_terms
from osc_env.measure import Meter
from osc_env.robot import INTEGRATORS, ChainParams, load_model, unused_stages

DEFAULT_PUSH = 0.01  # rad/s on joint 1, the push METHOD.md section 6 found resolves every cliff


def _check_real(name: str, value: object, *, low: float = 0.0, allow_low: bool = True, unit: str = "") -> float:
    """A finite real number >= low (or > low), or a ValueError naming it."""
    ok = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
    if ok:
        v = float(value)
        ok = math.isfinite(v) and (v >= low if allow_low else v > low)
    if not ok:
        bound = f">= {low:g}" if allow_low else f"> {low:g}"
        raise ValueError(f"{name} must be a finite number {bound}{unit}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class ExperimentConfig:
    """Experiment clock, rules and realism options (all realism off by default).

    Attributes:
        timestep: seconds per step (default 1/60).
        steps: steps per experiment (default 5000, the paper's horizon, ~83 s).
        integrator: 'euler' (semi-implicit, default), 'rk4', 'implicit',
            'implicitfast'. RK4 with a held torque injects energy
            (METHOD.md section 8).
        fall_window: the arm has fallen when any absolute link angle leaves
            [-fall_window, fall_window] (rad, default pi / 2, at most pi).
            The rule reads the true state, not the noisy sensors.
        damping: viscous joint damping (N m s / rad), MuJoCo `damping`.
        frictionloss: Coulomb joint friction (N m), MuJoCo `frictionloss`.
        torque_limit: motor torque limit (N m), or None for unlimited.
        angle_noise: standard deviation of Gaussian noise on every joint-angle
            reading (rad). The controller and the measurement see the
            readings; needs a seed per experiment.
        rate_noise: the same on joint-rate readings (rad/s).
        torque_noise: standard deviation of Gaussian noise added to every
            applied joint torque (N m): actuator noise. Drawn from its own
            stream of the same seed; the excitation baselines record it as
            torque-sensor noise.
        delay: control delay in steps: the torque sent at step k is computed
            from the readings k - delay steps earlier (zero before that, the
            compensation of the arm held upright at rest).
        hysteresis: the measurement counts a zero crossing of a reading only
            once it has left a band of this many noise standard deviations
            (`osc_env.measure`); no band without noise.
    """

    timestep: float = 1 / 60
    steps: int = 5000
    integrator: str = "euler"
    fall_window: float = math.pi / 2
    damping: float = 0.0
    frictionloss: float = 0.0
    torque_limit: float | None = None
    angle_noise: float = 0.0
    rate_noise: float = 0.0
    torque_noise: float = 0.0
    delay: int = 0
    hysteresis: float = 3.0

    def __post_init__(self) -> None:
        _check_real("timestep", self.timestep, allow_low=False, unit=" s")
        if not is_integer(self.steps, 1):
            raise ValueError(f"steps must be an integer >= 1, got {self.steps!r}")
        if not isinstance(self.integrator, str) or self.integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator {self.integrator!r}; choose one of {sorted(INTEGRATORS)}")
        w = self.fall_window
        if not isinstance(w, (int, float)) or isinstance(w, bool) or not (math.isfinite(w) and 0 < w <= math.pi):
            raise ValueError(f"fall_window must be in (0, pi] rad, got {w!r}")
        _check_real("damping", self.damping, unit=" N m s/rad")
        _check_real("frictionloss", self.frictionloss, unit=" N m")
        if self.torque_limit is not None:
            _check_real("torque_limit", self.torque_limit, allow_low=False, unit=" N m (or None)")
        _check_real("angle_noise", self.angle_noise, unit=" rad")
        _check_real("rate_noise", self.rate_noise, unit=" rad/s")
        _check_real("torque_noise", self.torque_noise, unit=" N m")
        if not is_integer(self.delay, 0):
            raise ValueError(f"delay must be an integer >= 0 steps, got {self.delay!r}")
        _check_real("hysteresis", self.hysteresis, unit=" noise standard deviations")

    @property
    def sensor_noisy(self) -> bool:
        return self.angle_noise > 0 or self.rate_noise > 0

    @property
    def noisy(self) -> bool:
        """Any noise on: each experiment then needs a seed."""
        return self.sensor_noisy or self.torque_noise > 0

    def meter(self, q0: np.ndarray, qdot0: np.ndarray) -> Meter:
        """A `Meter` for readings starting at (q0, qdot0), (n, N) each, with this config's bands."""
        return Meter(
            q0,
            qdot0,
            self.timestep,
            band_q=self.hysteresis * self.angle_noise,
            band_v=self.hysteresis * self.rate_noise,
        )

    def stage_options(self) -> dict[str, float | None]:
        """The options `robot.unused_stages` reads."""
        return {"damping": self.damping, "frictionloss": self.frictionloss, "torque_limit": self.torque_limit}

    def model_options(self) -> dict[str, float | str | None]:
        """The options of `make_model` this config sets."""
        return {
            "timestep": self.timestep,
            "integrator": self.integrator,
            "damping": self.damping,
            "frictionloss": self.frictionloss,
            "torque_limit": self.torque_limit,
        }


@contextmanager
def quiet_mujoco() -> Iterator[list[str]]:
    """Collect MuJoCo's warnings instead of printing them (and writing MUJOCO_LOG.TXT).

    Yields the list the warnings are appended to; the previous handler is
    restored on exit. The engines classify a warned simulation as fallen.
    """
    caught: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(caught.append)
    try:
        yield caught
    finally:
        mujoco.set_mju_user_warning(previous)


def check_seed(seed: object, noisy: bool) -> int | None:
    """A noise seed: a non-negative integer, required when sensor noise is on."""
    if seed is None:
        if noisy:
            raise ValueError("noise is on (angle_noise, rate_noise or torque_noise > 0): give a seed for the noise")
        return None
    if not is_integer(seed, 0):
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


@dataclass(frozen=True)
class ExperimentResult:
    """What one experiment measured. Per-joint arrays are (n,).

    Attributes:
        factors: (2n - 1,) the mass factors used.
        push: (n,) the initial joint velocities (rad/s).
        periods: half the number of sign changes of each joint angle, the
            paper's count of oscillation periods within the horizon.
        frequency: per-joint frequency (rad/s) from quarter-period events,
            finer than whole periods; 0.0 if no event was seen.
        below_one_period: True where fewer than one full period was seen, so
            `frequency` rests on a fraction of a period.
        amplitude: per-joint peak |q| (rad).
        fell: whether the arm left the fall window or the state went
            non-finite.
        fall_step: the step (1-based) at which it fell, or None.
        steps_run: steps simulated (`fall_step` if it fell, else all steps);
            the measurement uses the samples before the fall.
        qpos: (steps_run + 1, n) joint-angle readings from t = 0 (with sensor
            noise when it is on), if recorded.
        qvel: (steps_run + 1, n) joint-rate readings, if recorded.
    """

    factors: np.ndarray
    push: np.ndarray
    periods: np.ndarray
    frequency: np.ndarray
    below_one_period: np.ndarray
    amplitude: np.ndarray
    fell: bool
    fall_step: int | None
    steps_run: int
    qpos: np.ndarray | None = field(default=None, repr=False)
    qvel: np.ndarray | None = field(default=None, repr=False)

    def same_measurement(self, other: ExperimentResult) -> bool:
        """Bitwise equality of everything measured (trajectories aside)."""
        arrays = ("factors", "push", "periods", "frequency", "below_one_period", "amplitude")
        return (
            all(np.array_equal(getattr(self, a), getattr(other, a)) for a in arrays)
            and (self.fell, self.fall_step, self.steps_run) == (other.fell, other.fall_step, other.steps_run)
        )


class Experiment:
    """The plant, its closed-form model and the experiment rules, built once.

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
        self.model = load_model(params, **self.config.model_options())
        self.model.opt.disableflags |= unused_stages(**self.config.stage_options())
        self.lumped = Lumped.of(params, g=-float(self.model.opt.gravity[2]))
        if push is None:
            push = np.zeros(self.n)
            push[0] = DEFAULT_PUSH
        self.push = self.check_push(push)
        self.data = mujoco.MjData(self.model)

    @property
    def n_factors(self) -> int:
        return n_factors(self.n)

    def check_push(self, push: Sequence[float] | np.ndarray) -> np.ndarray:
        """A push as a finite (n,) array of joint velocities, or a ValueError."""
        try:
            p = np.asarray(push, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"push must be {self.n} joint velocities (rad/s), got {push!r}") from exc
        if p.shape != (self.n,):
            raise ValueError(f"push must have shape ({self.n},) (one rate per joint), got shape {p.shape}")
        if not np.all(np.isfinite(p)):
            raise ValueError(f"push must be finite, got {p.tolist()}")
        return p

    def tip_impulse_push(self, impulse_xz: Sequence[float]) -> np.ndarray:
        """Joint velocities produced by an impulse (N s) at the tip, upright at rest.

        qdot = M^-1 J^T p with the tip's translational Jacobian J at q = 0.
        """
        p = np.asarray(impulse_xz, dtype=float)
        if p.shape != (2,) or not np.all(np.isfinite(p)):
            raise ValueError(f"impulse_xz must be 2 finite numbers (x, z), got {impulse_xz!r}")
        d = mujoco.MjData(self.model)
        mujoco.mj_forward(self.model, d)
        jacp = np.zeros((3, self.model.nv))
        tip = d.xpos[self.n] + d.xmat[self.n].reshape(3, 3) @ np.array([0.0, 0.0, self.params.lengths[-1]])
        mujoco.mj_jac(self.model, d, jacp, None, tip, self.n)
        gen = jacp[[0, 2]].T @ p
        qdot = np.zeros(self.model.nv)
        mujoco.mj_solveM(self.model, d, qdot.reshape(1, -1), gen.reshape(1, -1))
        return qdot

    def run(
        self,
        factors: Sequence[float] | np.ndarray,
        *,
        push: Sequence[float] | np.ndarray | None = None,
        seed: int | None = None,
        record: bool = False,
    ) -> ExperimentResult:
        """Run one experiment.

        Args:
            factors: (2n - 1,) mass factors `[f_g1..f_gn, f_c2..f_cn]`.
            push: (n,) initial joint velocities; None for the default.
            seed: seed of the sensor and actuator noise (required when noise is on).
            record: keep the `qpos` and `qvel` readings in the result.
        """
        f = check_factors(factors, self.n)
        p = self.push if push is None else self.check_push(push)
        cfg, n, m, d = self.config, self.n, self.model, self.data
        seed = check_seed(seed, cfg.noisy)
        steps, window = cfg.steps, cfg.fall_window
        sq, sv = cfg.angle_noise, cfg.rate_noise
        # Reading k (k = 0 .. steps) uses noise row k, drawn in one go; the
        # batch draws the same stream chunk by chunk.
        z = np.random.default_rng(seed).standard_normal((steps + 1, 2, n)) if cfg.sensor_noisy else None
        # Torque noise of step k is row k - 1 of its own stream, scaled in numpy as the batch does.
        zt = None
        if cfg.torque_noise > 0:
            zt = (cfg.torque_noise * np.random.default_rng([seed, 1]).standard_normal((steps, n))).tolist()
        mujoco.mj_resetData(m, d)
        d.qvel[:] = p
        torque = scalar_compensator(n)(*scaled_terms(self.lumped, f))
        q, v = [0.0] * n, p.tolist()
        if z is not None:
            q = [x + sq * e for x, e in zip(q, z[0, 0].tolist())]  # noqa: B905
            v = [x + sv * e for x, e in zip(v, z[0, 1].tolist())]  # noqa: B905
        q_log, v_log = [q], [v]  # readings 0 .. last, as Python lists: cheaper than array rows
        pending = deque([(0.0,) * n] * cfg.delay)
        fall_step = None
        # Locals, not attribute look-ups, in the hot loop.
        isfinite, mj_step = math.isfinite, mujoco.mj_step
        qpos, qvel, ctrl, delay = d.qpos, d.qvel, d.ctrl, cfg.delay
        with quiet_mujoco() as warned:
            for k in range(1, steps + 1):
                tau = torque(q, v)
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
                if warned or not inside or not isfinite(sum(v)):
                    fall_step = k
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
        return self._result(f, p, qs, vs, fall_step, record)

    def _result(
        self,
        f: np.ndarray,
        p: np.ndarray,
        qs: np.ndarray,
        vs: np.ndarray,
        fall_step: int | None,
        record: bool,
    ) -> ExperimentResult:
        steps = self.config.steps
        last = steps if fall_step is None else fall_step - 1  # last sample measured
        meter = self.config.meter(qs[0, :, None], vs[0, :, None])
        valid = np.zeros((steps, 1), dtype=bool)
        valid[:last] = True
        meter.update(qs[1:, :, None], vs[1:, :, None], 1, valid)
        traj = (qs[: last + 1], vs[: last + 1]) if record else (None, None)
        return make_result(meter.results(), 0, f, p, fall_step, steps, *traj)

    def run_batch(
        self,
        factors: np.ndarray,
        *,
        pushes: np.ndarray | None = None,
        seeds: Sequence[int] | np.ndarray | None = None,
        record: bool = False,
        nthread: int | None = None,
    ) -> list[ExperimentResult]:
        """Run N experiments at once on `mujoco.batch.Batch`.

        Args:
            factors: (N, 2n - 1) one factor vector per experiment.
            pushes: (N, n) initial joint velocities, (n,) for all, or None for
                the default push.
            seeds: (N,) noise seeds, one per experiment (required when noise
                is on).
            record: keep trajectories (memory grows with N * steps).
            nthread: threads for the batch; None for all CPUs.

        Returns:
            N results, equal to the bit to `run` on the same inputs.
        """
        from osc_env.batch import run_batch

        return run_batch(self, factors, pushes=pushes, seeds=seeds, record=record, nthread=nthread)


def make_result(
    measured: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    i: int,
    f: np.ndarray,
    p: np.ndarray,
    fall_step: int | None,
    steps: int,
    qpos: np.ndarray | None,
    qvel: np.ndarray | None,
) -> ExperimentResult:
    """Experiment i's record from `Meter.results()` of its batch."""
    periods, freq, below, amp = measured
    return ExperimentResult(
        factors=f.copy(),
        push=p.copy(),
        periods=periods[i],
        frequency=freq[i],
        below_one_period=below[i],
        amplitude=amp[i],
        fell=fall_step is not None,
        fall_step=fall_step,
        steps_run=steps if fall_step is None else fall_step,
        qpos=qpos,
        qvel=qvel,
    )

"""One natural-oscillation experiment on a serial arm (docs/method.md sections 4 and 10), batched.

1. Reset at the upright pose q*, at rest; 2. push (initial joint velocities,
   default 0.01 rad/s on the first joint that gravity loads);
3. every step apply the estimate model's bias (gravity and
   Coriolis/centrifugal, `osc_env.arm.kernels.compensate`) computed from the current
   state, zero-order hold, as `qfrc_applied`, and step the plant;
4. stop at a fall (below); 5. measure each joint's q - q* with
   `osc_env.plant.measure.Meter`, as the planar experiment does.

Every experiment runs on `mujoco.batch.Batch` (persistent, stepping to the
velocity stage so that the kinematics `compensate` reads come with the step);
N experiments with different factors cost one batch step and one compiled
pass per step. The model's actuators are switched off (the `actuation`
disable flag): the compensation is the only input, so at f = 1 the applied
force equals `qfrc_bias` to the bit, the acceleration is exactly zero and the
pushed arm drifts at the push's speed.

The fall rule, for 3D arms: joints that gravity does not load drift whenever
f != 1, and even at f = 1 the push carries the arm along, so angles cannot
tell a fall. The rule reads the potential energy of the moving bodies:

    drop(q) = (V(q*) - V(q)) / V_lever,   V_lever = g sum_b m_b max(z_b(q*) - z_p, 0)

with z_p the height of the pivot (the first joint gravity loads). For an
arm tipped rigidly by an angle a about a horizontal pivot, drop = 1 - cos a,
so `fall_window` keeps the planar meaning: the arm has fallen once it has
lost the potential energy of tipping as a whole by more than the window
(default 90 degrees: its mass centre down to the pivot's height). The
neutral drift of the push tips it by at most push x horizon (0.83 rad,
drop 0.33 at the defaults), inside the window; a true fall grows
exponentially and crosses it within seconds (measured, see README).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import mujoco
import numpy as np
from mujoco.batch import Batch
from numba import njit

from osc_env.arm.build import load_mjcf
from osc_env.arm.kernels import compensate
from osc_env.arm.model import ArmModel
from osc_env.chain.robot import INTEGRATORS
from osc_env.core.checks import is_integer
from osc_env.core.space import FactorSpace
from osc_env.plant.config import DEFAULT_PUSH, ExperimentConfig
from osc_env.plant.result import ExperimentResult, make_results, quiet_mujoco

CHUNK = 256  # steps per measurement chunk
#: A joint whose |q - q*| never exceeds this (rad) did not move measurably: frequency 0, no periods.
STILL = 1e-9
FACTOR_LOW = 0.5
#: Below this many simulations one thread beats all CPUs: the hand-off to the pool every step costs more than it
#: saves. Measured on a quiet 2-core machine (UR5e, 5000 steps): N = 64 ran 43.9 exp/s on one thread and 64.5 on
#: two, N = 256 33.4 and 52.3; under a load of 5-10 the order reverses (N = 64: 49 and 32), so the threshold
#: follows the quiet figures, as the planar engine's does.
SINGLE_THREAD_BELOW = 32
FACTOR_HIGH = 2.5


def _unsupported(config: ExperimentConfig) -> None:
    if config.noisy or config.delay or config.torque_limit is not None:
        raise ValueError(
            "the arm experiment has no sensor/torque noise, delay or torque limit yet; got "
            f"angle_noise={config.angle_noise}, rate_noise={config.rate_noise}, torque_noise={config.torque_noise}, "
            f"delay={config.delay}, torque_limit={config.torque_limit}"
        )


def _unused_stages(model: mujoco.MjModel, config: ExperimentConfig, limits: bool) -> int:
    """Disable flags for the pipeline stages this experiment never uses (results unchanged, steps cheaper).

    No equality constraints, springs or sensors are read; without friction
    and active joint limits there are no constraints at all, without damping
    no damper.
    """
    d = mujoco.mjtDisableBit
    flags = d.mjDSBL_EQUALITY | d.mjDSBL_SPRING | d.mjDSBL_SENSOR | d.mjDSBL_CLAMPCTRL
    if config.frictionloss == 0 and not limits and model.neq == 0 and model.ntendon == 0:
        flags |= d.mjDSBL_CONSTRAINT | d.mjDSBL_FRICTIONLOSS
    if config.damping == 0:
        flags |= d.mjDSBL_DAMPER
    return int(flags)


@njit(cache=True)
def _gather_heights(
    xipos: np.ndarray, body_ids: np.ndarray, alive: np.ndarray, z: np.ndarray
) -> None:  # pragma: no cover (compiled)
    """z[r, b] = xipos[alive[r], body_ids[b], 2]: xipos (N, nbody, 3), alive (na,) -> the first na rows of z (N, n)."""
    for r in range(alive.shape[0]):
        for b in range(body_ids.shape[0]):
            z[r, b] = xipos[alive[r], body_ids[b], 2]


@njit(cache=True)
def _bookkeep(
    k: int,
    j: int,
    qpos: np.ndarray,
    qvel: np.ndarray,
    q_star: np.ndarray,
    height: np.ndarray,
    threshold: float,
    warned: np.ndarray,
    alive: np.ndarray,
    v_prev: np.ndarray,
    buf_v: np.ndarray,
    buf_a: np.ndarray,
    valid: np.ndarray,
    amplitude: np.ndarray,
    fall_step: np.ndarray,
    record: bool,
    traj_q: np.ndarray,
    traj_v: np.ndarray,
) -> int:  # pragma: no cover (compiled)
    """One step's bookkeeping for the live simulations `alive` (na,); returns how many still stand.

    The fall rule (height (na,) below `threshold`, a non-finite rate, or
    `warned` (na,) by MuJoCo), the chunk buffers' row `j` (buf_v, buf_a
    (chunk, n, N), valid (chunk, N)), the running amplitude (N, n), the
    trajectories' row `k` (N, steps + 1, n) if `record`, the previous rates
    v_prev (N, n) and `fall_step` (N,); `alive` is compacted in place (order
    kept). The same operations, element by element, as numpy's
    `qpos - q_star`, `v - v_prev`, `np.maximum` (NaN propagates) and
    `np.where` (fallen rows 0). The finiteness test sums each row left to
    right, numpy's order for n < 8; for longer chains a sum could overflow in
    one order and not the other only for rates near 1e307, far above MuJoCo's
    1e10 warning level, whose simulations are flagged down through `warned`.
    """
    n = q_star.shape[0]
    kept = 0
    for r in range(alive.shape[0]):
        i = alive[r]
        s = 0.0
        for c in range(n):
            s += qvel[i, c]
        down = not (height[r] >= threshold) or not np.isfinite(s) or warned[r]
        valid[j, i] = not down
        for c in range(n):
            v = qvel[i, c]
            q = qpos[i, c] - q_star[c]
            buf_v[j, c, i] = v
            buf_a[j, c, i] = v - v_prev[i, c] if k > 1 else 0.0
            a = 0.0 if down else abs(q)
            old = amplitude[i, c]
            amplitude[i, c] = old if (old >= a or old != old) else a
            if record:
                traj_q[i, k, c] = 0.0 if down else q
                traj_v[i, k, c] = 0.0 if down else v
            if not down:
                v_prev[i, c] = v
        if down:
            fall_step[i] = k
        else:
            alive[kept] = i
            kept += 1
    return kept


class ArmExperiment:
    """A serial arm, its upright pose, factors and experiment rules, built once.

    Args:
        model: the true arm: an MJCF path, MJCF text or an `MjModel` (copied).
            The config's timestep, integrator, damping and friction replace the
            model's (the oscillation experiment runs undamped by default); its
            actuators, contacts, springs, equality constraints and sensors are
            switched off (the compensation, applied as `qfrc_applied`, is the
            only input).
        config: clock and fall rule (`ExperimentConfig`; noise, delay and
            torque limits are not supported here and raise ValueError).
        pose: the upright equilibrium (n,) if known; else the model's first
            keyframe, else found by Newton's method from `start`.
        start: (n,) start of the pose search (default zeros).
        push: (n,) default initial joint velocities; None for 0.01 rad/s on
            the pivot (the first joint gravity loads at the pose).
        joint_limits: "refuse" or "disable", see `osc_env.arm.model.ArmModel`.
    """

    def __init__(
        self,
        model: str | Path | mujoco.MjModel,
        config: ExperimentConfig | None = None,
        *,
        pose: Sequence[float] | np.ndarray | None = None,
        start: Sequence[float] | np.ndarray | None = None,
        push: Sequence[float] | np.ndarray | None = None,
        joint_limits: str = "refuse",
    ) -> None:
        self.config = config or ExperimentConfig()
        _unsupported(self.config)
        m = copy.deepcopy(load_mjcf(model))
        cfg = self.config
        m.opt.timestep = cfg.timestep
        m.opt.integrator = INTEGRATORS[cfg.integrator]
        m.dof_damping[:] = cfg.damping
        m.dof_frictionloss[:] = cfg.frictionloss
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION) | int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self.arm = ArmModel(m, pose=pose, start=start, joint_limits=joint_limits)
        m.opt.disableflags |= _unused_stages(m, cfg, self.arm.limits_active)
        self.model = m
        self.n = self.arm.n
        self.factor_names = list(self.arm.factor_names)
        self.identifiable = self.arm.identifiable.copy()
        if push is None:
            push = np.zeros(self.n)
            push[self.arm.pivot] = DEFAULT_PUSH
        self.push = self.check_push(push)
        d = mujoco.MjData(m)
        d.qpos[:] = self.arm.pose.qpos
        mujoco.mj_kinematics(m, d)
        self.masses = np.array(m.body_mass[self.arm.body_ids])
        self.height0 = float(self.masses @ d.xipos[self.arm.body_ids, 2])
        pivot_z = float(d.xanchor[self.arm.pivot, 2])
        self.lever = float(self.masses @ np.maximum(d.xipos[self.arm.body_ids, 2] - pivot_z, 0.0))
        self.fall_drop = (1.0 - math.cos(cfg.fall_window)) * self.lever  # kg m of sum m_b z_b

    @property
    def n_factors(self) -> int:
        return self.n

    @property
    def space(self) -> FactorSpace:
        """The factors for search: the bodies, gravity mask = the identifiable ones, no Coriolis factors, no chain."""
        return FactorSpace(
            tuple(self.factor_names), tuple(bool(x) for x in self.identifiable), (False,) * self.n, chain=None
        )

    def check_push(self, push: Sequence[float] | np.ndarray) -> np.ndarray:
        """A push as a finite (n,) array of joint velocities, or a ValueError."""
        try:
            p = np.asarray(push, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"push must be {self.n} joint velocities (rad/s), got {push!r}") from exc
        if p.shape != (self.n,) or not np.all(np.isfinite(p)):
            raise ValueError(f"push must be {self.n} finite joint velocities (rad/s), got {push!r}")
        return p

    def check_factors(self, factors: np.ndarray) -> np.ndarray:
        """Factor vectors as a finite, positive (N, n) array, or a ValueError."""
        f = np.asarray(factors, dtype=float)
        if f.ndim == 1:
            f = f[None]
        if f.ndim != 2 or f.shape[1] != self.n or f.shape[0] < 1:
            raise ValueError(
                f"factors must have shape (N, {self.n}) (one per body: {', '.join(self.factor_names)}), "
                f"got shape {np.shape(factors)}"
            )
        if not np.all(np.isfinite(f)) or np.any(f <= 0):
            raise ValueError(f"factors must be finite and positive, got {f.tolist()}")
        return f

    def run(
        self,
        factors: Sequence[float] | np.ndarray,
        *,
        push: Sequence[float] | np.ndarray | None = None,
        seed: int | None = None,
        record: bool = False,
    ) -> ExperimentResult:
        """One experiment: `run_batch` of one factor vector (n,), one per body in `factor_names` order."""
        f = np.asarray(factors, dtype=float)
        if f.shape != (self.n,):
            raise ValueError(f"factors must have shape ({self.n},) ({', '.join(self.factor_names)}), got {f.shape}")
        pushes = None if push is None else self.check_push(push)[None]
        return self.run_batch(f[None], pushes=pushes, seeds=None if seed is None else [seed], record=record)[0]

    def run_batch(
        self,
        factors: np.ndarray,
        *,
        pushes: np.ndarray | None = None,
        seeds: Sequence[int] | np.ndarray | None = None,
        record: bool = False,
        nthread: int | None = None,
    ) -> list[ExperimentResult]:
        """Run N experiments at once.

        Args:
            factors: (N, n) one factor vector per experiment.
            pushes: (N, n) or (n,) initial joint velocities, None for the default.
            seeds: accepted for the common protocol; nothing here is random.
            record: keep `qpos` (q - q*) and `qvel` trajectories.
            nthread: batch threads; None: one below `SINGLE_THREAD_BELOW` simulations, else all CPUs.

        Returns:
            N `ExperimentResult`s; per-joint arrays are (n,) and `qpos` holds
            q - q*.
        """
        f_all = self.check_factors(factors)
        count = len(f_all)
        if pushes is None:
            p_all = np.tile(self.push, (count, 1))
        else:
            p_arr = np.asarray(pushes, dtype=float)
            p_arr = np.tile(p_arr, (count, 1)) if p_arr.ndim == 1 else p_arr
            if p_arr.shape != (count, self.n):
                raise ValueError(f"pushes must have shape ({count}, {self.n}) or ({self.n},), got {p_arr.shape}")
            p_all = np.array([self.check_push(row) for row in p_arr])
        if seeds is not None and len(seeds) != count:
            raise ValueError(f"seeds must have {count} entries (one per experiment), got {len(seeds)}")
        if nthread is not None and not is_integer(nthread, 0):
            raise ValueError(f"nthread must be a non-negative integer or None, got {nthread!r}")
        if nthread is None:
            nthread = 1 if count < SINGLE_THREAD_BELOW else 0
        return self._run(f_all, p_all, record, int(nthread))

    def _run(self, f_all: np.ndarray, p_all: np.ndarray, record: bool, nthread: int) -> list[ExperimentResult]:
        cfg, n, m = self.config, self.n, self.model
        count, steps = len(f_all), cfg.steps
        q_star = self.arm.pose.qpos
        body_ids = np.asarray(self.arm.body_ids, dtype=np.int64)
        gravity = np.array(m.opt.gravity)
        vel = int(mujoco.mjtStage.mjSTAGE_VEL)

        batch = Batch(m, nsim=count, nthread=nthread, persistent=True)
        qpos, qvel, applied = batch.bind("qpos"), batch.bind("qvel"), batch.bind("qfrc_applied")
        fields = [batch.bind(x) for x in ("cinert", "cvel", "cdof", "cdof_dot")]
        bias, xipos = batch.bind("qfrc_bias"), batch.bind("xipos")
        batch.reset(stage=int(mujoco.mjtStage.mjSTAGE_NONE))
        qpos[:] = q_star
        qvel[:] = p_all
        batch.forward(stage=vel)

        weights = f_all - 1.0
        tau = np.zeros((count, n))
        chunk = min(CHUNK, steps)
        buf_v = np.zeros((chunk, n, count))
        buf_a = np.zeros((chunk, n, count))
        amplitude = np.zeros((count, n))
        valid = np.zeros((chunk, count), dtype=bool)
        fall_step = np.zeros(count, dtype=np.int64)
        live = np.arange(count)  # the standing simulations are live[:na], compacted in place by _bookkeep
        na = count
        # The meter reads the rates and their step differences (a quarter period
        # apart, like q and qdot): a constant torque on a loaded joint shifts
        # the centre of its oscillation away from q*, which would miscount
        # crossings of q - q*, but not those of qdot and qddot.
        # No motion floor here (push 0): it is scaled for q and qdot, and these channels are qdot and
        # its step differences (osc_env.plant.measure); the noise band alone applies, as before.
        meter = cfg.meter(p_all.T.copy(), np.zeros((n, count)), np.zeros((n, count)))
        v_prev = p_all.copy()  # (count, n): each simulation's rates at its last standing step
        rows = steps + 1 if record else 0
        traj_q = np.zeros((count, rows, n))
        traj_v = np.zeros((count, rows, n))
        if record:
            traj_v[:, 0] = p_all
        threshold = self.height0 - self.fall_drop
        masses = self.masses
        z_buf = np.zeros((count, n))
        height = np.zeros(count)
        no_warning = np.zeros(count, dtype=bool)
        first = 1
        kernel: Callable[..., None] = compensate  # compiled: numba's dispatcher
        with quiet_mujoco() as warned:
            for k in range(1, steps + 1):
                j = k - first
                alive = live[:na]
                kernel(*fields, qvel, bias, weights, body_ids, gravity, alive, tau)
                n_warned = len(warned)
                if na == count:
                    applied[:] = tau
                    batch.step(stage=vel)
                else:
                    applied[alive] = tau[alive]
                    batch.step(ids=alive, stage=vel)
                _gather_heights(xipos, body_ids, alive, z_buf)
                np.matmul(z_buf[:na], masses, out=height[:na])  # BLAS, as `z @ masses` always was: the same bits
                flagged = batch.warning[alive, :, 1].any(axis=1) if len(warned) > n_warned else no_warning
                # t = 0 is the acceleration's zero crossing (the arm starts at its
                # equilibrium), as q = 0 is for the planar meter: the first step's
                # change of rate is round-off or the push's second-order terms (_bookkeep writes 0 at k = 1).
                na = _bookkeep(
                    k, j, qpos, qvel, q_star, height, threshold, flagged, alive, v_prev,
                    buf_v, buf_a, valid, amplitude, fall_step, record, traj_q, traj_v,
                )  # fmt: skip
                if j == chunk - 1 or k == steps or na == 0:
                    width = j + 1
                    meter.update(buf_v[:width], buf_a[:width], first, valid[:width])
                    valid[:] = False
                    first = k + 1
                if na == 0:
                    break

        periods, freq, below, _ = meter.results()
        amp = amplitude
        # Round-off wobble is not an oscillation, nor is the drift of a neutral joint.
        unseen = (amp <= STILL) | ~self.arm.loaded
        measured = (np.where(unseen, 0.0, periods), np.where(unseen, 0.0, freq), below | unseen, amp)
        traj = (traj_q, traj_v) if record else (None, None)
        return make_results(measured, f_all, p_all, fall_step, steps, *traj)

"""One natural-oscillation experiment on a serial arm (docs/method.md sections 4 and 10), batched.

`ArmExperiment` is the serial arm's plant of the experiment protocol
(`osc_env.plant.protocol.PlantExperiment`), with every option of
`ExperimentConfig` (engine="compiled" runs the same loop in numba,
`osc_env.arm.compiled`):

1. Reset at the upright pose q*, at rest; 2. push (initial joint velocities,
   default 0.01 rad/s on the joint gravity loads most, `osc_env.arm.push`);
3. every step apply the estimate model's bias (gravity and
   Coriolis/centrifugal, `osc_env.arm.kernels.compensate`) computed from the
   readings (the state plus `angle_noise`/`rate_noise`), zero-order hold,
   `delay` steps late (the compensation at q* at rest before that), plus
   `torque_noise`, clipped to `torque_limit`, as `qfrc_applied`, and step the plant;
4. stop at a fall (below, on the true state); 5. measure each joint's rate
   rate readings with `osc_env.plant.measure.RateMeter` (the chain's
   Schmitt trigger, on the rates alone, first event to last).

The noise streams are the chain's: experiment `seed` draws its (2, n)
reading noise per step from `default_rng(seed)` and its (n,) torque noise
from `default_rng([seed, 1])`.

Every experiment runs on `mujoco.batch.Batch` (persistent, stepping to the
velocity stage so that the kinematics `compensate` reads come with the step;
with sensor noise a second batch holds the readings' kinematics);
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
Each body the pivot carries is also held to its own share of that bound
(`osc_env.arm.steps.FallRule`): a long chain folds at its base long before
its mass centre reaches the pivot's height.
"""

from __future__ import annotations

import copy
import functools
import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from mujoco.batch import Batch

from osc_env.arm.build import load_mjcf
from osc_env.arm.compiled import check_compiled_arm, run_compiled
from osc_env.arm.kernels import compensate
from osc_env.arm.model import ArmModel
from osc_env.arm.push import default_push
from osc_env.arm.steps import (
    FALL_REASONS,
    STILL,
    FallRule,
    bookkeep,
    drift_clears,
    drift_exit,
    gather_heights,
    start_measurement,
    step_buffers,
    stops,
    tipped,
)
from osc_env.chain.robot import INTEGRATORS
from osc_env.core.checks import show
from osc_env.core.space import FactorSpace
from osc_env.plant.config import ExperimentConfig, check_joint_values, joint_array
from osc_env.plant.protocol import (
    CHUNK,
    FACTOR_HIGH,
    PlantExperiment,
    batch_threads,
    check_integrable,
    check_randomize,
    sensor_streams,
    torque_streams,
    unused_stages,
)
from osc_env.plant.result import ExperimentResult, make_results, quiet_mujoco

#: A push may carry no joint across the fall window in less than this (s): |push_j| <= fall_window / PUSH_SECONDS.
#: What keeps a strong push, chosen to escape static friction, from throwing the arm out of its reach by itself; a
#: bound in the kinematics alone, so a searcher knows it.
PUSH_SECONDS = 1.0
#: The kinematics `compensate` reads (with `qfrc_bias`), bound from a batch.
KINEMATICS = ("cinert", "cvel", "cdof", "cdof_dot")


def draw_inertials(model: mujoco.MjModel, body_ids: np.ndarray, rng: np.random.Generator, r: float) -> mujoco.MjModel:
    """A copy of `model` whose moving bodies each have their mass, first moment and rotational inertia scaled by
    three independent uniform draws in [1 - r, 1 + r] (the COM moves with the first moment's draw over the mass's).
    """
    r = check_randomize(r)
    m = copy.deepcopy(model)
    ids = np.asarray(body_ids)
    mass, moment, inertia = rng.uniform(1 - r, 1 + r, (3, len(ids)))
    m.body_mass[ids] = m.body_mass[ids] * mass
    m.body_ipos[ids] = m.body_ipos[ids] * (moment / mass)[:, None]
    m.body_inertia[ids] = m.body_inertia[ids] * inertia[:, None]
    mujoco.mj_setConst(m, mujoco.MjData(m))  # the constants derived from the inertials (subtree masses, ...)
    return m


class ArmExperiment(PlantExperiment):
    """A serial arm, its upright pose, factors and experiment rules, built once.

    Args:
        model: the true arm: an MJCF path, MJCF text or an `MjModel` (copied).
            The config's timestep and integrator replace the model's; its joint
            damping and friction loss are the model's own unless the config
            sets them (`ExperimentConfig.damping`, `frictionloss`); its
            actuators, contacts, springs, equality constraints and sensors are
            switched off (the compensation, applied as `qfrc_applied`, is the
            only input).
        config: clock, fall rule and realism (`ExperimentConfig`; engine="compiled"
            runs `osc_env.arm.compiled`, which refuses what it cannot reproduce).
        pose: the upright equilibrium (n,) if known; else found from `start`,
            the model's first keyframe, zeros and the arm stretched up
            (`osc_env.arm.pose`).
        start: (n,) the first start of the pose search.
        push: (n,) default initial joint velocities; None for 0.01 rad/s on
            the joint with the largest gravity stiffness at the pose, towards
            its farther joint stop (`osc_env.arm.push.default_push`).
        joint_limits: "refuse" or "disable", see `osc_env.arm.model.ArmModel`.
            With limits on, a joint reaching its stop is a fall ("limit",
            `osc_env.arm.steps`).
        lock, assets, package_dirs: for an MJCF or URDF path or text, see
            `osc_env.arm.load.load_mjcf`.
        armature: joint armature (kg m^2), one number or one per joint,
            replacing the model's; None (default) keeps the model's own.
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
        lock: Sequence[str] = (),
        assets: str | Path | None = None,
        package_dirs: Sequence[str | Path] | None = None,
        armature: float | Sequence[float] | np.ndarray | None = None,
    ) -> None:
        self.config = cfg = config or ExperimentConfig()
        # The arm as given, for drawing randomised ones.
        self.source = load_mjcf(model, lock=lock, assets=assets, package_dirs=package_dirs)
        self._options = {"push": push, "joint_limits": joint_limits, "armature": armature}
        m = copy.deepcopy(self.source)
        if armature is not None:
            m.dof_armature[:] = joint_array(
                "armature", check_joint_values("armature", armature, unit=" kg m^2"), m.dof_armature
            )
            mujoco.mj_setConst(m, mujoco.MjData(m))  # the constants derived from it, as a compile would set them
        m.opt.timestep = cfg.timestep
        m.opt.integrator = INTEGRATORS[cfg.integrator]
        m.dof_damping[:] = cfg.joint_values("damping", self.source.dof_damping)
        m.dof_frictionloss[:] = cfg.joint_values("frictionloss", self.source.dof_frictionloss)
        m.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_ACTUATION) | int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
        self.arm = ArmModel(
            m, pose=pose, start=start, joint_limits=joint_limits, horizon=cfg.steps * cfg.timestep, nominal=self.source
        )  # the identifiable mask from the model as given (the nominal), not the plant's masses
        m.opt.disableflags |= unused_stages(
            damping=float(np.max(m.dof_damping, initial=0.0)),
            frictionloss=float(np.max(m.dof_frictionloss, initial=0.0)),
            clamp=False,  # the torque limit is applied to `qfrc_applied` here, not by MuJoCo
            limits=self.arm.limits_active,
            constraints=m.neq > 0 or m.ntendon > 0,
        )
        if cfg.engine == "compiled":  # what the compiled engine cannot reproduce, refused here in one line
            check_compiled_arm(m, pose=self.arm.pose.qpos, limits_active=self.arm.limits_active)
        self.model = m
        # What the batch steps: the same model at timestep / substeps (`model` keeps the control period, which the
        # searchers' kinematics read).
        self.stepped = m
        if cfg.substeps > 1:
            self.stepped = copy.deepcopy(m)
            self.stepped.opt.timestep = cfg.timestep / cfg.substeps
        self.n = self.arm.n
        fastest = float(self.arm.linear_frequencies(np.full(self.n, FACTOR_HIGH)).max())
        check_integrable(fastest, cfg.timestep / cfg.substeps, cfg.integrator)  # the step MuJoCo integrates
        self.identifiable = self.arm.identifiable.copy()
        d = mujoco.MjData(m)
        d.qpos[:] = self.arm.pose.qpos
        mujoco.mj_kinematics(m, d)
        self.masses = np.array(m.body_mass[self.arm.body_ids])
        self.height0 = float(self.masses @ d.xipos[self.arm.body_ids, 2])
        pivot_z = float(d.xanchor[self.arm.pivot, 2])
        self.lever = float(self.masses @ np.maximum(d.xipos[self.arm.body_ids, 2] - pivot_z, 0.0))
        self.fall_drop = (1.0 - math.cos(cfg.fall_window)) * self.lever  # kg m of sum m_b z_b
        self.fall_rule = FallRule.at_pose(m, self.arm.body_ids, self.arm.pose.qpos, self.arm.pivot, cfg.fall_window)
        # `drift_exits`' steps by (push, steps); `shortened` copies share it (the horizon is in the key).
        self._drift_exits: dict[tuple[bytes, int], int] = {}
        #: The largest |push| on any joint (rad/s): `fall_window / PUSH_SECONDS`.
        self.max_push = cfg.fall_window / PUSH_SECONDS
        if push is None:
            push = default_push(self.arm, *stops(m, self.arm.limits_active))
        self.push = self.check_push(push)

    def drift_exits(self, pushes: np.ndarray) -> np.ndarray:
        """(N,) for the (N, n) pushes: the step at which each push's own drift at f = 1 leaves the fall rule within
        the config's horizon (`osc_env.arm.steps.drift_exit`; steps + 1 when it stays inside). Found once per push
        and horizon and kept (a search runs many batches with the same push; finding it costs about an experiment
        of one), for both engines."""
        steps = self.config.steps
        found = self._drift_exits
        for p in pushes:
            key = (p.tobytes(), steps)
            if key not in found:
                found[key] = drift_exit(
                    self.fall_rule, self.model, self.arm.body_ids, self.arm.pose.qpos, p, self.config.timestep, steps
                )
        return np.array([found[(p.tobytes(), steps)] for p in pushes], dtype=np.int64)

    @functools.cached_property
    def workspace_torques(self) -> np.ndarray:
        """Each body's gravity torque over the arm's default workspace (`ArmModel.workspace_torques`), computed once:
        what the compensation error (`osc_env.core.scoring.max_compensation_error`) is judged on. Privileged (the
        truth's masses): for scoring only."""
        return self.arm.workspace_torques()

    def check_push(self, push: Sequence[float] | np.ndarray) -> np.ndarray:
        """A push (n,) as `PlantExperiment.check_push` takes it, each joint's rate at most `max_push` in size, or a
        ValueError."""
        p = super().check_push(push)
        top = float(np.max(np.abs(p)))
        if top > self.max_push:
            raise ValueError(
                f"push {show(p)} has a joint rate of {top:.3g} rad/s, above the bound {self.max_push:.3g} rad/s "
                f"(fall_window / {PUSH_SECONDS:g} s); give a smaller push"
            )
        return p

    def joints(self) -> dict[str, np.ndarray]:
        """The plant's joints as it runs them, (n,) each: `damping` (N m s / rad), `frictionloss` (N m) and
        `armature` (kg m^2): the model's own unless an option replaced them."""
        m = self.model
        return {
            "damping": m.dof_damping.copy(),
            "frictionloss": m.dof_frictionloss.copy(),
            "armature": m.dof_armature.copy(),
        }

    @property
    def space(self) -> FactorSpace:
        """The factors for search: the bodies, gravity mask = the identifiable ones, no Coriolis factors, no chain."""
        return FactorSpace(
            tuple(self.arm.factor_names), tuple(bool(x) for x in self.identifiable), (False,) * self.n, chain=None
        )

    def linear_frequencies(self, factors: Sequence[float] | np.ndarray) -> np.ndarray:
        """Linear-theory modal frequencies (rad/s) about q* (`ArmModel.linear_frequencies`), 0 for unstable and
        neutral modes."""
        return self.arm.linear_frequencies(np.asarray(factors, dtype=float))

    def true_params(self) -> dict[str, Any]:
        """The moving bodies' true inertials: per body its mass (kg), COM in the body frame (m) and principal
        inertia (kg m^2)."""
        ids = self.arm.body_ids
        return {
            "bodies": list(self.arm.factor_names),
            "masses": self.model.body_mass[ids].tolist(),
            "coms": self.model.body_ipos[ids].tolist(),
            "inertias": self.model.body_inertia[ids].tolist(),
        }

    def drawn(self, rng: np.random.Generator, r: float) -> ArmExperiment:
        """The same experiment on an arm drawn around this one (`draw_inertials`), its pose searched from q*."""
        model = draw_inertials(self.source, self.arm.body_ids, rng, r)
        out = ArmExperiment(model, self.config, start=self.arm.pose.qpos, **self._options)  # type: ignore[arg-type]
        out.identifiable = self.identifiable.copy()  # the mask is the nominal's, not the drawn arm's
        return out

    def run_checked(
        self, factors: np.ndarray, pushes: np.ndarray, seeds: list[int | None], record: bool, nthread: int | None
    ) -> list[ExperimentResult]:
        """N experiments at once (see `PlantExperiment.run_batch`): factors (N, n), one per body in `factor_names`
        order. Per-joint arrays are (n,); `qpos` holds the readings of q - q*. With engine="compiled" they run on
        `osc_env.arm.compiled.run_compiled`."""
        if self.config.engine == "compiled":
            return run_compiled(self, factors, pushes, seeds, record, nthread)
        return _run(self, factors, pushes, seeds, record, batch_threads(nthread, len(factors)))


class _Readings:
    """What the controller and the meter see: the state, or with sensor noise the state plus each step's draw,
    whose kinematics a second batch computes for `compensate`."""

    def __init__(self, exp: ArmExperiment, seeds: Sequence[int | None], count: int, nthread: int) -> None:
        cfg = exp.config
        self.sq, self.sv = cfg.angle_noise, cfg.rate_noise
        self.streams = sensor_streams(cfg, seeds, exp.n)
        self.q_star = exp.arm.pose.qpos
        self.q = np.zeros((count, exp.n))
        self.v = np.zeros((count, exp.n))
        self.z: np.ndarray | None = None
        self.batch: Batch | None = None
        if self.streams is not None:
            self.batch = Batch(exp.model, nsim=count, nthread=nthread, persistent=True)
            self.qpos, self.qvel = self.batch.bind("qpos"), self.batch.bind("qvel")
            self.fields = [self.batch.bind(x) for x in KINEMATICS]
            self.bias = self.batch.bind("qfrc_bias")
            self.batch.reset(stage=int(mujoco.mjtStage.mjSTAGE_NONE))

    def draw(self, rows: int, alive: np.ndarray) -> None:
        if self.streams is not None:
            self.z = self.streams.draw(rows, alive)

    def read(self, j: int, qpos: np.ndarray, qvel: np.ndarray, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The readings (N, n) of the true state qpos, qvel at chunk row j (rows `alive` written)."""
        if self.z is None:
            return qpos, qvel
        self.q[alive] = qpos[alive] + self.sq * self.z[j, 0][:, alive].T
        self.v[alive] = qvel[alive] + self.sv * self.z[j, 1][:, alive].T
        assert self.batch is not None
        self.qpos[alive], self.qvel[alive] = self.q[alive], self.v[alive]
        self.batch.forward(ids=alive, stage=int(mujoco.mjtStage.mjSTAGE_VEL))
        return self.q, self.v


def _run(
    exp: ArmExperiment,
    f_all: np.ndarray,
    p_all: np.ndarray,
    seeds: Sequence[int | None],
    record: bool,
    nthread: int,
) -> list[ExperimentResult]:
    cfg, n, m = exp.config, exp.n, exp.model
    count, steps = len(f_all), cfg.steps
    q_star = exp.arm.pose.qpos
    body_ids = np.asarray(exp.arm.body_ids, dtype=np.int64)
    gravity = np.array(m.opt.gravity)
    vel = int(mujoco.mjtStage.mjSTAGE_VEL)

    batch = Batch(exp.stepped, nsim=count, nthread=nthread, persistent=True)
    substeps = cfg.substeps
    qpos, qvel, applied = batch.bind("qpos"), batch.bind("qvel"), batch.bind("qfrc_applied")
    fields = [batch.bind(x) for x in KINEMATICS]
    bias, xipos, xanchor = batch.bind("qfrc_bias"), batch.bind("xipos"), batch.bind("xanchor")
    batch.reset(stage=int(mujoco.mjtStage.mjSTAGE_NONE))
    qpos[:] = q_star
    weights = f_all - 1.0
    tau = np.zeros((count, n))
    kernel: Callable[..., None] = compensate  # compiled: numba's dispatcher
    everyone = np.arange(count)
    pending = np.zeros((cfg.delay, count, n))  # torques waiting out the control delay
    if cfg.delay:  # before the first reading arrives: the compensation of the arm held at q*, at rest
        batch.forward(stage=vel)
        kernel(*fields, qvel, bias, weights, body_ids, gravity, everyone, tau)
        pending[:] = tau
    qvel[:] = p_all
    batch.forward(stage=vel)
    readings = _Readings(exp, seeds, count, nthread)
    sense_fields, sense_bias = (fields, bias) if readings.batch is None else (readings.fields, readings.bias)
    torque_noise = torque_streams(cfg, seeds, n)
    limit = cfg.torque_limit
    slot = 0

    chunk = min(CHUNK, steps)
    buf_v, amplitude, valid, fall_step, reason = step_buffers(count, n, chunk)
    lo, hi = stops(m, exp.arm.limits_active)
    live = np.arange(count)  # the standing simulations are live[:na], compacted in place by bookkeep
    na = count
    readings.draw(1, everyone)  # reading 0, at t = 0; then one draw per chunk, as the chain's engines do
    read_q, read_v = readings.read(0, qpos, qvel, everyone)
    meter, traj_q, traj_v = start_measurement(exp, f_all, p_all, read_q, read_v, record)
    threshold = exp.height0 - exp.fall_drop
    masses = exp.masses
    z_buf = np.zeros((count, n))
    height = np.zeros(count)
    no_warning = np.zeros(count, dtype=bool)
    rule = exp.fall_rule
    energy = np.zeros(count, dtype=bool)
    # Where a push's own drift at f = 1 leaves the rule within the horizon (long horizons), from then on a state
    # the rule flags stands if it is inside once that drift is taken off (`drift_clears`).
    exits = exp.drift_exits(p_all)
    first_exit = int(exits.min(initial=steps + 1))
    scratch = mujoco.MjData(m)
    first = 1
    zt: np.ndarray | None = None
    with quiet_mujoco() as warned:
        for k in range(1, steps + 1):
            j = k - first
            alive = live[:na]
            if j == 0:
                rows = min(chunk, steps - first + 1)
                readings.draw(rows, alive)
                if torque_noise is not None:
                    zt = cfg.torque_noise * torque_noise.draw(rows, alive)
            kernel(*sense_fields, read_v, sense_bias, weights, body_ids, gravity, alive, tau)
            out = tau
            if cfg.delay:
                out, pending[slot] = pending[slot].copy(), tau
                slot = (slot + 1) % cfg.delay
            if zt is not None:
                out = out + zt[j].T
            if limit is not None:
                out = np.clip(out, -limit, limit)
            n_warned = len(warned)
            if na == count:
                applied[:] = out
                batch.step(stage=vel, nstep=substeps)
            else:
                applied[alive] = out[alive]
                batch.step(ids=alive, stage=vel, nstep=substeps)
            gather_heights(xipos, body_ids, alive, z_buf)
            np.matmul(z_buf[:na], masses, out=height[:na])  # BLAS, as `z @ masses` always was: the same bits
            tipped(
                xipos,
                xanchor,
                body_ids,
                alive,
                rule.bodies,
                rule.floor,
                rule.pivot,
                rule.links,
                rule.link_floor,
                height,
                threshold,
                energy,
            )
            if k >= first_exit:
                drift_clears(rule, m, scratch, body_ids, k, cfg.timestep, qpos, p_all, exits, alive, energy)
            flagged = batch.warning[alive, :, 1].any(axis=1) if len(warned) > n_warned else no_warning
            read_q, read_v = readings.read(j, qpos, qvel, alive)
            na = bookkeep(
                k, j, read_q, read_v, qpos, qvel, lo, hi, q_star, energy, flagged, alive,
                buf_v, valid, amplitude, fall_step, reason, record, traj_q, traj_v,
            )  # fmt: skip
            if j == chunk - 1 or k == steps or na == 0:
                width = j + 1
                meter.update(buf_v[:width], first, valid[:width])
                valid[:] = False
                first = k + 1
            if na == 0:
                break

    periods, freq, below = meter.results()
    # Round-off wobble is not an oscillation, nor is the drift of a neutral joint.
    unseen = (amplitude <= STILL) | ~exp.arm.loaded
    measured = (np.where(unseen, 0.0, periods), np.where(unseen, 0.0, freq), below | unseen, amplitude)
    traj = (traj_q, traj_v) if record else (None, None)
    return make_results(measured, f_all, p_all, fall_step, steps, *traj, reasons=[FALL_REASONS[c] for c in reason])

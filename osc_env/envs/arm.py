"""The Gymnasium environment for any serial arm: one natural-oscillation experiment per episode."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.experiment import ArmExperiment
from osc_env.arm.view import ArmView, camera_id
from osc_env.core.checks import as_real_array, check_choice
from osc_env.core.scoring import max_compensation_error
from osc_env.envs.base import OscIdBaseEnv, with_shared_options
from osc_env.plant.result import ExperimentResult

__all__ = ["OscIdArmEnv"]


class OscIdArmEnv(OscIdBaseEnv[ArmExperiment]):
    """Identify a serial arm's per-body mass factors by minimising its natural oscillation.

    ## Description

    A serial arm of hinge joints (any MJCF, or the shipped UR5e and KUKA LBR
    iiwa 14 built from their published parameters) stands at its upright,
    unstable equilibrium q*, torque-controlled at every joint. The action is
    one *mass factor* per moving body, which scales that body's mass, first
    moment and rotational inertia together (its COM stays). Every step of the
    experiment applies the bias that MuJoCo's inverse dynamics gives for the
    model with the bodies so scaled (gravity and Coriolis/centrifugal, no
    gains, zero desired acceleration), the arm gets a small push and runs
    for `steps` steps. Factors above the truth make gravity a spring about
    q* and the arm oscillates; factors too low make it fall. With factors
    relative to the true arm, the optimum is every factor = 1.0. docs/method.md
    section 10; the physics is `osc_env.arm.experiment.ArmExperiment`.

    Linearised at q* the closed loop is M qddot = sum_b (f_b - 1) G_b (q - q*),
    G_b the gravity-torque Jacobian of body b alone. The standing region is
    a cone around f = 1, not a box: an inner body may go below 1 when the
    bodies it carries are above.

    ## Action Space

    `Box(0.5, 2.5, (n,), float64)`, one factor per moving body, in the order
    `env.unwrapped.factor_names` (the body names, base outward).
    `env.unwrapped.identifiable` (n,) bool marks the factors this experiment
    can see: those whose gravity stiffness G_b at the pose moves the frequency
    by at least what the experiment resolves over its horizon (computed, not
    listed; `osc_env.arm.model.ArmModel`). A body
    whose gravity torque does not change to first order about q* (a body
    that only a vertical joint axis turns, like the UR5e's shoulder_link and
    the iiwa's link1) adds no stiffness: its factor changes neither the
    frequency nor the fall, so no experiment of this kind can identify it;
    it is searched but not scored. Bodies can also be blind together:
    `env.unwrapped.gravity_blind` (k, n) lists the factor directions along
    which no gravity torque changes at any angle (the UR5e's upper_arm,
    forearm and wrist_1 share one, d = (0.194, -0.717, 0.669)). Along such a
    direction the arm only drifts, as at the optimum, and the reward ties
    with 1.0's (docs/method.md section 12). Actions outside the box, of the
    wrong shape or not finite raise ValueError.

    ## Observation Space

    `Box(float32, (3n + 2,))`, the measurement of the last experiment, as
    `OscIdEnv`: per-joint frequency (rad/s), periods, peak |q - q*| (rad,
    clipped to 2 pi), fell (0/1), fraction of the horizon run. Frequencies
    and periods are measured on the *loaded* joints (`env.unwrapped.loaded`,
    where gravity acts as a spring at q*); the neutral joints drift rather
    than oscillate and report 0, as does a joint that never moved more than
    1e-9 rad (round-off is not an oscillation). All zeros at reset.

    ## Rewards

    As `OscIdEnv`: standing, `-mean(frequency)` over joints (the neutral ones
    count 0); fallen, `-fall_penalty * (2 - fall_step / steps)`. At exactly
    f = 1 the compensation equals the plant's bias to the bit, the arm only
    drifts with the push and the reward is 0, the best.

    ## Starting State

    At q*, with the push as initial joint velocities (default 0.01 rad/s on
    the joint with the largest gravity stiffness at q*, towards its farther
    stop: `osc_env.arm.push.default_push`; a given push may not exceed
    `fall_window / 1 s` on any joint). q* is the `pose` option, else the
    arm's `upright_pose`, else found by least squares on MuJoCo's gravity
    torques from `start`, the model's first keyframe, zeros and the arm
    stretched up, the upright equilibria they reach chosen among by a rule
    (`osc_env.arm.pose`; `pose.alternatives` keeps the others; a ValueError
    listing what was tried if none stands).
    Nothing is random in the default env. With `randomize` = r > 0 each reset
    draws a new true arm from `self.np_random`: every moving body's mass,
    first moment and rotational inertia are scaled by independent uniform
    draws in [1 - r, 1 + r] (its COM moves with the first moment), and q* is
    searched again from the nominal one; the factors stay relative to the
    drawn arm, so the optimum stays 1.0 (`info["true_params"]` reports it).
    With noise on, each step draws the noise seed from `self.np_random`. The
    realism options are `ExperimentConfig`'s, as for `OscIdEnv`: the
    controller and the measurement see the noisy, delayed readings; the fall
    rule reads the true state.

    ## Episode End

    One step runs the whole experiment: `terminated=True`, `truncated=False`.
    The arm has fallen once its moving bodies have lost the potential energy
    of tipping as a whole about the pivot by more than `fall_window`
    (default 90 degrees) ("energy"), once a joint reaches an active joint stop
    ("limit": an arm held by a stop does not stand by itself), or once the
    state stops being finite ("nonfinite"); `info["fall_reason"]` says which
    (`osc_env.arm.steps`).

    ## Info

    From `step`, the keys every OscId env gives: `periods`, `frequency`,
    `below_one_period`, `amplitude` (each (n,)), `fell`, `fall_step` (an int,
    0 when it stood), `steps_run`, `factors`, `factor_error` (f - 1),
    `max_gravity_error` (max |f - 1| over the identifiable factors, the
    space's gravity factors), `linear_frequency` (linear-theory modal
    frequencies, rad/s, 0 for unstable and neutral modes), `true_params`;
    `fall_reason` (None when it stood); the arm's own:
    `max_identifiable_error` (the same number as `max_gravity_error`),
    `max_compensation_error` (what a user of the answer feels: the worst
    gravity-torque error of the factors over the pose and 64 seeded angle
    vectors in the joint ranges, relative to the largest gravity torque
    there, `osc_env.core.scoring.max_compensation_error`; gravity-blind
    directions cost nothing),
    `identifiable` and `linear_growth` (every linear mode's growth rate at the
    action, 1/s, 0 for the stable ones: `linear_growth`), `joints` (the plant's
    per-joint `damping`, `frictionloss` and `armature` as it runs them: the
    model's own unless an option replaced them); with `record=True` also `qpos`
    (readings of q - q*) and `qvel`, (T + 1, n) up to the fall. `reset`'s
    info holds `pose` (q*), `joints` and `true_params`.

    ## Arguments

    `gym.make("OscId-arm", model=..., **options)`, or `gym.make("OscId-ur5e")`,
    `gym.make("OscId-iiwa14")`; the defaults are `ExperimentConfig`'s
    (`inspect.signature(OscIdArmEnv)` shows them). An unknown option is a
    `TypeError` naming it.

    | Argument      | Default    | Meaning                                                     |
    |---------------|------------|-------------------------------------------------------------|
    | model         | None       | MJCF path or text of the arm as shipped (or give `arm`): `osc_env.arm.load` |
    | lock          | ()         | joints to hold at their reference (side branches: grippers) |
    | assets        | None       | for MJCF text: the folder its relative asset paths start from |
    | package_dirs  | None       | URDF: folders holding its `package://` packages (`osc_env.arm.load`) |
    | camera        | None       | None: our camera framing the arm; or a model camera's name  |
    | arm           | None       | a shipped arm ("ur5e", "iiwa14") or a parameters JSON path  |
    | pose          | None       | q* (n,), an exact upright equilibrium                       |
    | start         | None       | first start of the pose search (default: the arm's note)    |
    | push          | None       | initial joint velocities (n,) (rad/s)                       |
    | joint_limits  | "refuse"   | "refuse": q* outside a joint range is a ValueError; "disable": run without limits |
    | armature      | None       | joint armature (kg m^2), one or per joint; None: the model's own |
    | timestep      | 1/60       | seconds per step                                            |
    | steps         | 5000       | steps per experiment                                        |
    | integrator    | "euler"    | "euler", "rk4", "implicit", "implicitfast"                  |
    | fall_window   | pi / 2     | fall when the potential energy lost exceeds a rigid tip by this angle |
    | fall_penalty  | 100.0      | P in the fall reward                                        |
    | damping       | None       | viscous joint damping (N m s / rad), one or per joint; None: the model's own |
    | frictionloss  | None       | Coulomb joint friction (N m), one or per joint; None: the model's own |
    | torque_limit  | None       | limit on every applied joint torque (N m); None: unlimited  |
    | angle_noise   | 0.0        | std of joint-angle reading noise (rad), seeded              |
    | rate_noise    | 0.0        | std of joint-rate reading noise (rad/s), seeded             |
    | torque_noise  | 0.0        | std of noise on every applied torque (N m), seeded          |
    | delay         | 0          | control delay (steps, < steps, <= 1000)                     |
    | hysteresis    | 3.0        | crossing band in noise std                                  |
    | engine        | "mujoco"   | "mujoco" or "compiled" (`osc_env.arm.compiled`, faster)     |
    | substeps      | 1          | plant steps of timestep / substeps per reading and control update |
    | randomize     | 0.0        | r: each reset draws every body's mass, first moment, inertia within +-r |
    | record        | False      | put the readings `qpos`, `qvel` ((T+1, n), up to the fall) in `step`'s info |
    | render_mode   | None       | "rgb_array" for MuJoCo frames ("human" is refused)          |
    | width, height | 480, 480   | frame size                                                  |

    ## Version History

    * v0: initial release (`OscId-arm`, `OscId-ur5e`, `OscId-iiwa14`);
      record, noise, delay, torque limit and randomised arms as the chain's.
    """

    @with_shared_options
    def __init__(
        self,
        model: str | Path | None = None,
        *,
        arm: str | Path | None = None,
        pose: Sequence[float] | None = None,
        start: Sequence[float] | None = None,
        push: Sequence[float] | None = None,
        joint_limits: str = "refuse",
        lock: Sequence[str] = (),
        assets: str | Path | None = None,
        package_dirs: Sequence[str | Path] | None = None,
        camera: str | None = None,
        armature: float | Sequence[float] | None = None,
        shared: Mapping[str, Any],
    ) -> None:
        self._setup(shared)
        if (model is None) == (arm is None):
            raise ValueError("give exactly one of model (MJCF path or text) and arm (a shipped arm or JSON path)")
        check_choice("joint_limits", joint_limits, ("refuse", "disable"))
        # Numbers only (the length and finiteness are the arm's to check, once it is built).
        q_pose, q_start, q_push = (
            None if v is None else as_real_array(name, v, what="numbers, one per joint")
            for name, v in (("pose", pose), ("start", start), ("push", push))
        )
        if arm is not None:
            params = load_arm_params(arm)
            if q_pose is None and q_start is None:
                q_pose, q_start = params.get("upright_pose"), params.get("upright_start")
            # the parameters' armature; an `armature` option replaces it in the experiment, as for `model`
            model = make_arm_model(params, timestep=self.config.timestep, integrator=self.config.integrator)
            self.arm_name = str(params.get("name", arm))
        else:
            self.arm_name = Path(str(model)).stem if not str(model).lstrip().startswith("<") else "arm"
        self.nominal = ArmExperiment(
            model,
            self.config,
            pose=q_pose,
            start=q_start,
            push=q_push,
            joint_limits=joint_limits,
            lock=lock,
            assets=assets,
            package_dirs=package_dirs,
            armature=armature,
        )
        if camera is not None:
            camera_id(self.nominal.model, camera)  # refused now, not at the first frame
        self.camera_name = camera
        self._view: tuple[ArmExperiment, ArmView] | None = None
        self._set_plant(self.nominal)
        self._make_spaces()

    @property
    def identifiable(self) -> np.ndarray:
        """(n,) bool: the factors this experiment can see (G_b != 0 at the pose)."""
        return self.experiment.identifiable.copy()

    @property
    def gravity_blind(self) -> np.ndarray:
        """(k, n) orthonormal factor directions no gravity torque sees at any angle (`ArmModel.gravity_blind`)."""
        return self.experiment.arm.gravity_blind()

    @property
    def loaded(self) -> np.ndarray:
        """(n,) bool: the joints gravity loads at the pose (the others are neutral: they drift)."""
        return self.experiment.arm.loaded.copy()

    def draw_plant(self) -> ArmExperiment:
        """The experiment of an arm drawn around the nominal one from `self.np_random` (`ArmExperiment.drawn`)."""
        return self.nominal.drawn(self.np_random, self.randomize)

    def rest_qpos(self) -> np.ndarray:
        """The upright pose q*."""
        return self.experiment.arm.pose.qpos.copy()

    def reset_info(self) -> dict[str, Any]:
        return {"pose": self.rest_qpos(), "joints": self.experiment.joints(), **super().reset_info()}

    def linear_growth(self, factors: Sequence[float] | np.ndarray) -> np.ndarray:
        """Every linear mode's growth rate (1/s) at the factors (n,), 0 for stable and neutral modes: the linear
        theory (M, sum_b (f_b - 1) G_b) about q* (`osc_env.arm.model.ArmModel.linear_growth`)."""
        f = as_real_array("factors", factors, what="mass factors, one per body")
        if f.shape != (self.n_links,) or not np.all(np.isfinite(f)):
            raise ValueError(f"factors must be {self.n_links} finite numbers ({', '.join(self.factor_names)})")
        return self.experiment.arm.linear_growth(f)

    def plant_info(self, result: ExperimentResult) -> dict[str, Any]:
        err = result.factors - 1.0
        return {
            "max_identifiable_error": float(np.max(np.abs(err[self.experiment.identifiable]))),
            "max_compensation_error": max_compensation_error(result.factors, self.experiment.workspace_torques),
            "identifiable": self.identifiable,
            "linear_growth": self.experiment.arm.linear_growth(result.factors),
            "joints": self.experiment.joints(),
        }

    def render_camera(self, data: mujoco.MjData) -> mujoco.MjvCamera | int:
        """Our tracking camera framing the arm, or the model camera named by `camera` (`osc_env.arm.view`)."""
        exp = self.experiment
        if self._view is None or self._view[0] is not exp:
            self._view = (exp, ArmView(exp.model, exp.arm.body_ids, exp.arm.pose.qpos, self.camera_name))
        return self._view[1].camera(data)

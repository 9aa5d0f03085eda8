"""The Gymnasium environment for any serial arm: one natural-oscillation experiment per episode."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.experiment import FACTOR_HIGH, FACTOR_LOW, ArmExperiment
from osc_env.core.scoring import DEFAULT_FALL_PENALTY, check_fall_penalty, reward
from osc_env.plant.config import ExperimentConfig
from osc_env.plant.result import ExperimentResult

OPTIONS = (
    "model",
    "arm",
    "pose",
    "start",
    "push",
    "joint_limits",
    "armature",
    "timestep",
    "steps",
    "integrator",
    "fall_window",
    "damping",
    "frictionloss",
    "fall_penalty",
    "render_mode",
    "width",
    "height",
)


class OscIdArmEnv(gym.Env):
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
    can see: those with G_b != 0 at the pose (computed, not listed). A body
    whose gravity torque does not change to first order about q* (a body
    that only a vertical joint axis turns, like the UR5e's shoulder_link and
    the iiwa's link1) adds no stiffness: its factor changes neither the
    frequency nor the fall, so no experiment of this kind can identify it;
    it is searched but not scored. Actions outside the box, of the wrong
    shape or not finite raise ValueError.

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
    the first loaded joint). q* is the `pose` option, else the model's first
    keyframe, else the arm's `upright_pose`, else found from `start` by
    damped Newton on MuJoCo's gravity torques (ValueError if none is found).
    Nothing is random.

    ## Episode End

    One step runs the whole experiment: `terminated=True`, `truncated=False`.
    The arm has fallen once its moving bodies have lost the potential energy
    of tipping as a whole about the pivot by more than `fall_window`
    (default 90 degrees), or the state stops being finite; see
    `osc_env.arm.experiment`.

    ## Info

    From `step`: `periods`, `frequency`, `below_one_period`, `amplitude`
    (each (n,)), `fell`, `fall_step`, `steps_run`, `factors`,
    `factor_error` (f - 1), `max_identifiable_error` (max |f - 1| over the
    identifiable factors), `linear_frequency` (linear-theory modal
    frequencies, rad/s, 0 for unstable and neutral modes), `identifiable`.

    ## Arguments

    `gym.make("OscId-arm", model=..., **kwargs)`, or `gym.make("OscId-ur5e")`,
    `gym.make("OscId-iiwa14")`:

    | Argument      | Default    | Meaning                                                     |
    |---------------|------------|-------------------------------------------------------------|
    | model         | None       | MJCF path or text of the arm (or give `arm`)                |
    | arm           | None       | a shipped arm ("ur5e", "iiwa14") or a parameters JSON path  |
    | pose          | None       | q* (n,), an exact upright equilibrium                       |
    | start         | None       | start of the Newton search for q* (default: the arm's note, or zeros) |
    | push          | None       | initial joint velocities (n,) (rad/s)                       |
    | joint_limits  | "refuse"   | "refuse": q* outside a joint range is a ValueError; "disable": run without limits |
    | armature      | None       | joint armature for `arm` (default: the parameters')        |
    | timestep      | 1/60       | seconds per step                                            |
    | steps         | 5000       | steps per experiment                                        |
    | integrator    | "euler"    | "euler", "rk4", "implicit", "implicitfast"                  |
    | fall_window   | pi / 2     | fall when the potential energy lost exceeds a rigid tip by this angle |
    | damping       | 0.0        | viscous joint damping (N m s / rad), replaces the model's  |
    | frictionloss  | 0.0        | Coulomb joint friction (N m), replaces the model's         |
    | fall_penalty  | 100.0      | P in the fall reward                                        |
    | render_mode   | None       | "rgb_array"                                                 |
    | width, height | 480, 480   | frame size                                                  |

    ## Version History

    * v0: initial release (`OscId-arm`, `OscId-ur5e`, `OscId-iiwa14`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, **kwargs: Any) -> None:
        unknown = sorted(set(kwargs) - set(OPTIONS))
        if unknown:
            raise ValueError(f"unknown option(s) {unknown}; valid options are {list(OPTIONS)}")
        model, arm = kwargs.get("model"), kwargs.get("arm")
        if (model is None) == (arm is None):
            raise ValueError("give exactly one of model (MJCF path or text) and arm (a shipped arm or JSON path)")
        self.config = ExperimentConfig(
            timestep=kwargs.get("timestep", 1 / 60),
            steps=kwargs.get("steps", 5000),
            integrator=kwargs.get("integrator", "euler"),
            fall_window=kwargs.get("fall_window", math.pi / 2),
            damping=kwargs.get("damping", 0.0),
            frictionloss=kwargs.get("frictionloss", 0.0),
        )
        pose, start = kwargs.get("pose"), kwargs.get("start")
        if arm is not None:
            params = load_arm_params(arm)
            if pose is None and start is None:
                pose, start = params.get("upright_pose"), params.get("upright_start")
            armature = kwargs.get("armature")
            model = make_arm_model(
                params, timestep=self.config.timestep, integrator=self.config.integrator, armature=armature
            )
            self.arm_name = str(params.get("name", arm))
        else:
            if kwargs.get("armature") is not None:
                raise ValueError("armature applies to `arm`; set it in the MJCF for `model`")
            self.arm_name = Path(str(model)).stem if not str(model).lstrip().startswith("<") else "arm"
        self.experiment = ArmExperiment(
            model,
            self.config,
            pose=pose,
            start=start,
            push=kwargs.get("push"),
            joint_limits=kwargs.get("joint_limits", "refuse"),
        )
        self.fall_penalty = check_fall_penalty(kwargs.get("fall_penalty", DEFAULT_FALL_PENALTY))
        render_mode = kwargs.get("render_mode")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {render_mode!r}; choose None or 'rgb_array'")
        self.render_mode = render_mode
        self.width, self.height = int(kwargs.get("width", 480)), int(kwargs.get("height", 480))
        if not (1 <= self.width <= 1024 and 1 <= self.height <= 1024):
            raise ValueError(f"width and height must be in [1, 1024] pixels, got {self.width} x {self.height}")

        exp = self.experiment
        n = exp.n
        self.n_links = n
        self.factor_names = list(exp.factor_names)
        self.identifiable = exp.identifiable.copy()
        self.loaded = exp.arm.loaded.copy()
        self.action_space: spaces.Box = spaces.Box(FACTOR_LOW, FACTOR_HIGH, shape=(n,), dtype=np.float64)
        dt, steps = self.config.timestep, self.config.steps
        low = np.zeros(3 * n + 2, dtype=np.float32)
        high = np.concatenate([np.full(n, np.pi / dt), np.full(n, steps), np.full(n, 2 * np.pi), [1.0, 1.0]]).astype(
            np.float32
        )
        self.observation_space: spaces.Box = spaces.Box(low, high, dtype=np.float32)
        self._renderer: mujoco.Renderer | None = None
        self._qpos = exp.arm.pose.qpos.copy()
        self.last_result: ExperimentResult | None = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        self.last_result = None
        self._qpos = self.experiment.arm.pose.qpos.copy()
        return np.zeros(self.observation_space.shape, dtype=np.float32), {"pose": self._qpos.copy()}

    def check_action(self, action: Any) -> np.ndarray:
        """The action as an (n,) float64 array inside the box, or a ValueError."""
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"action must be {self.n_links} mass factors, got {action!r}") from exc
        if a.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape} ({', '.join(self.factor_names)}), "
                f"got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {a.tolist()}")
        outside = (a < FACTOR_LOW) | (a > FACTOR_HIGH)
        if outside.any():
            bad = {self.factor_names[i]: float(a[i]) for i in np.flatnonzero(outside)}
            raise ValueError(f"action outside the box [{FACTOR_LOW}, {FACTOR_HIGH}]: {bad}")
        return a

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = self.check_action(action)
        result = self.experiment.run(a, record=self.render_mode is not None)
        if result.qpos is not None:
            self._qpos = self.experiment.arm.pose.qpos + result.qpos[-1]
        self.last_result = result
        return self.observe(result), self.score(result), True, False, self.describe(result)

    def observe(self, result: ExperimentResult) -> np.ndarray:
        """The observation for one result, (3n + 2,) float32, clipped to the space."""
        survived = result.steps_run / self.config.steps if result.fell else 1.0
        obs = np.concatenate(
            [result.frequency, result.periods, result.amplitude, [float(result.fell), survived]]
        ).astype(np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def score(self, result: ExperimentResult) -> float:
        return float(reward(result, steps=self.config.steps, fall_penalty=self.fall_penalty))

    def describe(self, result: ExperimentResult) -> dict[str, Any]:
        """The `info` dict for one result."""
        err = result.factors - 1.0
        return {
            "periods": result.periods,
            "frequency": result.frequency,
            "below_one_period": result.below_one_period,
            "amplitude": result.amplitude,
            "fell": bool(result.fell),
            "fall_step": result.fall_step,
            "steps_run": int(result.steps_run),
            "factors": result.factors,
            "factor_error": err,
            "max_identifiable_error": float(np.max(np.abs(err[self.identifiable]))),
            "linear_frequency": self.experiment.arm.linear_frequencies(result.factors),
            "identifiable": self.identifiable.copy(),
        }

    def render(self) -> np.ndarray | None:
        """A frame of the arm at the end of the last experiment (at q* before any)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to gym.make")
            return None
        return self.render_state(self._qpos)

    def render_state(self, qpos: np.ndarray) -> np.ndarray:
        """A (height, width, 3) uint8 frame of the arm at joint angles `qpos`."""
        m = self.experiment.model
        if self._renderer is None:
            self._renderer = mujoco.Renderer(m, height=self.height, width=self.width)
        data = mujoco.MjData(m)
        data.qpos[:] = qpos
        mujoco.mj_forward(m, data)
        self._renderer.update_scene(data, camera="side" if m.ncam > 0 else -1)
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

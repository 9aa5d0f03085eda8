"""The Gymnasium environment: one natural-oscillation experiment per episode."""

from __future__ import annotations

import atexit
import weakref
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from osc_env.chain.dynamics import factor_names, n_factors
from osc_env.chain.experiment import Experiment
from osc_env.chain.robot import ChainParams
from osc_env.core import gl as _gl
from osc_env.core.checks import as_real_array, check_int, check_real, show
from osc_env.core.scoring import DEFAULT_FALL_PENALTY, check_fall_penalty, max_gravity_error, reward
from osc_env.plant.config import ExperimentConfig
from osc_env.plant.result import ExperimentResult

_CFG = ExperimentConfig()  # the one place of the experiment options' defaults

FACTOR_LOW = 0.5
FACTOR_HIGH = 2.5

#: The paper's factor names, by number of links, in our action order.
PAPER_NAMES: dict[int, list[str]] = {
    1: ["f_m"],
    2: ["f_m2", "f_m3", "f_m1"],
    3: ["f_m1", "f_m2", "f_m3", "f_m5", "f_m4"],
}

#: Renderers alive, closed at exit while the GL libraries are still loaded (OSMesa's teardown
#: otherwise prints a ctypes traceback from `Renderer.__del__`).
_RENDERERS: weakref.WeakSet[mujoco.Renderer] = weakref.WeakSet()


@atexit.register
def _close_renderers() -> None:
    for renderer in list(_RENDERERS):
        renderer.close()


class OscIdEnv(gym.Env):
    """Identify a chain's mass factors by minimising its natural oscillation.

    ## Description

    A planar n-link arm stands upright (an inverted pendulum) in the vertical
    x-z plane, torque-controlled at every hinge. The action is a vector of
    *mass factors* that scale the lumped parameters of a closed-form model;
    the episode sends each joint the compensation that this model says cancels
    gravity and the Coriolis/centrifugal forces, gives the arm a small push
    and lets it run for `steps` steps. Factors above the truth make the arm
    oscillate about upright (larger error, higher frequency); a gravity
    factor below the truth makes it fall. With factors relative to the true
    robot, the optimum is every factor = 1.0: the lowest frequency that does
    not fall. Implements Jamisola & Dadios (2009), see docs/method.md.

    ## Action Space

    `Box(0.5, 2.5, (2n - 1,), float64)`, order `[f_g1 .. f_gn, f_c2 .. f_cn]`.
    f_g[a] scales phi_a = m_a c_a + l_a M_a (link a's gravity parameter);
    f_c[b] scales the couplings H_ab = l_a phi_b with links a < b (the
    Coriolis/centrifugal terms). float64 keeps a resolution far below 1e-7.

    | Index | Factor | Meaning                             | 1-DOF paper | 2-DOF paper | 3-DOF paper |
    |-------|--------|-------------------------------------|-------------|-------------|-------------|
    | 0     | f_g1   | gravity parameter of link 1         | f_m         | f_m2        | f_m1        |
    | 1     | f_g2   | gravity parameter of link 2         |             | f_m3        | f_m2        |
    | 2     | f_g3   | gravity parameter of link 3         |             |             | f_m3        |
    | n     | f_c2   | coupling of link 2 to link 1 (H_12) |             | f_m1        | f_m5        |
    | n + 1 | f_c3   | coupling of link 3 to 1, 2          |             |             | f_m4        |

    (For 2-DOF the indices are f_g1 = 0, f_g2 = 1, f_c2 = 2; for 3-DOF f_g1..3 =
    0..2, f_c2 = 3, f_c3 = 4.) Actions outside the box, of the wrong shape or
    not finite raise `ValueError`.

    ## Observation Space

    `Box(float32, (3n + 2,))`, the measurement of the last experiment:

    | Index       | Observation                                        | Bounds        |
    |-------------|----------------------------------------------------|---------------|
    | 0 .. n-1    | per-joint frequency (rad/s), quarter-period events | [0, pi / dt]  |
    | n .. 2n-1   | per-joint periods (half the sign changes of q)     | [0, steps]    |
    | 2n .. 3n-1  | per-joint peak amplitude abs(q) (rad)              | [0, 2 pi]     |
    | 3n          | fell (0 or 1)                                      | [0, 1]        |
    | 3n + 1      | fraction of the horizon run before the fall, 1 if it stood | [0, 1] |

    At reset, before any experiment, the observation is all zeros.

    ## Rewards

    Standing: `-mean(frequency)` over joints (the paper watched link 1; for
    a modal oscillation every joint has the same frequency). Fallen:
    `-fall_penalty * (2 - fall_step / steps)`, in [-2 P, -P), so an earlier
    fall is worse and the infeasible side still has a slope. Always finite.

    ## Starting State

    Upright (q = 0) at rest; the push sets the initial joint velocities
    (default joint 1 at 0.01 rad/s). Nothing is random in the default env.
    With `randomize > 0` each reset draws a new true robot from
    `self.np_random` (the factors stay relative to it, so the optimum stays
    1.0; `info["true_params"]` reports it). With sensor noise each step draws
    the noise seed from `self.np_random`. Realism options are described in
    `ExperimentConfig`: the controller and the measurement see the noisy,
    delayed readings; the fall rule reads the true state.

    ## Episode End

    One step: `step(action)` runs the whole experiment and returns
    `terminated=True`. `truncated` is always False.

    ## Info

    From `step`: `periods`, `frequency`, `below_one_period`, `amplitude` (each
    (n,)), `fell`, `fall_step` (the 1-based step of the fall, 0 when it stood: an int
    either way, so that vector envs can batch it), `steps_run`, `factors`,
    `factor_error` (f - 1 per factor), `max_gravity_error` (max abs(f_g - 1)),
    `linear_frequency` (linear-theory modal frequencies for the action,
    rad/s, 0 for unstable modes), `true_params`; with `record=True` also
    `qpos` and `qvel`, the joint readings the sensors saw, (T + 1, n) up to
    the fall.

    `env.unwrapped.experiment` (read-only) is the experiment of the current
    true robot, for running batches outside `step`.

    ## Arguments

    `gym.make("OscId-3dof", **kwargs)`; the defaults are `ExperimentConfig`'s
    (`inspect.signature(OscIdEnv)` shows them). An unknown option is a
    `TypeError` naming it.

    | Argument      | Default         | Meaning                                               |
    |---------------|-----------------|-------------------------------------------------------|
    | n_links       | from the id     | number of links (any n >= 1)                          |
    | lengths       | 1.0             | l_k (m), scalar or one per link                       |
    | masses        | 1.0             | m_k (kg)                                              |
    | coms          | l / 2           | c_k, centre of mass from joint k (m)                  |
    | inertias      | m l^2 / 12      | I_k about the centre of mass (kg m^2)                 |
    | timestep      | 1/60            | seconds per step                                      |
    | steps         | 5000            | steps per experiment                                  |
    | integrator    | "euler"         | "euler" (semi-implicit), "rk4", "implicit", "implicitfast" |
    | fall_window   | pi / 2          | fall when an absolute link angle leaves +-window (rad) |
    | push          | [0.01, 0, ...]  | initial joint velocities (rad/s)                      |
    | tip_impulse   | None            | (x, z) impulse at the tip (N s), instead of `push`     |
    | fall_penalty  | 100.0           | P in the fall reward                                  |
    | damping       | 0.0             | viscous joint damping (N m s / rad)                   |
    | frictionloss  | 0.0             | Coulomb joint friction (N m)                          |
    | torque_limit  | None            | motor torque limit (N m); None: unlimited             |
    | angle_noise   | 0.0             | std of joint-angle reading noise (rad), seeded        |
    | rate_noise    | 0.0             | std of joint-rate reading noise (rad/s), seeded       |
    | torque_noise  | 0.0             | std of noise on every applied torque (N m), seeded    |
    | delay         | 0               | control delay (steps, < steps, <= 1000); see docs/method.md section 6 |
    | hysteresis    | 3.0             | crossing band in noise std (at least the motion floor, `plant.measure`) |
    | engine        | "mujoco"        | "mujoco" (the reference) or "compiled" (`osc_env.chain.compiled`, faster) |
    | randomize     | 0.0             | r: each reset draws masses, lengths, coms within +-r of nominal |
    | record        | False           | put the readings `qpos`, `qvel` ((T+1, n), up to the fall) in `step`'s info |
    | render_mode   | None            | "rgb_array" for MuJoCo frames ("human" is refused)    |
    | width, height | 480, 480        | frame size                                            |

    ## Version History

    * v0: initial release (`OscId-1dof`, `OscId-2dof`, `OscId-3dof`), with
      the realism options (friction, damping, torque limit, sensor noise,
      delay, randomised robots).
    """

    # A property, not a class attribute: `gym.make` then passes render_mode="human" to __init__,
    # which refuses it in one line, instead of wrapping the env in HumanRendering (a pygame window
    # that fails on first render without a display).
    @property
    def metadata(self) -> dict[str, Any]:  # type: ignore[override]
        config = self.__dict__.get("config")
        fps = 60 if config is None else max(1, round(1 / config.timestep))
        return {"render_modes": ["rgb_array"], "render_fps": fps}

    def __init__(
        self,
        n_links: int = 3,
        *,
        lengths: float | Sequence[float] | None = None,
        masses: float | Sequence[float] | None = None,
        coms: float | Sequence[float] | None = None,
        inertias: float | Sequence[float] | None = None,
        timestep: float = _CFG.timestep,
        steps: int = _CFG.steps,
        integrator: str = _CFG.integrator,
        fall_window: float = _CFG.fall_window,
        push: Sequence[float] | None = None,
        tip_impulse: Sequence[float] | None = None,
        fall_penalty: float = DEFAULT_FALL_PENALTY,
        damping: float = _CFG.damping,
        frictionloss: float = _CFG.frictionloss,
        torque_limit: float | None = _CFG.torque_limit,
        angle_noise: float = _CFG.angle_noise,
        rate_noise: float = _CFG.rate_noise,
        torque_noise: float = _CFG.torque_noise,
        delay: int = _CFG.delay,
        hysteresis: float = _CFG.hysteresis,
        engine: str = _CFG.engine,
        randomize: float = 0.0,
        record: bool = False,
        render_mode: str | None = None,
        width: int = 480,
        height: int = 480,
    ) -> None:
        self.nominal = ChainParams.make(n_links, lengths=lengths, masses=masses, coms=coms, inertias=inertias)
        self._rod_inertia = inertias is None
        self.config = ExperimentConfig(
            timestep=timestep,
            steps=steps,
            integrator=integrator,
            fall_window=fall_window,
            damping=damping,
            frictionloss=frictionloss,
            torque_limit=torque_limit,
            angle_noise=angle_noise,
            rate_noise=rate_noise,
            torque_noise=torque_noise,
            delay=delay,
            hysteresis=hysteresis,
            engine=engine,
        )
        self.fall_penalty = check_fall_penalty(fall_penalty)
        self.randomize = check_real(
            "randomize", randomize, low=0.0, high=0.5, high_open=True, constraint="a relative spread in [0, 0.5)"
        )
        if not isinstance(record, bool):
            raise ValueError(f"record must be True or False, got {record!r}")
        self.record = record
        self._push: Sequence[float] | None = push
        self._impulse = tip_impulse
        if self._push is not None and self._impulse is not None:
            raise ValueError("give either push or tip_impulse, not both")
        self._renderer: mujoco.Renderer | None = None
        self._build(self.nominal)
        if render_mode == "human":
            raise ValueError(
                "unknown render_mode 'human': OscId has no on-screen viewer; choose None or 'rgb_array' "
                "(frames of one experiment: record=True and osc_env.plotting.save_animation)"
            )
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"unknown render_mode {show(render_mode)}; choose None or 'rgb_array'")
        self.render_mode = render_mode
        self.width = check_int("width", width, low=1, high=1024, unit=" pixels")
        self.height = check_int("height", height, low=1, high=1024, unit=" pixels")

        n = self.nominal.n
        self.n_links = n
        self.factor_names = factor_names(n)
        self.action_space: spaces.Box = spaces.Box(FACTOR_LOW, FACTOR_HIGH, shape=(n_factors(n),), dtype=np.float64)
        dt, steps = self.config.timestep, self.config.steps
        low = np.zeros(3 * n + 2, dtype=np.float32)
        high = np.concatenate(
            [np.full(n, np.pi / dt), np.full(n, steps), np.full(n, 2 * np.pi), [1.0, 1.0]]
        ).astype(np.float32)
        self.observation_space: spaces.Box = spaces.Box(low, high, dtype=np.float32)
        self.last_result: ExperimentResult | None = None

    def _build(self, params: ChainParams) -> None:
        """Make `params` the true robot: plant, model and push."""
        self.params = params
        self._experiment = Experiment(params, self.config, push=self._push)
        if self._impulse is not None:
            self._experiment.push = self._experiment.tip_impulse_push(self._impulse)
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    @property
    def experiment(self) -> Experiment:
        """The experiment of the current true robot (read-only; rebuilt at reset when `randomize` > 0).

        The public way to run this env's experiments without Gymnasium's
        step: `env.unwrapped.experiment.run_batch(factors)` (the vector env,
        `search.objective.Objective` and the command line use it). Its
        `params` are the true robot: privileged, for scoring and baselines.
        """
        return self._experiment

    def draw_robot(self) -> ChainParams:
        """A true robot drawn around the nominal one from `self.np_random`.

        Masses, lengths and centres of mass (as a fraction of the length) are
        each scaled by an independent uniform draw in [1 - r, 1 + r]; the
        inertias follow the rod formula m l^2 / 12 unless they were given,
        in which case they are scaled the same way.
        """
        r, nom, n = self.randomize, self.nominal, self.nominal.n

        def scale() -> np.ndarray:
            return self.np_random.uniform(1 - r, 1 + r, n)

        lengths = nom.lengths * scale()
        masses = nom.masses * scale()
        coms = nom.coms / nom.lengths * lengths * scale()
        inertias = masses * lengths**2 / 12 if self._rod_inertia else nom.inertias * scale()
        return ChainParams.make(n, lengths=lengths, masses=masses, coms=coms, inertias=inertias)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        self.last_result = None
        if self.randomize > 0:
            self._build(self.draw_robot())
        mujoco.mj_resetData(self.experiment.model, self.experiment.data)
        return np.zeros(self.observation_space.shape, dtype=np.float32), {"true_params": self.params.as_dict()}

    def noise_seed(self, rng: np.random.Generator | None = None) -> int | None:
        """A seed for the next experiment's noise, from `rng` (default `self.np_random`); None without noise."""
        if not self.config.noisy:
            return None
        return int((self.np_random if rng is None else rng).integers(2**63 - 1))

    def check_action(self, action: Any) -> np.ndarray:
        """The action as a (2n - 1,) float64 array inside the box, or a ValueError."""
        a = as_real_array("action", action, what=f"{self.action_space.shape[0]} mass factors")
        if a.shape != self.action_space.shape:
            raise ValueError(
                f"action must have shape {self.action_space.shape} ({', '.join(self.factor_names)}), "
                f"got shape {a.shape}"
            )
        if not np.all(np.isfinite(a)):
            raise ValueError(f"action must be finite, got {show(action)}")
        outside = (a < FACTOR_LOW) | (a > FACTOR_HIGH)
        if outside.any():
            bad = {self.factor_names[i]: float(a[i]) for i in np.flatnonzero(outside)}
            raise ValueError(f"action outside the box [{FACTOR_LOW}, {FACTOR_HIGH}]: {bad}")
        return a

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = self.check_action(action)
        result = self.experiment.run(a, seed=self.noise_seed(), record=self.record)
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
        info: dict[str, Any] = {
            "periods": result.periods,
            "frequency": result.frequency,
            "below_one_period": result.below_one_period,
            "amplitude": result.amplitude,
            "fell": bool(result.fell),
            "fall_step": 0 if result.fall_step is None else int(result.fall_step),
            "steps_run": int(result.steps_run),
            "factors": result.factors,
            "factor_error": err,
            "max_gravity_error": max_gravity_error(result.factors, self.experiment.space),
            "linear_frequency": self.experiment.lumped.linear_frequencies(result.factors),
            "true_params": self.params.as_dict(),
        }
        if self.record:
            info["qpos"], info["qvel"] = result.qpos, result.qvel
        return info

    def render(self) -> np.ndarray | None:
        """A frame of the arm in its current state (end of the last experiment)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to gym.make")
            return None
        return self.render_state(self.experiment.data.qpos)

    def render_state(self, qpos: np.ndarray) -> np.ndarray:
        """A (height, width, 3) uint8 frame of the arm at joint angles `qpos`."""
        exp = self.experiment
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(exp.model, height=self.height, width=self.width)
            except Exception as exc:  # FatalError, RuntimeError or ImportError from the GL backend
                raise RuntimeError(_gl.render_error(exc)) from exc
            _RENDERERS.add(self._renderer)
        data = mujoco.MjData(exp.model)
        data.qpos[:] = qpos
        mujoco.mj_forward(exp.model, data)
        self._renderer.update_scene(data, camera="side")
        return self._renderer.render().copy()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the renderer (an OpenGL context); the copy opens its own on first render."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

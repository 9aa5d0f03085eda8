"""The one base of the OscId envs: one natural-oscillation experiment per episode, on any plant.

`OscIdBaseEnv` owns everything the chain env (`osc_env.envs.chain.OscIdEnv`)
and the arm env (`osc_env.envs.arm.OscIdArmEnv`) share: the option checks
(every option through `osc_env.core.checks`, one line naming the bad value),
the spaces, `check_action`, seeding (`reset(seed=...)` seeds `np_random`,
which draws the randomised truth and every experiment's noise seed),
`step`, `observe`, `score`, the shared info keys (`describe`), rendering
(`render_mode="human"` refused in one line) and the memory bound of
`record=True`. A subclass builds its plant (an
`osc_env.plant.protocol.PlantExperiment`), draws a randomised one, and adds
its own info keys. Each env's signature is explicit: its own options, then
the shared ones (`SHARED_OPTIONS`, added by `with_shared_options`), so an
unknown option is a TypeError.
"""

from __future__ import annotations

import abc
import atexit
import dataclasses
import functools
import inspect
import weakref
from collections.abc import Callable, Mapping
from typing import Any, Generic, TypeVar

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from osc_env.core import gl as _gl
from osc_env.core.checks import as_real_array, check_int, show
from osc_env.core.scoring import DEFAULT_FALL_PENALTY, check_fall_penalty, max_gravity_error, reward
from osc_env.plant.config import ExperimentConfig
from osc_env.plant.protocol import FACTOR_HIGH, FACTOR_LOW, PlantExperiment, check_randomize, check_record
from osc_env.plant.result import ExperimentResult

#: The largest frame side (pixels): the models' offscreen buffers are 1024 x 1024.
MAX_FRAME = 1024

#: Renderers alive, closed at exit while the GL libraries are still loaded (OSMesa's teardown
#: otherwise prints a ctypes traceback from `Renderer.__del__`).
_RENDERERS: weakref.WeakSet[mujoco.Renderer] = weakref.WeakSet()


@atexit.register
def _close_renderers() -> None:
    for renderer in list(_RENDERERS):
        renderer.close()


@dataclasses.dataclass(frozen=True)
class EnvOptions:
    """The options every OscId env takes besides the experiment's (`ExperimentConfig`), with their defaults.

    Declarations only: `OscIdBaseEnv._setup` checks them.
    """

    fall_penalty: float = DEFAULT_FALL_PENALTY
    randomize: float = 0.0
    record: bool = False
    render_mode: str | None = None
    width: int = 480
    height: int = 480


#: The options every env takes after its own, in signature order: the experiment's, then the env's.
SHARED_OPTIONS = (*dataclasses.fields(ExperimentConfig), *dataclasses.fields(EnvOptions))


def with_shared_options(init: Callable[..., None]) -> Callable[..., None]:
    """An env's `__init__` from `init(self, <its own options>, *, shared)`: its own options, then every shared one.

    The signature is explicit: `inspect.signature(cls)` lists the env's own
    options and then each of `SHARED_OPTIONS`, keyword-only with its
    default. A call is bound to that signature as Python binds any call, so
    an unknown, repeated or missing option is Python's TypeError naming it;
    `init` gets the shared options as one mapping, by name (`_setup` reads it).
    """
    own = list(inspect.signature(init).parameters.values())
    if own[-1].name != "shared" or own[-1].kind is not inspect.Parameter.KEYWORD_ONLY:
        raise TypeError(f"{init.__qualname__} must end with a keyword-only parameter `shared`")
    names = [f.name for f in SHARED_OPTIONS]
    shared = [
        inspect.Parameter(f.name, inspect.Parameter.KEYWORD_ONLY, default=f.default, annotation=f.type)
        for f in SHARED_OPTIONS
    ]
    signature = inspect.Signature([*own[:-1], *shared], return_annotation="None")

    @functools.wraps(init)
    def __init__(*args: Any, **kwargs: Any) -> None:
        try:
            bound = signature.bind(*args, **kwargs)
        except TypeError as exc:  # as Python words it for a plain signature
            raise TypeError(f"{init.__qualname__}() {exc}") from None
        bound.apply_defaults()
        given = bound.arguments
        init(**{k: v for k, v in given.items() if k not in names}, shared={k: given[k] for k in names})

    __init__.__signature__ = signature  # type: ignore[attr-defined]
    return __init__


def config_of(options: Mapping[str, Any]) -> ExperimentConfig:
    """The `ExperimentConfig` of an env's shared options (by name, `SHARED_OPTIONS`): every config field."""
    return ExperimentConfig(**{f.name: options[f.name] for f in dataclasses.fields(ExperimentConfig)})


def check_render_mode(render_mode: object) -> str | None:
    """None or "rgb_array"; "human" and anything else refused in one line."""
    if render_mode == "human":
        raise ValueError(
            "unknown render_mode 'human': OscId has no on-screen viewer; choose None or 'rgb_array' "
            "(frames of one experiment: record=True and osc_env.plotting.save_animation)"
        )
    if render_mode is not None and render_mode != "rgb_array":
        raise ValueError(f"unknown render_mode {show(render_mode)}; choose None or 'rgb_array'")
    return render_mode


P = TypeVar("P", bound=PlantExperiment)


class OscIdBaseEnv(gym.Env, abc.ABC, Generic[P]):
    """One natural-oscillation experiment per episode on a plant (a `PlantExperiment` of type P); see the subclasses'
    specs."""

    # A property, not a class attribute: `gym.make` then passes render_mode="human" to __init__,
    # which refuses it in one line, instead of wrapping the env in HumanRendering (a pygame window
    # that fails on first render without a display).
    @property
    def metadata(self) -> dict[str, Any]:  # type: ignore[override]
        config = self.__dict__.get("config")
        fps = 60 if config is None else max(1, round(1 / config.timestep))
        return {"render_modes": ["rgb_array"], "render_fps": fps}

    def _setup(self, options: Mapping[str, Any]) -> None:
        """Check the shared options (`SHARED_OPTIONS`, by name), before any plant is built."""
        self.render_mode = check_render_mode(options["render_mode"])
        self.width = check_int("width", options["width"], low=1, high=MAX_FRAME, unit=" pixels")
        self.height = check_int("height", options["height"], low=1, high=MAX_FRAME, unit=" pixels")
        self.config = config_of(options)
        self.fall_penalty = check_fall_penalty(options["fall_penalty"])
        self.randomize = check_randomize(options["randomize"])
        self.record = check_record(options["record"], 1, self.config.steps, 1)
        self._renderer: mujoco.Renderer | None = None
        self.last_result: ExperimentResult | None = None

    def _set_plant(self, experiment: P) -> None:
        """Make `experiment` the current plant (at construction, and at each reset that draws a new truth)."""
        self._experiment = experiment
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self._render_qpos = self.rest_qpos()

    def _make_spaces(self) -> None:
        """The action box and the observation space of the current plant."""
        exp = self._experiment
        n = exp.n
        self.n_links = n
        self.factor_names = exp.factor_names
        check_record(self.record, 1, self.config.steps, n)
        self.action_space: spaces.Box = spaces.Box(FACTOR_LOW, FACTOR_HIGH, shape=(exp.n_factors,), dtype=np.float64)
        dt, steps = self.config.timestep, self.config.steps
        low = np.zeros(3 * n + 2, dtype=np.float32)
        high = np.concatenate([np.full(n, np.pi / dt), np.full(n, steps), np.full(n, 2 * np.pi), [1.0, 1.0]]).astype(
            np.float32
        )
        self.observation_space: spaces.Box = spaces.Box(low, high, dtype=np.float32)

    @property
    def experiment(self) -> P:
        """The experiment of the current true plant (read-only; redrawn at reset when `randomize` > 0).

        The public way to run this env's experiments without Gymnasium's
        step: `env.unwrapped.experiment.run_batch(factors)` (the vector env,
        `search.objective.Objective` and the command line use it). Its true
        parameters are privileged: for scoring and baselines.
        """
        return self._experiment

    @abc.abstractmethod
    def draw_plant(self) -> P:
        """A true plant drawn around the nominal one from `self.np_random` (each reset with `randomize` > 0)."""

    @abc.abstractmethod
    def rest_qpos(self) -> np.ndarray:
        """The joint angles the plant stands at before an experiment (for rendering)."""

    def plant_info(self, result: ExperimentResult) -> dict[str, Any]:
        """The plant's own info keys for one result (none by default)."""
        return {}

    def reset_info(self) -> dict[str, Any]:
        """The info of `reset`: the true parameters."""
        return {"true_params": self._experiment.true_params()}

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        if options:
            raise ValueError(f"reset takes no options, got {sorted(options)}")
        self.last_result = None
        if self.randomize > 0:
            self._set_plant(self.draw_plant())
        self._render_qpos = self.rest_qpos()
        return np.zeros(self.observation_space.shape, dtype=np.float32), self.reset_info()

    def noise_seed(self, rng: np.random.Generator | None = None) -> int | None:
        """A seed for the next experiment's noise, from `rng` (default `self.np_random`); None without noise."""
        if not self.config.noisy:
            return None
        return int((self.np_random if rng is None else rng).integers(2**63 - 1))

    def check_action(self, action: Any) -> np.ndarray:
        """The action as a float64 array of the action space's shape inside the box, or a ValueError."""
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
        """Run one whole experiment at the mass factors `action`; the episode ends (`terminated=True`).

        A step needs no reset before it: every experiment starts from the same
        upright rest and push, and nothing of one carries into the next, so a
        second `step` without `reset` is a fresh experiment on the same robot
        (its noise seed the next draw of `np_random`). `reset` re-seeds
        `np_random` and, with `randomize`, draws a new robot.
        """
        a = self.check_action(action)
        keep = self.record or self.render_mode is not None  # a frame shows the state the readings end at
        result = self._experiment.run(a, seed=self.noise_seed(), record=keep)
        if result.qpos is not None:
            self._render_qpos = self.rest_qpos() + result.qpos[-1]
        if not self.record:
            result = dataclasses.replace(result, qpos=None, qvel=None)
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
        """The reward of one result (`osc_env.core.scoring.reward`)."""
        return float(reward(result, steps=self.config.steps, fall_penalty=self.fall_penalty))

    def describe(self, result: ExperimentResult) -> dict[str, Any]:
        """The `info` dict for one result: the shared keys, then the plant's own (`plant_info`)."""
        exp = self._experiment
        info: dict[str, Any] = {
            "periods": result.periods,
            "frequency": result.frequency,
            "below_one_period": result.below_one_period,
            "amplitude": result.amplitude,
            "fell": bool(result.fell),
            "fall_step": 0 if result.fall_step is None else int(result.fall_step),
            "fall_reason": result.fall_reason,
            "steps_run": int(result.steps_run),
            "factors": result.factors,
            "factor_error": result.factors - 1.0,
            "max_gravity_error": max_gravity_error(result.factors, exp.space),
            "linear_frequency": exp.linear_frequencies(result.factors),
            "true_params": exp.true_params(),
        }
        info.update(self.plant_info(result))
        if self.record:
            info["qpos"], info["qvel"] = result.qpos, result.qvel
        return info

    def render(self) -> np.ndarray | None:
        """A frame of the plant at the end of the last experiment (standing, before any)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode; pass render_mode='rgb_array' to gym.make")
            return None
        return self.render_state(self._render_qpos)

    def render_state(self, qpos: np.ndarray) -> np.ndarray:
        """A (height, width, 3) uint8 frame of the plant at joint angles `qpos`."""
        m = self._experiment.model
        if self._renderer is None:
            try:
                self._renderer = mujoco.Renderer(m, height=self.height, width=self.width)
            except Exception as exc:  # FatalError, RuntimeError or ImportError from the GL backend
                raise RuntimeError(_gl.render_error(exc)) from exc
            _RENDERERS.add(self._renderer)
        data = mujoco.MjData(m)
        data.qpos[:] = qpos
        mujoco.mj_forward(m, data)
        self._renderer.update_scene(data, camera=self.render_camera(data))
        return self._renderer.render().copy()

    def render_camera(self, data: mujoco.MjData) -> mujoco.MjvCamera | int:
        """The camera of a frame of `data` (after mj_forward): the model's "side" camera (-1, the free camera,
        if it has none)."""
        return int(mujoco.mj_name2id(self._experiment.model, mujoco.mjtObj.mjOBJ_CAMERA, "side"))

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self) -> dict[str, Any]:
        """Pickle without the renderer (an OpenGL context); the copy opens its own on first render."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

"""The experiment's options: clock, fall rule and realism, with their defaults in one place.

`ExperimentConfig`'s fields, with their defaults, are the experiment options
every env takes (`osc_env.envs.base.SHARED_OPTIONS` puts them in the chain's
and the arm's signatures); the envs' other shared options (the fall penalty,
rendering, `randomize`, `record`) are `osc_env.envs.base.EnvOptions`, and
each env's own (its plant) are in its signature.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from osc_env.chain.robot import INTEGRATORS
from osc_env.core.checks import check_int, check_real, show
from osc_env.plant.measure import Meter, motion_bands

#: What steps the plant: MuJoCo (the reference) or numba (`osc_env.chain.compiled`, `osc_env.arm.compiled`).
ENGINES = ("mujoco", "compiled")
#: The integrators whose step the compiled engine reproduces: euler, and implicitfast, which for these
#: chains is the same step (its velocity derivative is the joint damping alone).
COMPILED_INTEGRATORS = ("euler", "implicitfast")
#: Bounds on what an experiment may ask for: its readings grow with `steps` (one experiment keeps
#: (steps + 1) x n angles and rates), and a batch holds `delay` x n x N pending torques.
MAX_STEPS = 1_000_000
MAX_DELAY = 1000
#: Plant steps per control update at most (`substeps`): each costs a MuJoCo step.
MAX_SUBSTEPS = 1000
#: Noise seeds are integers below 2**128 (what a SeedSequence takes in at full entropy).
MAX_SEED = 2**128 - 1

DEFAULT_PUSH = 0.01  # rad/s on joint 1, the push docs/method.md section 6 found resolves every cliff


@dataclass(frozen=True)
class ExperimentConfig:
    """Experiment clock, rules and realism options (all realism off by default).

    Attributes:
        timestep: seconds per step (default 1/60).
        steps: steps per experiment (default 5000, the paper's horizon, ~83 s).
        integrator: 'euler' (semi-implicit, default), 'rk4', 'implicit',
            'implicitfast'. RK4 with a held torque injects energy
            (docs/method.md section 8).
        fall_window: the arm has fallen when any absolute link angle leaves
            [-fall_window, fall_window] (rad, default pi / 2, at most pi).
            The rule reads the true state, not the noisy sensors.
        damping: viscous joint damping (N m s / rad), MuJoCo `damping`: one
            number for every joint, a sequence of one per joint (the arm envs
            only), or None (default) for the model's own (the arm's MJCF or
            URDF values; the planar chain's model has none, so 0).
        frictionloss: Coulomb joint friction (N m), MuJoCo `frictionloss`, in
            the same three forms as `damping`.
        substeps: plant steps per reading and control update (default 1):
            the plant runs `substeps` MuJoCo steps of `timestep / substeps`
            each with the compensation held (zero-order hold) between
            updates, the readings, the fall rule and the meter at every
            `timestep` (the arm envs only).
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
            once it has left a band of this many noise standard deviations,
            or the motion floor (1e-3 of the amplitude scale the push sets),
            whichever is larger (`osc_env.plant.measure`): a joint that never
            leaves the band has frequency 0.
        engine: 'mujoco' (default, the reference: MuJoCo steps the plant) or
            'compiled' (the same equations in numba, faster: `osc_env.chain.compiled`
            for chains, `osc_env.arm.compiled` for arms; it refuses frictionloss
            and the rk4 and implicit integrators, and an arm's model elements it
            does not reproduce).
    """

    timestep: float = 1 / 60
    steps: int = 5000
    integrator: str = "euler"
    fall_window: float = math.pi / 2
    damping: float | tuple[float, ...] | None = None
    frictionloss: float | tuple[float, ...] | None = None
    torque_limit: float | None = None
    angle_noise: float = 0.0
    rate_noise: float = 0.0
    torque_noise: float = 0.0
    delay: int = 0
    hysteresis: float = 3.0
    engine: str = "mujoco"
    substeps: int = 1

    def __post_init__(self) -> None:
        # Each number is kept as the Python int or float its check returns: a numpy scalar
        # (np.uint8(255) steps) would overflow in later arithmetic (steps + 1).
        def keep(name: str, value: object) -> None:
            object.__setattr__(self, name, value)

        keep("timestep", check_real("timestep", self.timestep, low=0.0, low_open=True, unit=" s"))
        keep("steps", check_int("steps", self.steps, low=1, high=MAX_STEPS))
        if not isinstance(self.integrator, str) or self.integrator not in INTEGRATORS:
            raise ValueError(f"unknown integrator {self.integrator!r}; choose one of {sorted(INTEGRATORS)}")
        keep(
            "fall_window",
            check_real(
                "fall_window", self.fall_window, low=0.0, low_open=True, high=math.pi, constraint="in (0, pi] rad"
            ),
        )
        keep("damping", check_joint_values("damping", self.damping, unit=" N m s/rad"))
        keep("frictionloss", check_joint_values("frictionloss", self.frictionloss, unit=" N m"))
        keep("substeps", check_int("substeps", self.substeps, low=1, high=MAX_SUBSTEPS))
        if self.torque_limit is not None:
            keep(
                "torque_limit",
                check_real("torque_limit", self.torque_limit, low=0.0, low_open=True, unit=" N m (or None)"),
            )
        keep("angle_noise", check_real("angle_noise", self.angle_noise, low=0.0, unit=" rad"))
        keep("rate_noise", check_real("rate_noise", self.rate_noise, low=0.0, unit=" rad/s"))
        keep("torque_noise", check_real("torque_noise", self.torque_noise, low=0.0, unit=" N m"))
        keep("delay", check_int("delay", self.delay, low=0, high=min(MAX_DELAY, self.steps - 1), unit=" steps"))
        keep("hysteresis", check_real("hysteresis", self.hysteresis, low=0.0, unit=" noise standard deviations"))
        if not isinstance(self.engine, str) or self.engine not in ENGINES:
            raise ValueError(f"unknown engine {show(self.engine)}; choose one of {list(ENGINES)}")
        if self.engine == "compiled":
            check_compiled(self)

    def joint_values(self, name: str, own: np.ndarray) -> np.ndarray:
        """The plant's (n,) per-joint `name` ("damping" or "frictionloss"): the option, or `own` (the model's) when
        it is None.

        Raises:
            ValueError: a per-joint sequence whose length is not n.
        """
        return joint_array(name, getattr(self, name), own)

    def uniform(self, name: str) -> float:
        """`name` ("damping" or "frictionloss") as the one number a planar chain takes: None is 0.

        Raises:
            ValueError: a per-joint sequence (the arm envs take those).
        """
        value = getattr(self, name)
        if isinstance(value, tuple):
            raise ValueError(
                f"{name} per joint is for the arm envs; give the planar chain one number, got {show(value)}"
            )
        return 0.0 if value is None else float(value)

    @property
    def sensor_noisy(self) -> bool:
        return self.angle_noise > 0 or self.rate_noise > 0

    @property
    def noisy(self) -> bool:
        """Any noise on: each experiment then needs a seed."""
        return self.sensor_noisy or self.torque_noise > 0

    def meter(self, q0: np.ndarray, qdot0: np.ndarray, push: np.ndarray, *, process: float | np.ndarray = 0.0) -> Meter:
        """A `Meter` for readings starting at (q0, qdot0), (n, N) each, with this config's bands.

        `push` is the (n, N) true push, which sets the motion floor, and `process` the (1, N) process noise
        (`bands`).
        """
        band_q, band_v = self.bands(push, process=process)
        return Meter(q0, qdot0, self.timestep, band_q=band_q, band_v=band_v)

    def bands(self, push: np.ndarray, *, process: float | np.ndarray = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The crossing bands of experiments with the (n, N) true pushes `push`: (1, N) for q and for qdot.

        The noise band or the motion floor, whichever is larger (`osc_env.plant.measure.motion_bands`); both
        engines measure with these. `process` ((1, N) or a scalar, rad/s) is each experiment's rate change per
        step from process noise, which joins the rate's noise band (the chain's
        `osc_env.chain.experiment.Experiment.process_noise`; 0 leaves the bands the reading noise's).
        """
        return motion_bands(
            push,
            self.timestep,
            angle_noise=self.angle_noise,
            rate_noise=self.rate_noise,
            hysteresis=self.hysteresis,
            process=process,
        )

    def model_options(self) -> dict[str, float | str | None]:
        """The options of `make_model` this config sets."""
        return {
            "timestep": self.timestep,
            "integrator": self.integrator,
            "damping": self.uniform("damping"),
            "frictionloss": self.uniform("frictionloss"),
            "torque_limit": self.torque_limit,
        }


def joint_array(name: str, value: float | tuple[float, ...] | None, own: np.ndarray) -> np.ndarray:
    """(n,) values of a checked `check_joint_values` value: `own` (the model's, (n,)) for None, one number for all
    joints, or the sequence, whose length must be n (a one-line ValueError otherwise)."""
    own = np.asarray(own, dtype=float)
    if value is None:
        return own.copy()
    if isinstance(value, tuple):
        if len(value) != len(own):
            raise ValueError(f"{name} must be one number or {len(own)} (one per joint), got {len(value)} numbers")
        return np.array(value, dtype=float)
    return np.full(len(own), float(value))


def check_joint_values(name: str, value: object, *, unit: str) -> float | tuple[float, ...] | None:
    """None, one finite number >= 0 (a float) or a non-empty sequence of them (a tuple), or a one-line ValueError."""
    if value is None:
        return None
    if isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, (str, bytes)) and np.ndim(value) == 1:
        if len(value) == 0:
            raise ValueError(f"{name} must be one finite number >= 0{unit} or one per joint, got an empty sequence")
        return tuple(check_real(f"{name}[{i}]", v, low=0.0, unit=unit) for i, v in enumerate(list(value)))
    return check_real(name, value, low=0.0, unit=unit)


def check_compiled(config: ExperimentConfig) -> None:
    """Refuse, in one ValueError, an option the compiled engines do not reproduce (both the chain's and the arm's;
    `osc_env.arm.compiled.check_compiled_arm` judges an arm's model besides)."""
    if config.integrator not in COMPILED_INTEGRATORS:
        raise ValueError(
            f"the compiled engine reproduces integrators {list(COMPILED_INTEGRATORS)} only, got "
            f"{config.integrator!r}; use engine='mujoco'"
        )
    friction = config.frictionloss
    if friction is not None and np.any(np.asarray(friction) > 0):
        raise ValueError(
            "the compiled engine does not reproduce frictionloss (MuJoCo's constraint solver), got "
            f"{show(friction)}; use engine='mujoco'"
        )


def check_seed(seed: object, noisy: bool) -> int | None:
    """A noise seed: a non-negative integer, required when sensor noise is on."""
    if seed is None:
        if noisy:
            raise ValueError("noise is on (angle_noise, rate_noise or torque_noise > 0): give a seed for the noise")
        return None
    return check_int("seed", seed, low=0, high=MAX_SEED)

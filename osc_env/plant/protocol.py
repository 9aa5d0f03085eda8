"""The experiment protocol: what every plant (the planar chain, any serial arm) offers the envs and the search.

A plant is one class that subclasses `PlantExperiment`: its factor space, its
`ExperimentConfig` (the one set of option defaults), `run` and `run_batch`
(one or N experiments, `ExperimentResult`s with the readings when
`record=True`), the linear theory (`linear_frequencies`) and the true
model's parameters (`true_params`). `osc_env.chain.experiment.Experiment` and
`osc_env.arm.experiment.ArmExperiment` are the two; the envs
(`osc_env.envs.base.OscIdBaseEnv`), the vector env and `search.objective`
use nothing else. The checks of a batch's inputs, the noise streams, the
bound on recorded readings, the thread choice and the MuJoCo stages the
experiments never use are written here once for both.
"""

from __future__ import annotations

import abc
import copy
import dataclasses
from collections.abc import Sequence
from typing import Any

import mujoco
import numpy as np

from osc_env.core.checks import as_finite_array, as_real_array, check_int, check_real
from osc_env.core.space import FactorSpace
from osc_env.plant.config import ExperimentConfig, check_seed
from osc_env.plant.measure import check_resolved
from osc_env.plant.result import ExperimentResult

__all__ = [
    "CHUNK",
    "FACTOR_HIGH",
    "FACTOR_LOW",
    "MAX_RECORD_BYTES",
    "SINGLE_THREAD_BELOW",
    "NoiseStreams",
    "PlantExperiment",
    "STABILITY_LIMITS",
    "batch_threads",
    "check_integrable",
    "check_randomize",
    "check_record",
    "record_peak_bytes",
    "unused_stages",
]

#: The factor box every env's action space and every search starts from.
FACTOR_LOW = 0.5
FACTOR_HIGH = 2.5
CHUNK = 256  # steps per measurement chunk and noise draw: (CHUNK, n, N) buffers
#: Below this many simulations one thread beats all CPUs: the hand-off to the pool every step costs more than
#: it saves. Measured on a quiet 2-core machine: the UR5e (5000 steps) ran N = 64 at 43.9 exp/s on one thread and
#: 64.5 on two, N = 256 at 33.4 and 52.3; the planar chain's MuJoCo batch crosses over at the same size.
SINGLE_THREAD_BELOW = 32
#: The most memory a batch with `record=True` may reach at its peak (readings and their copies in the results).
MAX_RECORD_BYTES = 4 * 2**30
#: Bytes per recorded (simulation, step, joint) at the peak: angle and rate readings (8 bytes each) held
#: twice, in the batch's (N, steps + 1, n) arrays and in the results' copies, just before the arrays are freed.
RECORD_BYTES_PER_READING = 2 * 2 * 8


def record_peak_bytes(count: int, steps: int, n: int) -> int:
    """The peak memory of the readings `record=True` keeps for `count` experiments of `steps` steps, n joints."""
    return RECORD_BYTES_PER_READING * count * (steps + 1) * n


#: omega dt beyond which each integrator's step diverges on an undamped linear mode: semi-implicit Euler (and
#: MuJoCo's implicit variants, implicit only in the velocity terms) at 2, classical RK4 at 2 sqrt(2).
STABILITY_LIMITS = {"euler": 2.0, "implicit": 2.0, "implicitfast": 2.0, "rk4": 2.0 * 2.0**0.5}


def check_integrable(fastest: float, timestep: float, integrator: str) -> None:
    """A ValueError when the fastest linear mode at the top of the factor box (`fastest`, rad/s) is one the
    integrator cannot follow at `timestep`: omega dt past `STABILITY_LIMITS`, where the integration itself
    diverges and would read as a fall. Names the timestep that would hold it."""
    limit = STABILITY_LIMITS[integrator]
    if fastest * timestep >= limit:
        raise ValueError(
            f"the fastest linear mode at every factor {FACTOR_HIGH} (the top of the box) is {fastest:.4g} rad/s: "
            f"omega dt = {fastest * timestep:.3g} at timestep {timestep:.4g} s is past the {integrator} "
            f"integrator's stability limit {limit:.3g}, so experiments there diverge numerically and read as "
            f"falls; use timestep < {limit / fastest:.3g} s"
        )


def check_record(record: object, count: int, steps: int, n: int) -> bool:
    """`record` as a bool; a ValueError when the run would peak above `MAX_RECORD_BYTES` (`record_peak_bytes`)."""
    if not isinstance(record, (bool, np.bool_)):
        raise ValueError(f"record must be True or False, got {record!r}")
    peak = record_peak_bytes(count, steps, n)
    if record and peak > MAX_RECORD_BYTES:
        raise ValueError(
            f"record=True for {count} experiments of {steps} steps would peak at {peak / 2**30:.1f} GiB of "
            f"readings (at most {MAX_RECORD_BYTES / 2**30:g} GiB); record fewer experiments or steps"
        )
    return bool(record)


def check_randomize(r: object) -> float:
    """The relative spread of a randomised truth, in [0, 0.5), or a ValueError."""
    return check_real("randomize", r, low=0.0, high=0.5, high_open=True, constraint="a relative spread in [0, 0.5)")


def batch_threads(nthread: int | None, count: int) -> int:
    """The threads for a batch of `count`: `nthread` (0: all CPUs), or for None one below
    `SINGLE_THREAD_BELOW` simulations and all CPUs from there."""
    if nthread is None:
        return 1 if count < SINGLE_THREAD_BELOW else 0
    return int(nthread)


def unused_stages(*, damping: float, frictionloss: float, clamp: bool, limits: bool, constraints: bool) -> int:
    """MuJoCo disable flags for the pipeline stages an experiment never uses (results unchanged, steps cheaper).

    No equality constraints, springs or sensors are read; without active
    joint limits no limit stage, and with neither friction, limits nor other
    constraints (`constraints`: the model's equalities or tendons) no
    constraint solver at all; without damping no damper; without a torque
    limit on the controls (`clamp`) nothing to clamp. tests/test_stages.py
    checks that no bit changes.
    """
    d = mujoco.mjtDisableBit
    flags = d.mjDSBL_EQUALITY | d.mjDSBL_SPRING | d.mjDSBL_SENSOR
    if not limits:
        flags |= d.mjDSBL_LIMIT
    if frictionloss == 0 and not limits and not constraints:
        flags |= d.mjDSBL_CONSTRAINT | d.mjDSBL_FRICTIONLOSS
    if damping == 0:
        flags |= d.mjDSBL_DAMPER
    if not clamp:
        flags |= d.mjDSBL_CLAMPCTRL
    return int(flags)


class NoiseStreams:
    """Per-simulation noise streams, drawn a chunk at a time with simulations last.

    `shape` is one step's draw: (2, n) for angle and rate readings, (n,) for
    torques; `seeds[i]` is what `np.random.default_rng` gets for simulation
    i. A simulation's stream gives the same numbers whatever the chunking
    (the single experiment draws its whole horizon at once).
    """

    def __init__(self, seeds: Sequence[Any], shape: tuple[int, ...]) -> None:
        self.rngs = [np.random.default_rng(s) for s in seeds]
        self.shape = shape

    def draw(self, rows: int, live: np.ndarray) -> np.ndarray:
        """(rows, *shape, N) standard normal draws for the simulations `live` (zeros for the others)."""
        out = np.zeros((len(self.rngs), rows, *self.shape))
        for i in live:
            out[i] = self.rngs[i].standard_normal((rows, *self.shape))
        return np.moveaxis(out, 0, -1)


def sensor_streams(config: ExperimentConfig, seeds: Sequence[int | None], n: int) -> NoiseStreams | None:
    """The reading-noise streams of a batch (stream `seed`), or None without sensor noise."""
    return NoiseStreams(seeds, (2, n)) if config.sensor_noisy else None


def torque_streams(config: ExperimentConfig, seeds: Sequence[int | None], n: int) -> NoiseStreams | None:
    """The actuator-noise streams of a batch (stream `[seed, 1]`), or None without torque noise."""
    return NoiseStreams([[s, 1] for s in seeds], (n,)) if config.torque_noise > 0 else None


class PlantExperiment(abc.ABC):
    """One plant and its experiment rules, built once: the protocol every plant implements.

    Attributes a plant sets: `n` (joints), `config` (`ExperimentConfig`),
    `model` (the true `MjModel`), `push` ((n,) default initial joint
    velocities). It defines `space`, `run_checked` (the batch on checked
    inputs), `linear_frequencies` and `true_params`; `run_batch` checks the
    inputs and `run` defaults to a batch of one.
    """

    n: int
    config: ExperimentConfig
    model: mujoco.MjModel
    push: np.ndarray

    @property
    @abc.abstractmethod
    def space(self) -> FactorSpace:
        """The factor space: names and roles of the factors, in action order."""

    @property
    def n_factors(self) -> int:
        """Number of factors (the action's length)."""
        return self.space.dim

    @property
    def factor_names(self) -> list[str]:
        """The factors' names in action order."""
        return list(self.space.names)

    @abc.abstractmethod
    def linear_frequencies(self, factors: Sequence[float] | np.ndarray) -> np.ndarray:
        """The linear theory: modal frequencies (rad/s) of the closed loop for `factors`, 0 for unstable modes."""

    @abc.abstractmethod
    def true_params(self) -> dict[str, Any]:
        """The true plant's parameters as plain numbers (privileged: for scoring and reports)."""

    def run_batch(
        self,
        factors: np.ndarray,
        *,
        pushes: np.ndarray | None = None,
        seeds: Sequence[int | None] | np.ndarray | None = None,
        record: bool = False,
        nthread: int | None = None,
    ) -> list[ExperimentResult]:
        """Run N experiments at once.

        Args:
            factors: (N, dim) one factor vector per experiment.
            pushes: (N, n) initial joint velocities, (n,) for all, or None for
                the default push.
            seeds: (N,) noise seeds, one per experiment (required when noise
                is on).
            record: keep the readings `qpos`, `qvel` ((T + 1, n) up to the
                fall); refused when the run would peak above
                `MAX_RECORD_BYTES`.
            nthread: threads (0: all CPUs); None for the plant's choice (one
                below `SINGLE_THREAD_BELOW` experiments and all CPUs from
                there, `batch_threads`).

        Returns:
            N results, each equal to the bit to `run` on the same inputs.
        """
        f_all, p_all, seed_list = self.check_batch(factors, pushes, seeds, nthread, record)
        return self.run_checked(f_all, p_all, seed_list, bool(record), nthread)

    @abc.abstractmethod
    def run_checked(
        self, factors: np.ndarray, pushes: np.ndarray, seeds: list[int | None], record: bool, nthread: int | None
    ) -> list[ExperimentResult]:
        """`run_batch` on inputs `check_batch` has checked: factors (N, dim), pushes (N, n), N seeds."""

    def run(
        self,
        factors: Sequence[float] | np.ndarray,
        *,
        push: Sequence[float] | np.ndarray | None = None,
        seed: int | None = None,
        record: bool = False,
    ) -> ExperimentResult:
        """One experiment: factors (dim,), push (n,) or None for the default, its noise seed (required when noise
        is on), and whether to keep the readings."""
        f = self.check_factors(factors)
        p = self.push if push is None else self.check_push(push)
        seed = check_seed(int(seed) if isinstance(seed, np.integer) else seed, self.config.noisy)
        return self.run_one(f, p, seed, check_record(record, 1, self.config.steps, self.n))

    def shortened(self, steps: int) -> PlantExperiment:
        """This plant with experiments of `steps` steps, at most the config's: the experiment ends there standing
        unless it fell before.

        A shallow copy whose config has `steps` replaced (checked again, as
        `ExperimentConfig` checks it); the model, the pose, the push and the
        factor space are shared, so what is judged over the plant's own horizon
        (an arm's identifiable bodies) stays as it is. The plant itself for
        `steps` equal to its own.
        """
        steps = check_int("steps", steps, low=1, high=self.config.steps, unit=" steps (the plant's own horizon)")
        if steps == self.config.steps:
            return self
        out = copy.copy(self)
        out.config = dataclasses.replace(self.config, steps=steps)
        return out

    def run_one(self, factors: np.ndarray, push: np.ndarray, seed: int | None, record: bool) -> ExperimentResult:
        """`run` on checked inputs; by default a batch of one (`run_checked`)."""
        return self.run_checked(factors[None], push[None], [seed], record, None)[0]

    def check_push(self, push: Sequence[float] | np.ndarray) -> np.ndarray:
        """A push as a finite (n,) array of joint velocities that floating point resolves, or a ValueError."""
        p = as_finite_array("push", push, (self.n,), what=f"{self.n} joint velocities (rad/s)")
        return check_resolved(p, self.config.timestep)

    def check_factors(self, factors: object) -> np.ndarray:
        """One factor vector as a finite (dim,) float array, or a ValueError naming the factors."""
        dim, names = self.n_factors, ", ".join(self.space.names)
        f = as_real_array("factors", factors, what=f"{dim} numbers")
        if f.shape != (dim,):
            raise ValueError(f"factors must have shape ({dim},) ({names}), got shape {f.shape}")
        if not np.all(np.isfinite(f)):
            raise ValueError(f"factors must be finite, got {f.tolist()}")
        return f

    def check_batch(
        self,
        factors: object,
        pushes: object,
        seeds: Sequence[int | None] | np.ndarray | None,
        nthread: object,
        record: object,
    ) -> tuple[np.ndarray, np.ndarray, list[int | None]]:
        """The checked inputs of a batch of N experiments: factors (N, dim), pushes (N, n), N seeds (or None).

        A ValueError names any bad value; `record` is refused where the run
        would peak above `MAX_RECORD_BYTES` (`check_record`).
        """
        dim = self.n_factors
        f = as_real_array("factors", factors, what=f"an (N, {dim}) array of numbers")
        if f.ndim != 2 or f.shape[0] < 1:
            raise ValueError(f"factors must have shape (N, {dim}) with N >= 1, got shape {f.shape}")
        if f.shape[1] == dim and np.isfinite(f).all():  # (as_real_array's own copy: every row as check_factors has it)
            f_all = f
        else:  # the first bad row raises, named as one experiment's factors are
            f_all = np.array([self.check_factors(row) for row in f])
        count = len(f_all)
        if pushes is None:
            p_all = np.tile(self.push, (count, 1))
        else:
            p_arr = as_real_array("pushes", pushes, what=f"an (N, {self.n}) array of joint velocities")
            if p_arr.ndim == 1:
                p_arr = np.tile(self.check_push(p_arr), (count, 1))
            if p_arr.shape != (count, self.n):
                raise ValueError(f"pushes must have shape ({count}, {self.n}) or ({self.n},), got shape {p_arr.shape}")
            p_all = np.array([self.check_push(row) for row in p_arr])
        noisy = self.config.noisy
        if seeds is None:
            seed_list = [check_seed(None, noisy)] * count
        else:
            if len(seeds) != count:
                raise ValueError(f"seeds must have {count} entries (one per experiment), got {len(seeds)}")
            seed_list = [check_seed(int(s) if isinstance(s, np.integer) else s, noisy) for s in seeds]
        check_int("nthread", nthread, low=0, optional=True)
        check_record(record, count, self.config.steps, self.n)
        return f_all, p_all, seed_list

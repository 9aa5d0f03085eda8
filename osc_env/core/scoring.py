"""From a measurement to one number: the reward of the env, the objective of search, the headline metric.

Standing: reward = -mean over joints of the measured frequency (rad/s). The
paper watched link 1; the mean keeps every joint in the score and equals the
link-1 value for a modal oscillation. Fallen: reward = -penalty * (2 - s / S)
for a fall at step s of S, in [-2 penalty, -penalty): always below any
standing score (frequencies stay far under `penalty`), and graded so that an
earlier fall (a factor further below 1.0) scores worse, which gives search and
RL a slope on the infeasible side instead of a plateau. Always finite.

The headline metric of identification, `max_gravity_error`, is defined here
once: the env's info, the benchmark, the benchmark scripts and the tests use it.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from osc_env.core.checks import check_real
from osc_env.core.space import FactorSpace

DEFAULT_FALL_PENALTY = 100.0


class Measured(Protocol):
    """What scoring reads of an experiment's result (`osc_env.chain.experiment.ExperimentResult`)."""

    @property
    def fell(self) -> bool: ...
    @property
    def fall_step(self) -> int | None: ...
    @property
    def frequency(self) -> np.ndarray: ...


def check_fall_penalty(value: object) -> float:
    """The fall penalty P as a positive finite float, or a ValueError."""
    # At most 1e300, so that -P (2 - s / S) stays finite (a larger P would make the fall reward -inf).
    return check_real(
        "fall_penalty", value, low=0.0, low_open=True, high=1e300, constraint="a positive finite number <= 1e300"
    )


def reward(result: Measured, *, steps: int, fall_penalty: float = DEFAULT_FALL_PENALTY) -> float:
    """The env's reward for one experiment (higher is better, at most 0)."""
    if result.fell:
        assert result.fall_step is not None
        return -fall_penalty * (2.0 - result.fall_step / steps)
    return 0.0 - float(np.mean(result.frequency))  # 0.0 - x: an arm that never moved scores 0.0, not -0.0


def objective(result: Measured, *, steps: int, fall_penalty: float = DEFAULT_FALL_PENALTY) -> float:
    """The value a search minimises: `-reward`."""
    return -reward(result, steps=steps, fall_penalty=fall_penalty)


def _max_error(factors: np.ndarray, mask: tuple[bool, ...], optimum: float) -> float:
    f = np.asarray(factors, dtype=float)
    if f.shape != (len(mask),):
        raise ValueError(f"factors must have shape ({len(mask)},) for this factor space, got shape {f.shape}")
    if not any(mask):
        return math.nan
    return float(np.max(np.abs(f[np.asarray(mask)] - optimum)))


def max_gravity_error(factors: np.ndarray, space: FactorSpace, optimum: float = 1.0) -> float:
    """The headline metric: max over gravity factors of |f - optimum|.

    Args:
        factors: (space.dim,) a factor vector.
        space: which factors are gravity factors.
        optimum: the factors' known optimum (1.0: factors relative to the truth).
    """
    return _max_error(factors, space.gravity, optimum)


def max_coriolis_error(factors: np.ndarray, space: FactorSpace, optimum: float = 1.0) -> float:
    """Max over Coriolis factors of |f - optimum| (reported, not scored); NaN when there are none."""
    return _max_error(factors, space.coriolis, optimum)


def max_compensation_error(factors: np.ndarray, body_torques: np.ndarray, optimum: float | np.ndarray = 1.0) -> float:
    """What a user of the answer feels: the worst gravity-torque error of the answer over the workspace, relative
    to the largest gravity torque there (docs/method.md section 12).

    With factors f the gravity torque at a sample is f @ T (T a body's row of
    torques), so the error is max |(f - optimum) @ T| / max |optimum @ T|
    over every sampled angle and joint. A direction no gravity torque sees
    (a body only a vertical axis turns, a gravity-blind combination) costs
    nothing.

    Args:
        factors: (n,) a factor vector, one per body.
        body_torques: (n, m) each body's gravity torque at m (sample, joint) pairs, as
            `osc_env.arm.model.ArmModel.workspace_torques` stacks them.
        optimum: the true factors, one number or (n,) (1.0: factors relative to the truth).

    Raises:
        ValueError: factors whose shape is not (n,), or torques that are all zero.
    """
    t = np.asarray(body_torques, dtype=float)
    f = np.asarray(factors, dtype=float)
    if t.ndim != 2 or f.shape != (t.shape[0],):
        raise ValueError(f"factors must have shape ({t.shape[0]},) for these body torques, got shape {f.shape}")
    truth = np.broadcast_to(np.asarray(optimum, dtype=float), f.shape)
    scale = float(np.max(np.abs(truth @ t)))
    if not scale > 0:
        raise ValueError("the arm's gravity torques are all zero at every sample: no compensation error is defined")
    return float(np.max(np.abs((f - truth) @ t))) / scale

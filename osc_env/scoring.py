"""From a measurement to one number: the reward of the env and the objective of search.

Standing: reward = -mean over joints of the measured frequency (rad/s). The
paper watched link 1; the mean keeps every joint in the score and equals the
link-1 value for a modal oscillation. Fallen: reward = -penalty * (2 - s / S)
for a fall at step s of S, in [-2 penalty, -penalty): always below any
standing score (frequencies stay far under `penalty`), and graded so that an
earlier fall (a factor further below 1.0) scores worse, which gives search and
RL a slope on the infeasible side instead of a plateau. Always finite.
"""

from __future__ import annotations

import math

import numpy as np

from osc_env.experiment import ExperimentResult

DEFAULT_FALL_PENALTY = 100.0


def check_fall_penalty(value: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
        raise ValueError(f"fall_penalty must be a positive finite number, got {value!r}")
    return float(value)


def reward(result: ExperimentResult, *, steps: int, fall_penalty: float = DEFAULT_FALL_PENALTY) -> float:
    """The env's reward for one experiment (higher is better, at most 0)."""
    if result.fell:
        return -fall_penalty * (2.0 - result.fall_step / steps)
    return 0.0 - float(np.mean(result.frequency))  # 0.0 - x: an arm that never moved scores 0.0, not -0.0


def objective(result: ExperimentResult, *, steps: int, fall_penalty: float = DEFAULT_FALL_PENALTY) -> float:
    """The value a search minimises: `-reward`."""
    return -reward(result, steps=steps, fall_penalty=fall_penalty)

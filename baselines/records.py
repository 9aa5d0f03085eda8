"""What the excitation baselines share: their options and report, the noise levels of their records, their low-pass."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from osc_env.core.checks import check_int, check_real
from search.base import Evaluation, Identifier, SearchResult


def lowpass(x: np.ndarray, cutoff: float, dt: float) -> np.ndarray:
    """Zero-phase 4th-order Butterworth low-pass along axis 0 (scipy's filtfilt).

    Linear, so filtering both sides of tau = Y pi keeps the identity exact.
    """
    from scipy.signal import butter, filtfilt

    nyquist = 0.5 / dt
    if not 0 < cutoff < nyquist:
        raise ValueError(f"filter cutoff must be in (0, {nyquist}) Hz for timestep {dt} s, got {cutoff!r}")
    b, a = butter(4, cutoff / nyquist)
    return filtfilt(b, a, x, axis=0)


def noise_from(objective: Any, name: str) -> float:
    """A noise level the objective's experiment declares (config or experiment attribute), else 0."""
    exp = getattr(objective, "experiment", None)
    for holder in (getattr(exp, "config", None), exp):
        v = getattr(holder, name, None)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
    return 0.0


class ExcitationIdentifier(Identifier):
    """An identifier from one excitation experiment: the options, noise levels and report of the chain's and the arm's.

    Its history is [its estimate, the estimate's oscillation check]: the
    excitation counts as one experiment (value inf: not an oscillation
    measurement), and the check, when the budget allows it (`verify`),
    carries the measured value and whether the arm fell with the estimate.
    The subclass says what it estimated (`estimated_factors`, None before the
    excitation ran).

    Options (keyword, besides the standard ones):
        angle_noise, rate_noise, torque_noise: std on recorded angles (rad),
            rates (rad/s) and torques (N m); None: what the objective's
            experiment declares, else 0.
        steps: excitation length in plant steps (default 5000).
        verify: run the oscillation check when budget >= 2 (default True).
    """

    def __init__(
        self,
        *,
        angle_noise: float | None = None,
        rate_noise: float | None = None,
        torque_noise: float | None = None,
        steps: int = 5000,
        verify: bool = True,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        given = {"angle_noise": angle_noise, "rate_noise": rate_noise, "torque_noise": torque_noise}
        self.noise = {
            k: None if v is None else check_real(k, v, low=0.0, constraint="None or a non-negative finite number")
            for k, v in given.items()
        }
        self.steps = check_int("steps", steps, low=1)
        self.verify = bool(verify)

    def noise_levels(self, objective: Any) -> dict[str, float]:
        """The records' noise levels: each option given, else the objective experiment's (`noise_from`)."""
        return {k: noise_from(objective, k) if v is None else v for k, v in self.noise.items()}

    def tell_estimate(self, objective: Any, factors: np.ndarray, probe: np.ndarray) -> SearchResult:
        """Record the estimate `factors` and, budget allowing (`verify`), its oscillation check at `probe` (in the box).

        Returns `result`.
        """
        self.history.append(Evaluation(factors.copy(), math.inf, False))
        if self.verify and self.remaining > 0:
            out = objective.evaluate_batch(probe[None])
            self.history.append(Evaluation(probe.copy(), float(out.values[0]), bool(out.fell[0])))
        return self.result

    def estimated_factors(self) -> np.ndarray | None:
        raise NotImplementedError

    def best_at(self, k: int) -> Evaluation | None:
        """The estimate once known (after the excitation, k >= 1); from k = 2 its oscillation check.

        The check carries the measured value and whether the arm fell with the
        estimate (a fallen estimate counts as no estimate in the benchmark).
        """
        if k < 1 or not self.history:
            return None
        return self.history[min(k, len(self.history)) - 1]

    @property
    def result(self) -> SearchResult:
        f = self.estimated_factors()
        if f is None:
            return super().result
        falls = sum(e.fell for e in self.history)
        value = self.history[-1].value  # the check's measured value; without a check (budget 1): unmeasured, NaN
        return SearchResult(
            f.copy(), math.nan if math.isinf(value) else value, len(self.history), falls, list(self.history)
        )

"""What the excitation baselines share: the noise levels of their records, their low-pass, their report."""

from __future__ import annotations

from typing import Any

import numpy as np

from search.base import Evaluation, SearchResult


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


class ExcitationReport:
    """`best_at` and `result` of an identifier whose history is [its estimate, the estimate's oscillation check].

    Mix in before `search.base.Identifier`; the subclass says what it
    estimated (`estimated_factors`, None before the excitation ran).
    """

    history: list[Evaluation]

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
            return super().result  # type: ignore[misc,no-any-return]
        falls = sum(e.fell for e in self.history)
        return SearchResult(f.copy(), self.history[-1].value, len(self.history), falls, list(self.history))

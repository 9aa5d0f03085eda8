"""For strategies whose answer is their own current estimate, not the lowest objective seen."""

from __future__ import annotations

from search.base import Evaluation, SearchResult, Strategy


class TracksEstimate(Strategy):
    """A strategy that names one experiment of its history as its estimate.

    The base rule (lowest objective among standing experiments) is fooled by
    probes that are not candidates: a bisection probe holds the other factors
    high on purpose, and a near-neutral mode that shows no zero crossing in
    the horizon measures a frequency of exactly 0.0. A subclass calls
    `_estimate(index)` whenever its estimate changes; `result` reports that
    experiment, and `best_at(k)` the estimate after the first k experiments
    (for error-versus-experiments traces). Without an estimate yet, `result`
    falls back to the base rule and `best_at` returns None.
    """

    def _init_estimate(self) -> None:
        self._estimates: list[tuple[int, int]] = []  # (experiments so far, history index)

    def _estimate(self, index: int) -> None:
        if not self._estimates or self._estimates[-1][1] != index:
            self._estimates.append((len(self.history), int(index)))

    def best_at(self, k: int) -> Evaluation | None:
        """The estimate once the first `k` experiments were told (None before there is one)."""
        best = None
        for seen, index in self._estimates:
            if seen > k:
                break
            best = self.history[index]
        return best

    @property
    def result(self) -> SearchResult:
        if not self._estimates:
            return super().result
        best = self.history[self._estimates[-1][1]]
        falls = sum(e.fell for e in self.history)
        return SearchResult(best.factors.copy(), best.value, len(self.history), falls, list(self.history))

"""`secant`: root-finding on the signed squared frequency, the paper's own measurement only."""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from search.base import Evaluation, Readings, SearchResult, Strategy


def _positive(name: str, value: Any) -> float:
    if not (isinstance(value, (int, float)) and not isinstance(value, bool) and 0 < value < np.inf):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return float(value)


class Secant(Strategy):
    """Find each gravity factor's cliff from standing experiments by the secant method.

    It sees what the paper measures and nothing more: per experiment, whether
    the arm fell and the per-joint oscillation frequency from zero crossings
    (`ExperimentResult.frequency`, `below_one_period`). No trajectories.

    In small-amplitude theory (docs/method.md section 5) the closed loop's squared
    frequencies are the eigenvalues of A^-1 K(f); as one gravity factor f_a
    approaches its cliff t_a with the others held above theirs, the lowest one
    vanishes linearly, omega^2 ~ c (f_a - t_a). The lowest per-joint
    frequency (the slow mode dominates every joint near the cliff, its
    amplitude growing like push / omega) is read as that mode's frequency,
    converted from the semi-implicit Euler map to continuous time,
    omega^2 = (2 sin(omega_d dt / 2) / dt)^2, and the secant through the two
    standing experiments of that factor nearest the cliff gives the root.

    Design, all gravity factors in parallel (one experiment per factor per
    round, as one batch), the others held at the top of the box (Coriolis
    factors at the box centre):

    1. The safe point: every gravity factor at the top of the box.
    2. Per factor, `first_step` of the box width lower.
    3. Then per factor the next probe is `approach` of the way from its lowest
       standing probe down to the secant root, never closer than `margin`
       above the root: it approaches the cliff from the standing side and
       never aims past it. A probe that falls, or that saw less than one
       period, is not used for the secant; a fall doubles the factor's
       margin and puts a floor under its root (the cliff is above a fall).
       A probe that stood but saw less than one period (joint friction can
       stop the oscillation) still puts a ceiling on it: the cliff is below
       anything that stood. A factor is done when the root moved less than
       `xtol`.

    When the secant root is not below the factor's lowest standing probe (the
    lowest per-joint frequency did not fall with the factor, as happens on 2-
    and 3-DOF where per-joint crossings mix modes), the factor keeps stepping
    down by `first_step` until a probe falls, then closes in on that fall from
    above; the factor's estimate is then its lowest standing probe. Where the
    whole estimate is a probe that ran (always so on one link), the answer
    carries that experiment's measured value, not NaN.

    The estimate is the vector of valid roots (Coriolis factors at the box
    centre: the frequencies do not depend on them). For one link every round is one
    experiment.

    Args:
        first_step: step of the second probe, as a fraction of the box.
        approach: fraction of the way to the root per probe (0, 1].
        margin: the closest a probe aims above the root.
        xtol: a factor is done when its root moved less than this.
        **kwargs: as for `Strategy`.
    """

    wants_records: ClassVar[bool] = False
    wants_measurements: ClassVar[bool] = True

    def __init__(
        self,
        *,
        first_step: float = 0.15,
        approach: float = 0.9,
        margin: float = 3e-3,
        xtol: float = 1e-7,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        if self.space.chain is None:
            raise ValueError("secant needs a planar chain (space.chain), got a general arm")
        self.n_links = self.space.chain
        self.first_step = _positive("first_step", first_step)
        if self.first_step >= 1:
            raise ValueError(f"first_step must be below 1 (a fraction of the box), got {first_step!r}")
        self.approach = _positive("approach", approach)
        if self.approach > 1:
            raise ValueError(f"approach must be in (0, 1], got {approach!r}")
        self.margin = np.full(self.n_links, _positive("margin", margin))
        self.xtol = _positive("xtol", xtol)
        n = self.n_links
        self.safe = (self.low + self.high) / 2.0
        self.safe[:n] = self.high[:n]
        self.timestep: float | None = None
        # Per factor: standing probes (f_a, omega^2) and the root after each experiment.
        self.points: list[list[tuple[float, float]]] = [[] for _ in range(n)]
        self.roots = np.full(n, np.nan)
        self.fell_at = np.full(n, -np.inf)  # highest probe of each factor that fell: the cliff is above it
        self.stood_at = np.full(n, np.inf)  # lowest probe of each factor that stood (with a period or not)
        self.done = np.zeros(n, dtype=bool)
        self._asked: list[int] = []  # factor each asked row probes (-1: the safe point)
        self._trace: list[np.ndarray | None] = []
        self._measured: tuple[np.ndarray, np.ndarray] | None = None

    def optimize(self, objective: Any, *, callback: Any = None) -> SearchResult:
        """Ask, run, tell the per-joint frequencies, until `stop()`.

        Reads `objective.run_batch` results without trajectories (record off)
        and uses only their `fell`, `frequency` and `below_one_period`.
        """
        if self.timestep is None:
            self.timestep = objective.kinematics.timestep
        while not self.stop():
            x = self.ask()
            if len(x) == 0:
                break
            results = objective.run_batch(x)
            values = np.array([objective.value(r) for r in results])
            fell = np.array([r.fell for r in results], dtype=bool)
            freq = np.array([r.frequency for r in results])
            below = np.array([r.below_one_period for r in results])
            self.tell_frequencies(x, values, fell, frequency=freq, below_one_period=below)
            if callback is not None:
                callback(self)
        return self.result

    def tell_frequencies(
        self,
        factors: np.ndarray,
        values: np.ndarray,
        fell: np.ndarray,
        *,
        frequency: np.ndarray,
        below_one_period: np.ndarray,
    ) -> None:
        """`tell` with the per-joint frequencies (k, n) and below-one-period flags (k, n) of the batch."""
        self._measured = (np.asarray(frequency, dtype=float), np.asarray(below_one_period, dtype=bool))
        try:
            self.tell(factors, values, fell)
        finally:
            self._measured = None

    def _omega2(self, freq: np.ndarray, below: np.ndarray) -> float | None:
        ok = (~np.asarray(below, dtype=bool)) & (np.asarray(freq) > 0)
        if not ok.any():
            return None
        w = float(np.min(np.asarray(freq)[ok]))
        dt = self.timestep if self.timestep is not None else 0.0
        return (2.0 * np.sin(w * dt / 2.0) / dt) ** 2 if dt > 0 else w * w

    def _root(self, a: int) -> float | None:
        pts = sorted(self.points[a])[:2]  # the two standing probes nearest the cliff
        if len(pts) < 2 or pts[0][0] == pts[1][0] or pts[0][1] == pts[1][1]:
            return None
        (f1, s1), (f2, s2) = pts
        return f1 - s1 * (f2 - f1) / (s2 - s1)

    def _valid_root(self, a: int) -> float | None:
        """Factor a's secant root if it lies between its highest fall and its lowest standing probe."""
        root = self.roots[a]
        if not np.isfinite(root) or not np.isfinite(self.stood_at[a]) or root >= self.stood_at[a]:
            return None
        return None if root <= self.fell_at[a] else float(root)

    def _reported(self, a: int) -> float | None:
        """Factor a's estimate: the valid secant root, else its lowest standing probe."""
        root = self._valid_root(a)
        if root is not None:
            return root
        return float(self.stood_at[a]) if np.isfinite(self.stood_at[a]) else None

    def _propose(self) -> np.ndarray:
        n = self.n_links
        if not self.history:
            self._asked = [-1]
            return self.safe[None, :].copy()
        rows, asked = [], []
        for a in range(n):
            if self.done[a]:
                continue
            x = self.safe.copy()
            lowest = min(self.stood_at[a], self.safe[a])
            root = self._valid_root(a)
            if root is None:
                # No secant root below the standing probes (the per-joint frequency did not fall with
                # the factor): keep descending from the standing side, or close in on a fall from above.
                if np.isfinite(self.fell_at[a]):
                    x[a] = max(lowest - self.approach * (lowest - self.fell_at[a]), self.fell_at[a] + self.margin[a])
                else:
                    x[a] = lowest - self.first_step * (self.high[a] - self.low[a])
            else:
                x[a] = max(lowest - self.approach * (lowest - root), root + self.margin[a])
            if x[a] >= lowest or x[a] <= self.fell_at[a]:  # no room left: this factor is as close as it goes
                self.done[a] = True
                continue
            x[a] = float(np.clip(x[a], self.low[a], self.high[a]))
            rows.append(x)
            asked.append(a)
        self._asked = asked
        return np.array(rows).reshape(-1, self.dim)[: self.remaining]

    def _update(
        self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray, records: list[Readings] | None
    ) -> None:
        if self._measured is None:
            raise ValueError("secant needs the per-joint frequencies: tell it with tell_frequencies(...)")
        frequency, below_one_period = self._measured
        x = np.atleast_2d(factors)
        grown = np.array([len(p) for p in self.points])
        for row, a, fk, fr, bl in zip(x, self._asked, np.atleast_1d(fell), frequency, below_one_period, strict=False):
            targets = range(self.n_links) if a == -1 else [a]
            if fk:
                if a >= 0:
                    self.margin[a] *= 2.0
                    self.fell_at[a] = max(self.fell_at[a], float(row[a]))
                continue
            for b in targets:
                self.stood_at[b] = min(self.stood_at[b], float(row[b]))
            w2 = self._omega2(fr, bl)
            if w2 is None:
                continue
            for b in targets:
                self.points[b].append((float(row[b]), w2))
        for a in range(self.n_links):
            root = self._root(a)
            if root is None:
                continue
            new_point = len(self.points[a]) > grown[a]
            if new_point and np.isfinite(self.roots[a]) and abs(root - self.roots[a]) < self.xtol:
                self.done[a] = True
            self.roots[a] = root
        self._asked = []
        est = self._estimate()
        self._trace.extend([est] * len(x))

    def _estimate(self) -> np.ndarray | None:
        values = [self._reported(a) for a in range(self.n_links)]
        if any(v is None for v in values):
            return None
        x = self.safe.copy()
        x[: self.n_links] = np.clip(np.array(values, dtype=float), self.low[: self.n_links], self.high[: self.n_links])
        return x

    def stop(self) -> bool:
        return super().stop() or bool(np.all(self.done))

    def best_at(self, k: int) -> Evaluation | None:
        """The roots after the first `k` experiments (None before every factor has one).

        Value NaN for an estimate no experiment ran at; where it is one of the
        first `k` probes (a factor's lowest standing probe, see the class), that
        experiment itself, with its measured value.
        """
        est = self._trace[k - 1] if 0 < k <= len(self._trace) else None
        if est is None:
            return None
        ran = next((e for e in self.history[:k] if not e.fell and np.array_equal(e.factors, est)), None)
        return Evaluation(est.copy(), float("nan"), False) if ran is None else ran

    def _answer(self) -> Evaluation | None:
        """The roots (`value` NaN: no experiment ran at them); before every factor has one, the base rule."""
        best = self.best_at(len(self.history))
        return super()._answer() if best is None else best

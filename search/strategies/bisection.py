"""Bisection of each gravity factor's fall boundary: the paper's "just before it falls"."""

from __future__ import annotations

from typing import Any

import numpy as np

from osc_env.core.checks import check_real
from search.base import Readings, Strategy
from search.strategies.grid import LineGrid


class Bisection(Strategy):
    """Find, per gravity factor, the lowest value at which the arm still stands.

    It does not assume the answer: it only looks for where falling starts.
    The gravity and Coriolis factors are those of `space.gravity` and
    `space.coriolis`; factors in neither mask are held at the box centre.

    1. **Safe point.** Gravity factors at the top of the box, Coriolis factors
       at the box centre. If the arm falls even there, there is no boundary
       inside the box to find and the search stops.
    2. **Bisection.** For each gravity factor f_g[i], bracket [low_i, high_i]
       with the invariant "hi stands". Each round runs the midpoint of every
       unfinished bracket, one experiment per factor with the other factors
       held at the safe point, as one batch: a fall moves lo up, standing
       moves hi down. Linear theory (docs/method.md section 5) gives each gravity
       factor its own cliff, independent of the others, which is what makes
       the one-at-a-time brackets valid. A bracket is finished when narrower
       than `xtol`; if lo never fell, low_i itself is tried once (the boundary
       may sit at or below the box).
    3. **Refine.** All gravity factors together at their hi (the standing side
       of each boundary). If this combination falls, every factor is raised
       by 2, 4, 8, ... times `xtol` until it stands.
    4. **Coriolis factors.** They do not move the fall boundary and do not
       change the small-amplitude frequency, so they cannot be bisected. With
       the gravity factors at the refined point (near neutral, where the
       amplitude is largest and the Coriolis terms matter most) the rest of
       the budget runs a coarse-to-fine grid over each Coriolis factor
       (`coriolis="scan"`), keeping the lowest objective; what it reports is
       weakly identified. `coriolis="hold"` keeps them at the box centre and
       stops after step 3.

    The result is the refined point, or the Coriolis-scan point that measured
    lowest (probes with the other factors held high are never the answer);
    for one link every standing probe is a whole candidate, the lowest one
    being the estimate.

    Args:
        xtol: bracket width at which a gravity factor's bisection stops.
        coriolis: "scan" or "hold", see step 4.
        points: nodes per line of the Coriolis scan (odd, >= 3).
        **kwargs: the standard keywords of `Strategy`.
    """

    recommends = True

    def __init__(self, *, xtol: float = 1e-4, coriolis: str = "scan", points: int = 5, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.xtol = check_real("xtol", xtol, low=0.0, low_open=True, constraint="a positive finite number")
        if coriolis not in ("scan", "hold"):
            raise ValueError(f"coriolis must be 'scan' or 'hold', got {coriolis!r}")
        self.coriolis = coriolis
        self.gravity = [int(i) for i in self.space.gravity_index]  # factor index of each bracket
        n = len(self.gravity)
        self.safe = (self.low + self.high) / 2.0
        self.safe[self.gravity] = self.high[self.gravity]
        self.lo = self.low[self.gravity].copy()
        self.hi = self.high[self.gravity].copy()
        self.lo_fell = np.zeros(n, dtype=bool)
        self.lo_tried = np.zeros(n, dtype=bool)
        self.phase = "safe"
        self.raise_count = 0
        self.refined: np.ndarray | None = None
        self._current: int | None = None  # history index of the estimate
        coords = [int(i) for i in self.space.coriolis_index]
        self.lines = LineGrid(self.low, self.high, coords, points=points) if coords else None
        self._asked: list[tuple[str, int]] = []  # what each row of the last ask was for
        self._done = False

    # -- phases ---------------------------------------------------------------

    def _bisection_rows(self) -> tuple[list[np.ndarray], list[tuple[str, int]]]:
        rows, tags = [], []
        for i, d in enumerate(self.gravity):
            x = self.safe.copy()
            if self.hi[i] - self.lo[i] > self.xtol:
                x[d] = 0.5 * (self.lo[i] + self.hi[i])
                rows.append(x)
                tags.append(("mid", i))
            elif not self.lo_fell[i] and not self.lo_tried[i]:
                x[d] = self.low[d]
                rows.append(x)
                tags.append(("low", i))
        return rows, tags

    def _refined_point(self) -> np.ndarray:
        x = self.safe.copy()
        margin = 0.0 if self.raise_count == 0 else self.xtol * 2.0**self.raise_count
        x[self.gravity] = np.minimum(self.hi + margin, self.high[self.gravity])
        return x

    def _estimate(self, index: int) -> None:
        self._current = int(index)

    def _recommend(self) -> int | None:
        return self._current

    def _propose(self) -> np.ndarray:
        if self.phase == "safe":
            self._asked = [("safe", -1)]
            return self.safe[None, :].copy()
        if self.phase == "bisect":
            rows, tags = self._bisection_rows()
            if rows and self.remaining > 1:
                # Keep one experiment for the refine step; widest brackets first.
                room = max(1, self.remaining - 1)
                order = np.argsort([-(self.hi[i] - self.lo[i]) for _, i in tags], kind="stable")[:room]
                order = np.sort(order)
                self._asked = [tags[j] for j in order]
                return np.array([rows[j] for j in order])
            self.phase = "refine"
        while self.phase == "refine":
            x = self._refined_point()
            seen = self._seen(x)
            self._asked = [("refine", -1)]
            if seen is None:
                return x[None, :]
            # Already measured (always so for one link): no new experiment.
            e = self.history[seen]
            self._learn(x[None, :], np.array([e.value]), np.array([e.fell]), [seen])
        if self.phase in ("stuck", "done"):
            return np.empty((0, self.dim))
        # Coriolis scan through the current estimate.
        assert self.lines is not None and self.refined is not None
        assert self._current is not None
        base = self.history[self._current].factors
        x = self.lines.nodes(base)
        while len(x) == 0:
            self.lines.advance()
            x = self.lines.nodes(base)
        self._asked = [("scan", -1)] * len(x)
        return x[: self.remaining]

    def _seen(self, x: np.ndarray) -> int | None:
        for index, e in enumerate(self.history):
            if np.array_equal(e.factors, x):
                return index
        return None

    def _update(
        self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray, records: list[Readings] | None
    ) -> None:
        k = len(values)
        self._learn(factors, values, fell, list(range(len(self.history) - k, len(self.history))))

    def _learn(self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray, indices: list[int]) -> None:
        x = np.atleast_2d(factors)
        v, f = np.atleast_1d(values), np.atleast_1d(fell)
        one_link = self.dim == 1  # the only factor is the gravity factor: every standing probe is a candidate
        for row, (kind, i), vk, fk, index in zip(x, self._asked, v, f, indices, strict=False):
            if kind == "safe":
                self.phase = "bisect" if not fk else "stuck"
                if one_link and not fk:
                    self._estimate(index)
            elif kind == "mid":
                if fk:
                    self.lo[i], self.lo_fell[i] = row[self.gravity[i]], True
                else:
                    self.hi[i] = row[self.gravity[i]]
                    if one_link:  # a probe of one link is a whole candidate
                        self._estimate(index)
            elif kind == "low":
                self.lo_tried[i] = True
                if fk:
                    self.lo_fell[i] = True
                else:
                    self.hi[i] = self.lo[i] = row[self.gravity[i]]
                    if one_link:
                        self._estimate(index)
            elif kind == "refine":
                if fk and self.raise_count < 20:
                    self.raise_count += 1
                else:
                    self.refined = np.array(row, dtype=float)
                    self.phase = "scan" if (self.lines is not None and self.coriolis == "scan" and not fk) else "done"
                    if not fk:
                        self._estimate(index)
            elif kind == "scan" and not fk and self._current is not None and vk < self.history[self._current].value:
                self._estimate(index)
        if self._asked and self._asked[0][0] == "scan":
            self.lines.advance()  # type: ignore[union-attr]
        self._asked = []

    def stop(self) -> bool:
        return super().stop() or self.phase in ("stuck", "done")

    @property
    def boundaries(self) -> np.ndarray:
        """(n,) the standing side of each gravity factor's bracket (the estimate)."""
        return self.hi.copy()

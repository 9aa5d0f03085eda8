"""Coarse-to-fine grid search, one factor line at a time (the paper's incremental search)."""

from __future__ import annotations

from typing import Any

import numpy as np

from osc_env.core.checks import is_integer
from search.base import Readings, Strategy


def check_points(points: Any) -> int:
    """`points` as an odd integer >= 3, or a ValueError."""
    if not is_integer(points, 3) or points % 2 == 0:
        raise ValueError(f"points must be an odd integer >= 3, got {points!r}")
    return int(points)


class LineGrid:
    """Coarse-to-fine 1-D grids over chosen coordinates, cycling through them.

    Level 0 of coordinate d is the `points`-node grid over the whole box side;
    every later line is centred on the current best value, with the step
    halved after each line of that coordinate (the nodes `best + j * step`,
    j = -(points - 1) / 2 .. (points - 1) / 2, that lie inside the box). All nodes therefore sit on the dyadic lattice
    `low + m * (high - low) / 2**p`, the same points a bisection visits: the
    benchmark draws its box so that 1.0 stays off that lattice.

    Args:
        low: (dim,) lower bounds.
        high: (dim,) upper bounds.
        coords: the coordinates to search, in cycling order.
        points: nodes per line (odd, >= 3).
    """

    def __init__(self, low: np.ndarray, high: np.ndarray, coords: list[int], *, points: int) -> None:
        self.low, self.high = low, high
        self.coords = list(coords)
        self.points = check_points(points)
        self.half = (self.points - 1) // 2
        self.step = {d: (high[d] - low[d]) / (self.points - 1) for d in self.coords}
        self.turn = 0  # lines asked so far

    @property
    def coord(self) -> int:
        return self.coords[self.turn % len(self.coords)]

    def nodes(self, best: np.ndarray) -> np.ndarray:
        """New nodes of the next line through `best`, (k, dim); `best` itself is left out."""
        d = self.coord
        if self.turn < len(self.coords):
            values = self.low[d] + np.arange(self.points) * self.step[d]
        else:
            values = best[d] + np.arange(-self.half, self.half + 1) * self.step[d]
        inside = (values >= self.low[d]) & (values <= self.high[d]) & (values != best[d])
        x = np.repeat(best[None, :], int(inside.sum()), axis=0)
        x[:, d] = values[inside]
        return x

    def advance(self) -> None:
        """Move to the next line; the step of the coordinate just searched halves."""
        self.step[self.coord] /= 2.0
        self.turn += 1


class Grid(Strategy):
    """Coarse-to-fine grid over every factor, one line at a time, within the budget.

    The first experiment is the box centre. Then, in turn for every factor
    (f_g1..f_gn, f_c2..f_cn on a chain), a line of `points` nodes through the current point (the
    other factors held there) runs as one batch and one node of it becomes
    the new point; each later line of a factor is centred there with half the
    previous step. A full tensor grid is out of reach for 5 factors and ~100
    experiments (3^5 = 243), so the refinement is coordinate-wise, the way
    the paper incremented one factor at a time.

    Which node a line keeps:

    Which factors are gravity factors comes from `space.gravity`.

    - gravity factor, `select="boundary"` (default): the lowest node that
      stood, the paper's "just before it falls" (if none stood, the highest
      node). Each gravity factor's cliff sits where it sits whatever the
      others are (docs/method.md section 5), while the mean frequency along one
      factor need not fall monotonically when the others are far from 1:
      on OscId-3dof (benchmark seeds 0-2, budget 100) pure minimisation
      line by line ended 0.42-0.93 from 1.0 (median 0.51; random search
      0.48), which is why this is the default.
    - gravity factor, `select="objective"`: the lowest objective (a fall
      scores above any standing value).
    - Coriolis factor: the lowest objective. Their objective is nearly flat
      (docs/method.md section 5), so the value reported for them is whichever
      node happened to measure lowest: weakly identified.

    The result is the grid's current point (not the lowest objective seen,
    which a near-neutral mode measuring 0.0 frequency could win).

    Args:
        points: nodes per line, odd >= 3 (default 5).
        select: "boundary" or "objective", the rule for gravity lines.
        **kwargs: the standard keywords of `Strategy`.
    """

    recommends = True

    def __init__(self, *, points: int = 5, select: str = "boundary", **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if select not in ("boundary", "objective"):
            raise ValueError(f"select must be 'boundary' or 'objective', got {select!r}")
        self.select = select
        self.lines = LineGrid(self.low, self.high, list(range(self.dim)), points=points)
        self.centre = (self.low + self.high) / 2.0
        self.point: np.ndarray | None = None  # the current point of the grid
        self.point_value = float("inf")
        self.point_fell = True
        self.point_index = -1
        self._line: int | None = None  # coordinate of the line in flight

    def _recommend(self) -> int | None:
        return self.point_index if self.point_index >= 0 else None

    def _propose(self) -> np.ndarray:
        if self.point is None:
            self._line = None
            return self.centre[None, :].copy()
        # A line with no new node (all outside the box) passes to the next. A whole round of empty lines
        # means every step is below the point's floating-point resolution: the grid is exhausted.
        for _ in range(len(self.lines.coords)):
            x = self.lines.nodes(self.point)
            if len(x):
                self._line = self.lines.coord
                return x[: self.remaining]
            self.lines.advance()
        return np.empty((0, self.dim))

    def _update(
        self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray, records: list[Readings] | None
    ) -> None:
        x, v, f = factors, values, fell
        first = len(self.history) - len(x)
        index = list(range(first, len(self.history)))
        if self.point is not None:
            x = np.vstack([self.point[None, :], x])
            v = np.concatenate([[self.point_value], v])
            f = np.concatenate([[self.point_fell], f])
            index = [self.point_index, *index]
        d = self._line
        if d is not None and self.space.gravity[d] and self.select == "boundary":
            if (~f).any():
                i = int(np.flatnonzero(~f)[np.argmin(x[~f, d])])
            else:
                i = int(np.argmax(x[:, d]))
        else:
            i = int(np.argmin(v))
        self.point, self.point_value, self.point_fell = x[i].copy(), float(v[i]), bool(f[i])
        self.point_index = index[i]
        if d is not None:
            self.lines.advance()
        self._line = None

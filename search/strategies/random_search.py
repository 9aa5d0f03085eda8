"""Uniform random search: the floor every strategy must beat."""

from __future__ import annotations

from typing import Any

import numpy as np

from osc_env.core.checks import check_int
from search.base import Strategy


class RandomSearch(Strategy):
    """Factor vectors drawn uniformly from the box, independently of the outcomes.

    Coriolis factors are drawn like the gravity ones; the reported values are
    whatever the lowest-objective standing draw had.

    Args:
        batch: vectors per `ask()` (they run as one batch of the engine).
        **kwargs: the standard keywords of `Strategy` (space, low, high, budget, seed).
    """

    def __init__(self, *, batch: int = 50, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.batch = check_int("batch", batch, low=1)

    def _propose(self) -> np.ndarray:
        k = min(self.batch, self.remaining)
        return self.rng.uniform(self.low, self.high, size=(k, self.dim))

"""Uniform random search: the floor every strategy must beat."""

from __future__ import annotations

from typing import Any

import numpy as np

from osc_env.checks import is_integer
from search.base import Strategy, register


@register("random")
class RandomSearch(Strategy):
    """Factor vectors drawn uniformly from the box, independently of the outcomes.

    Coriolis factors are drawn like the gravity ones; the reported values are
    whatever the lowest-objective standing draw had.

    Args:
        batch: vectors per `ask()` (they run as one batch of the engine).
        **kwargs: as for `Strategy`.
    """

    def __init__(self, *, batch: int = 50, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if not is_integer(batch, 1):
            raise ValueError(f"batch must be an integer >= 1, got {batch!r}")
        self.batch = int(batch)

    def ask(self) -> np.ndarray:
        k = min(self.batch, self.remaining)
        return self.rng.uniform(self.low, self.high, size=(k, self.dim))

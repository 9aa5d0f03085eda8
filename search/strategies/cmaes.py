"""CMA-ES from the `cma` package (pycma), seeded, writing no files."""

from __future__ import annotations

from typing import Any

import numpy as np

from osc_env.core.checks import check_int, check_real
from search.base import Readings, Strategy


class CMAES(Strategy):
    """Covariance matrix adaptation, `cma.CMAEvolutionStrategy`, on the factor box.

    Starts at the box centre with a step of `sigma0` times each side of the
    box (`CMA_stds`); `cma` handles the bounds (its default `BoundTransform`,
    so every asked vector lies inside the box). One population is one batch
    of the engine. The generator is seeded from the strategy's seed and
    `cma` draws from it (`randn`), so the global numpy state is never used;
    `verbose=-9` and `verb_log=0` keep `cma` silent and writing no files.
    When `cma` stops on its own criteria before the budget is spent, it
    restarts from the best point found with half the previous step.

    When the budget ends inside a population, only its first members are
    evaluated and that partial population is not told to `cma`.

    Coriolis factors are searched like the gravity ones; the objective barely
    depends on them, so what CMA-ES reports for them is weakly identified.

    Args:
        sigma0: initial step as a fraction of each side of the box.
        popsize: population size (None: `cma`'s default 4 + 3 ln(dim)).
        **kwargs: the standard keywords of `Strategy`.
    """

    def __init__(self, *, sigma0: float = 0.25, popsize: int | None = None, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.sigma0 = check_real("sigma0", sigma0, low=0.0, low_open=True, constraint="a positive finite number")
        self.popsize = check_int("popsize", popsize, low=2, optional=True)
        self.restarts = 0
        self.es = self._start((self.low + self.high) / 2.0, self.sigma0)
        self._asked: list[np.ndarray] = []

    def _start(self, x0: np.ndarray, sigma: float) -> Any:
        import cma

        gen = np.random.default_rng(self.rng.integers(1, 2**31 - 1))
        opts: dict[str, Any] = {
            "bounds": [self.low.tolist(), self.high.tolist()],
            "CMA_stds": (self.high - self.low).tolist(),
            "seed": int(self.rng.integers(1, 2**31 - 1)),
            "randn": lambda *shape: gen.standard_normal(shape),
            "verbose": -9,
            "verb_log": 0,
            "verb_disp": 0,
            "verb_filenameprefix": "",
            "maxfevals": np.inf,
        }
        if self.popsize is not None:
            opts["popsize"] = self.popsize
        if self.dim == 1:
            # cma 4.x fails in one dimension with bounds (its step limits need a
            # dimension); a 1-D problem runs in 2-D with a dummy coordinate in
            # [0, 1] that the objective never sees.
            opts["bounds"] = [self.low.tolist() + [0.0], self.high.tolist() + [1.0]]
            opts["CMA_stds"] = (self.high - self.low).tolist() + [1.0]
            x0 = np.append(x0, 0.5)
        return cma.CMAEvolutionStrategy(np.asarray(x0, dtype=float).tolist(), sigma, opts)

    def _propose(self) -> np.ndarray:
        if self.es.stop():
            self.restarts += 1
            best = self.result.best_factors
            self.es = self._start(best, self.sigma0 / 2.0**self.restarts)
        self._asked = [np.asarray(s, dtype=float) for s in self.es.ask()]
        x = np.array([s[: self.dim] for s in self._asked])
        return np.clip(x, self.low, self.high)[: self.remaining]

    def _update(
        self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray, records: list[Readings] | None
    ) -> None:
        v = values
        if len(v) == len(self._asked):
            self.es.tell(self._asked, [float(a) for a in v])
        self._asked = []

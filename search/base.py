"""The one interface every search strategy follows, in the spirit of pycma.

A strategy proposes factor vectors with `ask()`, learns their objective values
with `tell()`, says when it is done with `stop()` and reports `result`. The
shared `optimize(objective)` loop drives any strategy the same way, and a
whole `ask()` is evaluated in one batch call so populations and grid levels
run on the batched engine.

Strategies register themselves by name in `STRATEGIES` with `@register`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from osc_env.checks import is_integer


@dataclass(frozen=True)
class Evaluation:
    """One experiment as a search saw it."""

    factors: np.ndarray
    value: float
    fell: bool


@dataclass
class SearchResult:
    """What a search found.

    Attributes:
        best_factors: (2n - 1,) the factors with the lowest objective among the
            experiments that did not fall (or the lowest overall if all fell).
        best_value: their objective value.
        experiments: experiments used.
        falls: experiments in which the arm fell.
        history: every experiment, in order.
        uncertainty: (2n - 1,) one standard deviation per factor, from a
            strategy that estimates one (`response-fit`), else None.
    """

    best_factors: np.ndarray
    best_value: float
    experiments: int
    falls: int
    history: list[Evaluation] = field(default_factory=list)
    uncertainty: np.ndarray | None = None


class BatchObjective(Protocol):
    """What `Strategy.optimize` needs: values and falls for a batch of factor vectors."""

    def evaluate_batch(self, factors: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class Strategy(ABC):
    """Base of all strategies.

    Args:
        n_links: number of links n; factors are 2n - 1, gravity ones first.
        low: (2n - 1,) lower bounds of the search box.
        high: (2n - 1,) upper bounds.
        budget: the most experiments the search may use (>= 1).
        seed: seed of the strategy's own `numpy.random.Generator`.
    """

    name: str = ""

    def __init__(
        self, *, n_links: int, low: np.ndarray, high: np.ndarray, budget: int, seed: int = 0, **options: Any
    ) -> None:
        self.n_links = int(n_links)
        self.dim = 2 * self.n_links - 1
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        if self.low.shape != (self.dim,) or self.high.shape != (self.dim,):
            raise ValueError(f"low and high must have shape ({self.dim},), got {self.low.shape} and {self.high.shape}")
        if not np.all(self.low < self.high):
            raise ValueError(
                f"search box needs low < high everywhere, got low={self.low.tolist()} high={self.high.tolist()}"
            )
        if not is_integer(budget, 1):
            raise ValueError(f"budget must be an integer >= 1, got {budget!r}")
        if options:
            raise ValueError(f"unknown option(s) for strategy {self.name!r}: {sorted(options)}")
        self.budget = int(budget)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.history: list[Evaluation] = []

    @property
    def remaining(self) -> int:
        return self.budget - len(self.history)

    @abstractmethod
    def ask(self) -> np.ndarray:
        """Factor vectors to evaluate next, (k, 2n - 1), k <= `remaining`."""

    def tell(self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray) -> None:
        """Record the outcomes of the last `ask()`; subclasses extend this."""
        for x, v, f in zip(np.atleast_2d(factors), np.atleast_1d(values), np.atleast_1d(fell), strict=True):
            self.history.append(Evaluation(np.array(x, dtype=float), float(v), bool(f)))

    def stop(self) -> bool:
        """Whether the search is done; by default when the budget is spent."""
        return self.remaining <= 0

    def best_at(self, k: int) -> Evaluation | None:
        """The search's answer after its first `k` experiments, for error traces.

        By default the lowest objective among those that stood (None before
        any stood); strategies that track an estimate of their own override it.
        """
        standing = [e for e in self.history[:k] if not e.fell]
        return min(standing, key=lambda e: e.value) if standing else None

    @property
    def result(self) -> SearchResult:
        if not self.history:
            mid = (self.low + self.high) / 2
            return SearchResult(mid, float("inf"), 0, 0, [])
        standing = [e for e in self.history if not e.fell] or self.history
        best = min(standing, key=lambda e: e.value)
        falls = sum(e.fell for e in self.history)
        return SearchResult(best.factors.copy(), best.value, len(self.history), falls, list(self.history))

    def optimize(
        self, objective: BatchObjective, *, callback: Callable[[Strategy], None] | None = None
    ) -> SearchResult:
        """Ask, evaluate in one batch, tell, until `stop()`."""
        while not self.stop():
            x = np.atleast_2d(self.ask())[: self.remaining]
            if len(x) == 0:
                break
            values, fell = objective.evaluate_batch(x)
            self.tell(x, values, fell)
            if callback is not None:
                callback(self)
        return self.result


STRATEGIES: dict[str, type[Strategy]] = {}

#: Strategies whose modules pull heavy optional dependencies (torch, cvxpy):
#: imported only when asked for by name.
LAZY_STRATEGIES: dict[str, str] = {
    "rl-ppo": "baselines.rl",
    "rl-sac": "baselines.rl",
    "least-squares": "baselines.least_squares",
    "mujoco-sysid": "baselines.sysid",
}


def register(name: str) -> Callable[[type[Strategy]], type[Strategy]]:
    """Class decorator: make a strategy available by `name`."""

    def wrap(cls: type[Strategy]) -> type[Strategy]:
        if name in STRATEGIES:
            raise ValueError(f"strategy {name!r} is registered twice")
        cls.name = name
        STRATEGIES[name] = cls
        return cls

    return wrap


def make_strategy(name: str, **kwargs: Any) -> Strategy:
    """The strategy registered as `name`, built with `kwargs`."""
    import importlib

    import search.strategies  # noqa: F401  (registers the built-in strategies)

    if name not in STRATEGIES and name in LAZY_STRATEGIES:
        importlib.import_module(LAZY_STRATEGIES[name])
    if name not in STRATEGIES:
        raise ValueError(f"unknown strategy {name!r}; choose one of {sorted(set(STRATEGIES) | set(LAZY_STRATEGIES))}")
    return STRATEGIES[name](**kwargs)

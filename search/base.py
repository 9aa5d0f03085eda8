"""The interfaces every search follows: `Strategy` (ask/tell, in the spirit of pycma and nevergrad) and `Identifier`.

A `Strategy` proposes factor vectors with `ask()`, learns their objective
values with `tell()`, says when it is done with `stop()` and reports
`result`. The base class owns the history, the budget and the answer
(template methods): a subclass implements the hooks `_propose()` (the next
factor vectors), `_update()` (learn from what was told) and, if it names its
own estimate rather than the lowest standing objective, `_recommend()`. The
shared `optimize(objective)` loop drives any strategy the same way, and a
whole `ask()` is evaluated in one batch call so populations and grid levels
run on the batched engine.

An `Identifier` cannot ask/tell (it runs its own experiment, or trains on the
objective): it implements `identify(objective) -> SearchResult` instead, and
shares the history, `result` and `best_at` record with strategies.
`run_search(searcher, objective)` drives either.

This module imports numpy and `osc_env`'s dependency-free modules only
(`checks`, `space`): no MuJoCo, no Gymnasium.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, ClassVar, Protocol

import numpy as np

from osc_env.core.checks import check_int
from osc_env.core.space import FactorSpace


@dataclass(frozen=True)
class Evaluation:
    """One experiment as a search saw it (value NaN: an estimate that no experiment ran at)."""

    factors: np.ndarray
    value: float
    fell: bool


@dataclass(frozen=True)
class Readings:
    """What the sensors saw in one experiment: never applied torques or true parameters.

    The one type for an experiment's readings: the objective hands them to
    strategies (`Outcome.records`) and the response-fit estimator reads them
    (`search.response.estimator`).

    Attributes:
        factors: (dim,) the factors of the experiment.
        qpos: (T + 1, n) joint-angle readings from t = 0 up to the fall.
        qvel: (T + 1, n) joint-rate readings.
        fall_step: the step (1-based) at which the arm fell, or None.
        timestep: seconds between readings (None where the reader knows it).
    """

    factors: np.ndarray
    qpos: np.ndarray
    qvel: np.ndarray
    fall_step: int | None = None
    timestep: float | None = None


Record = Readings  # the old name, kept for code written against it


@dataclass(frozen=True)
class Outcome:
    """What a batch of k experiments returned to a search.

    Attributes:
        values: (k,) objective values.
        fell: (k,) whether each arm fell.
        records: the k readings when asked for (`record=True`), else None.
    """

    values: np.ndarray
    fell: np.ndarray
    records: list[Readings] | None = None


@dataclass
class SearchResult:
    """What a search found.

    Attributes:
        best_factors: (dim,) the factors of the search's answer.
        best_value: their objective value.
        experiments: experiments used.
        falls: experiments in which the arm fell.
        history: every experiment, in order.
        uncertainty: (dim,) one standard deviation per factor, from a
            strategy that estimates one (`response-fit`), else None.
        flags: why `uncertainty` may not cover the error, by code with a
            one-line reason: "biased" (a check of the model against the data
            failed, so a model mismatch may bias the answer beyond its
            uncertainty), "clipped" (the estimate left the box: reported at
            its edge, with an infinite uncertainty). Empty when none applies.
    """

    best_factors: np.ndarray
    best_value: float
    experiments: int
    falls: int
    history: list[Evaluation] = field(default_factory=list)
    uncertainty: np.ndarray | None = None
    flags: dict[str, str] = field(default_factory=dict)


class BatchObjective(Protocol):
    """What `Strategy.optimize` needs: an `Outcome` for a batch of factor vectors.

    `push` (only passed when a strategy's `push()` names one) is the experiments' initial joint velocities;
    `steps` (only passed when a strategy's `horizon()` names one) shortens the
    batch's experiments to that many steps (`search.objective.Objective.run_batch`).
    """

    def evaluate_batch(
        self, factors: np.ndarray, *, record: bool = False, steps: int | None = None, push: np.ndarray | None = None
    ) -> Outcome: ...


class Searcher:
    """What strategies and identifiers share: the box, the budget, the generator and the history.

    Args:
        space: the factor space (names, gravity and Coriolis masks).
        low: (dim,) lower bounds of the search box.
        high: (dim,) upper bounds.
        budget: the most experiments the search may use (>= 1).
        seed: seed of the search's own `numpy.random.Generator`.
    """

    #: The name the registry knows it by (set by `search.registry`).
    name: ClassVar[str] = ""

    def __init__(self, *, space: FactorSpace, low: np.ndarray, high: np.ndarray, budget: int, seed: int = 0) -> None:
        if not isinstance(space, FactorSpace):
            raise ValueError(f"space must be an osc_env.core.space.FactorSpace, got {space!r}")
        self.space = space
        self.dim = space.dim
        self.low = np.asarray(low, dtype=float)
        self.high = np.asarray(high, dtype=float)
        if self.low.shape != (self.dim,) or self.high.shape != (self.dim,):
            raise ValueError(f"low and high must have shape ({self.dim},), got {self.low.shape} and {self.high.shape}")
        if not np.all(self.low < self.high):
            raise ValueError(
                f"search box needs low < high everywhere, got low={self.low.tolist()} high={self.high.tolist()}"
            )
        self.budget = check_int("budget", budget, low=1)
        self.seed = int(seed)
        self.rng = np.random.default_rng(self.seed)
        self.history: list[Evaluation] = []

    @property
    def remaining(self) -> int:
        """Experiments left in the budget."""
        return self.budget - len(self.history)

    def _lowest_standing(self, k: int | None = None) -> int | None:
        """Index of the lowest objective among the first `k` experiments that stood (None if none stood)."""
        best = None
        for i, e in enumerate(self.history[:k]):
            if not e.fell and (best is None or e.value < self.history[best].value):
                best = i
        return best

    def best_at(self, k: int) -> Evaluation | None:
        """The search's answer after its first `k` experiments, for error traces.

        By default the lowest objective among those that stood (None before
        any stood).
        """
        i = self._lowest_standing(k)
        return None if i is None else self.history[i]

    def _answer(self) -> Evaluation | None:
        """The experiment the result reports; by default the lowest standing one (else the lowest)."""
        i = self._lowest_standing()
        if i is None and self.history:
            i = min(range(len(self.history)), key=lambda j: self.history[j].value)
        return None if i is None else self.history[i]

    @property
    def result(self) -> SearchResult:
        """The answer so far, with the whole history."""
        best = self._answer()
        if best is None:
            return SearchResult((self.low + self.high) / 2, float("inf"), len(self.history), 0, list(self.history))
        falls = sum(e.fell for e in self.history)
        return SearchResult(best.factors.copy(), best.value, len(self.history), falls, list(self.history))


class Strategy(Searcher, ABC):
    """Base of the ask/tell strategies: owns history, budget and result; subclasses implement the hooks.

    Hooks:
        `_propose()`: the next factor vectors, (k, dim); the base trims them to the budget.
        `_update(factors, values, fell, records)`: learn from a told batch
            (the history already holds it).
        `_recommend()`: the history index of the strategy's own estimate, or
            None for the base rule (the lowest standing objective). A
            strategy that names its estimate sets `recommends = True`; its
            `result` and `best_at` then follow the estimates it named.
        `horizon()`: the steps the experiments of the last `ask()` should
            run, or None (the default) for the plant's own horizon.

    Set `wants_records = True` to be handed the sensor readings (`Readings`) of
    every experiment in `_update`.
    """

    wants_records: ClassVar[bool] = False
    recommends: ClassVar[bool] = False

    def __init__(self, *, space: FactorSpace, low: np.ndarray, high: np.ndarray, budget: int, seed: int = 0) -> None:
        super().__init__(space=space, low=low, high=high, budget=budget, seed=seed)
        self._estimates: list[tuple[int, int]] = []  # (experiments told so far, history index)

    @abstractmethod
    def _propose(self) -> np.ndarray:
        """Factor vectors to evaluate next, (k, dim); an empty array ends the search."""

    def _update(
        self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray, records: list[Readings] | None
    ) -> None:
        """Learn from the batch just told (default: nothing to learn)."""
        del factors, values, fell, records

    def _recommend(self) -> int | None:
        """History index of the current estimate, None for none yet (only read when `recommends`)."""
        return None

    def ask(self) -> np.ndarray:
        """Factor vectors to evaluate next, (k, dim), k <= `remaining`."""
        x = np.atleast_2d(self._propose())
        self._note_estimate()  # a proposal may settle the estimate from experiments already run
        return x[: self.remaining]

    def tell(
        self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray, records: list[Readings] | None = None
    ) -> None:
        """Record the outcomes of the last `ask()` and hand them to `_update`."""
        x = np.atleast_2d(np.asarray(factors, dtype=float))
        v = np.atleast_1d(np.asarray(values, dtype=float))
        f = np.atleast_1d(np.asarray(fell, dtype=bool))
        for xi, vi, fi in zip(x, v, f, strict=True):
            self.history.append(Evaluation(np.array(xi, dtype=float), float(vi), bool(fi)))
        self._update(x, v, f, records)
        self._note_estimate()

    def _note_estimate(self) -> None:
        if not self.recommends:
            return
        index = self._recommend()
        if index is not None and (not self._estimates or self._estimates[-1][1] != index):
            self._estimates.append((len(self.history), int(index)))

    def horizon(self) -> int | None:
        """Steps for the experiments of the last `ask()` (None: the plant's own); `optimize` passes it on."""
        return None

    def push(self) -> np.ndarray | None:
        """The (n,) initial joint velocities of the experiments of the last `ask()` (None: the plant's default
        push); `optimize` passes it on."""
        return None

    def stop(self) -> bool:
        """Whether the search is done; by default when the budget is spent."""
        return self.remaining <= 0

    def best_at(self, k: int) -> Evaluation | None:
        """The answer after the first `k` experiments: the estimate then (if `recommends`), else the base rule."""
        if not self.recommends:
            return super().best_at(k)
        best = None
        for seen, index in self._estimates:
            if seen > k:
                break
            best = self.history[index]
        return best

    def _answer(self) -> Evaluation | None:
        if self.recommends and self._estimates:
            return self.history[self._estimates[-1][1]]
        return super()._answer()

    def optimize(
        self, objective: BatchObjective, *, callback: Callable[[Strategy], None] | None = None
    ) -> SearchResult:
        """Ask, evaluate in one batch (of `horizon()` steps when it names them), tell, until `stop()`."""
        while not self.stop():
            x = self.ask()
            if len(x) == 0:
                break
            # only what the strategy names is passed: an objective of its own need not take steps or push
            named: dict[str, Any] = {"steps": self.horizon(), "push": self.push()}
            out = objective.evaluate_batch(
                x, record=self.wants_records, **{k: v for k, v in named.items() if v is not None}
            )
            self.tell(x, out.values, out.fell, out.records)
            if callback is not None:
                callback(self)
        return self.result


class Identifier(Searcher, ABC):
    """Base of the searches that cannot ask/tell: excitation least squares, `mujoco.sysid`, RL.

    An identifier runs on the objective itself (its own experiment through
    the objective, which counts it, or training on the objective) and
    implements `identify(objective) -> SearchResult`. It appends what it ran
    to `history` like a strategy, so the benchmark scores both alike.
    """

    @abstractmethod
    def identify(self, objective: Any) -> SearchResult:
        """Identify the factors on `objective` within the budget."""


def run_search(searcher: Searcher, objective: Any) -> SearchResult:
    """Drive a strategy (`optimize`) or an identifier (`identify`) on `objective`."""
    if isinstance(searcher, Strategy):
        return searcher.optimize(objective)
    if isinstance(searcher, Identifier):
        return searcher.identify(objective)
    raise TypeError(f"not a Strategy or Identifier: {searcher!r}")

"""One benchmark run: build the objective, the box and the search, run it, score it."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from osc_env.core.scoring import max_coriolis_error, max_gravity_error
from search.base import Searcher, SearchResult, run_search
from search.bench.box import draw_box
from search.bench.inputs import inputs_digest
from search.bench.record import TARGETS, RunRow, RunSpec


def error_trace(searcher: Searcher) -> list[float]:
    """Max gravity error of the best-so-far factors after each experiment of a finished search.

    Best so far is `best_at(k)`: the strategy's own estimate where it tracks
    one, else the lowest objective among the first k experiments that stood.
    Infinite while there is none (or it fell).
    """
    trace = []
    for k in range(1, len(searcher.history) + 1):
        b = searcher.best_at(k)
        trace.append(math.inf if b is None or b.fell else max_gravity_error(b.factors, searcher.space))
    return trace


def first_met(trace: Sequence[float], target: float) -> int | None:
    """Experiments until the trace first reached `target` (1-based), None if never."""
    for k, err in enumerate(trace, start=1):
        if err <= target:
            return k
    return None


def _ran_at(factors: np.ndarray, answer: np.ndarray) -> bool:
    """Whether an experiment at `factors` ran at the answer: equal where the answer is a number (a NaN factor is
    one the strategy says it cannot see, which the experiment had to run at some value)."""
    seen = ~np.isnan(answer)
    return bool(np.array_equal(factors[seen], answer[seen]))


def _estimate(result: SearchResult) -> bool:
    """Whether the answer is an estimate that no experiment measured (its value NaN by convention): none ran at
    it, or only one that measured no oscillation (an identifier's excitation, value inf)."""
    return not any(_ran_at(e.factors, result.best_factors) and not math.isinf(e.value) for e in result.history)


def _best_fell(result: SearchResult) -> bool:
    """Whether the experiment the answer came from fell; False for an estimate no experiment ran at (value NaN)."""
    if math.isnan(result.best_value):
        return False
    for e in result.history:
        if _ran_at(e.factors, result.best_factors) and e.value == result.best_value:
            return bool(e.fell)
    return True


def run_one(spec: RunSpec, nthread: int | None = 1) -> tuple[RunRow, dict[str, Any]]:
    """Run one benchmark run; returns its record and its trace record (`{"key": [...], "trace": [...]}`)."""
    from search.objective import Objective
    from search.registry import make_strategy

    objective = Objective(spec.env, env_kwargs=spec.env_options, nthread=nthread, seed=spec.seed)
    space = objective.space
    low, high = draw_box(spec.seed, space.dim)
    searcher = make_strategy(spec.strategy, space=space, low=low, high=high, budget=spec.budget, seed=spec.seed)
    t0 = time.perf_counter()
    common = {"spec": spec, "box_low": [float(v) for v in low], "box_high": [float(v) for v in high]}
    try:
        if spec.inputs and inputs_digest(spec.env_options) != spec.inputs:
            raise ValueError("the model's files changed after the benchmark was planned; rerun to measure them")
        result = run_search(searcher, objective)
        if math.isinf(result.best_value) or (math.isnan(result.best_value) and not _estimate(result)):
            raise ValueError(f"the answer's objective value is {result.best_value}, not a measurement")
    except Exception as exc:  # a run that fails is a result too (e.g. a solver refusing), never a lost benchmark
        failed = RunRow(
            experiments=objective.experiments,
            falls=objective.falls,
            best_value=math.inf,
            best_fell=True,
            max_gravity_error=math.inf,
            max_coriolis_error=None,
            to_target={t: None for t in TARGETS},
            error=" ".join(f"{type(exc).__name__}: {exc}".split()),
            factors={name: None for name in space.names},
            errors={name: None for name in space.names},
            wall_s=time.perf_counter() - t0,
            **common,  # type: ignore[arg-type]
        )
        return failed, {"key": list(spec.key), "trace": error_trace(searcher)}
    wall = time.perf_counter() - t0
    trace = error_trace(searcher)
    err = np.abs(result.best_factors - 1.0)
    coriolis = max_coriolis_error(result.best_factors, space)
    record = RunRow(
        experiments=result.experiments,
        falls=result.falls,
        best_value=float(result.best_value),
        best_fell=_best_fell(result),
        max_gravity_error=max_gravity_error(result.best_factors, space),
        max_coriolis_error=None if math.isnan(coriolis) else coriolis,
        to_target={t: first_met(trace, t) for t in TARGETS},
        error="",
        factors={name: float(f) for name, f in zip(space.names, result.best_factors, strict=True)},
        errors={name: float(e) for name, e in zip(space.names, err, strict=True)},
        wall_s=wall,
        **common,  # type: ignore[arg-type]
    )
    return record, {"key": list(spec.key), "trace": trace}

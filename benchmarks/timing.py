"""The one timer of the benchmark scripts: the best of a few wall-clock runs (the least disturbed)."""

from __future__ import annotations

import time
from collections.abc import Callable


def best_times(fn: Callable[[], object], repeats: int) -> tuple[float, float]:
    """The shortest of `repeats` wall-clock times (s) of `fn()`, and the shortest process CPU time (s, all
    threads together): the work done, which a loaded machine disturbs less than the wall clock."""
    walls, cpus = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return min(walls), min(cpus)


def best_time(fn: Callable[[], object], repeats: int) -> float:
    """The shortest of `repeats` wall-clock times (s) of `fn()`."""
    return best_times(fn, repeats)[0]

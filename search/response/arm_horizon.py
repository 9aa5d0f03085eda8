"""How long an arm experiment may run before its unstable modes tip it: the steps of the next experiment, from the
readings of the last one (docs/method.md section 12).

On 3D arms, factors above the truth leave unstable modes (and joints that
gravity does not load can be spun up by the Coriolis mismatch until they
reach a stop), so a design that stands for a while falls before the horizon.
An experiment that ends before the arm has gone far stands, and its rows are
as exact as those of a long one. `next_steps` decides the length from what
the searcher sees of its own last experiment, never from the truth:

- the first experiment runs `probe` steps;
- after a fall at step F, the next runs F // 2;
- after an experiment that stood for T steps, take per joint j the running
  maximum e_j(k) of its reading |q_j - q*_j| (its excursion so far) and the
  growth rate the second half of the record shows,
  rho_j = ln(e_j(T) / e_j(T // 2)) / (T - T // 2) per step; assume it goes on,
  and end the next experiment where the first joint would reach `excursion`
  rad: T + ln(excursion / e_j(T)) / rho_j. A record that already went past
  `excursion` ends the next at the step it first did. A linear drift
  (ratio 2) is extrapolated as if it were exponential, so it is cut early
  rather than late; a bounded oscillation (ratio near 1) is not cut.
- never more than `growth` times the last experiment (the extrapolation is
  from one design to the next), nor more than the plant's steps, nor fewer
  than `min_steps`.

The readings are the same under noise (the excursion of noisy readings
grows no faster than that of the state, so noise does not shorten them).
"""

from __future__ import annotations

import math

import numpy as np

#: Excursions below this (rad) are round-off, not motion: they are counted as this much.
FLOOR = 1e-12


def growth_fit(env: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(p, rho) per joint: the curve e(k) = c k^p exp(rho k) through each column of `env` (T + 1, n) at the steps
    T // 4, T // 2 and T (T >= 4), with p, rho >= 0 (rho per step).

    A negative rho is refitted as a power law through the last two points (p >= 0).
    """
    steps = len(env) - 1
    ks = np.array([steps // 4, steps // 2, steps], dtype=float)
    a = np.column_stack([np.ones(3), np.log(ks), ks])
    c, p, rho = np.linalg.solve(a, np.log(env[ks.astype(int)]))
    del c
    power = np.log(env[steps] / env[steps // 2]) / np.log(ks[2] / ks[1])
    p = np.where(rho > 0, p, power)
    return np.maximum(p, 0.0), np.maximum(rho, 0.0)


def reach_step(steps: int, p: float, rho: float, factor: float, full: int) -> float:
    """The step t > `steps` at which (t / steps)^p exp(rho (t - steps)) = `factor` (> 1), or inf beyond `full`."""

    def grown(t: float) -> float:
        return p * math.log(t / steps) + rho * (t - steps)

    target = math.log(factor)
    if grown(full) < target:
        return math.inf
    lo, hi = float(steps), float(full)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if grown(mid) < target else (lo, mid)
    return lo


def next_steps(
    qpos: np.ndarray | None,
    fall_step: int | None,
    *,
    full: int,
    probe: int,
    excursion: float,
    reach: float,
    growth: float = 4.0,
    min_steps: int = 10,
) -> int:
    """The steps of the next experiment, from the last one's angle readings (None before any experiment).

    Args:
        qpos: (T + 1, n) the last experiment's readings of q - q* up to its
            end or fall, or None for the first experiment.
        fall_step: the step (1-based) at which it fell, or None.
        full: the plant's own steps (the most an experiment may run).
        probe: steps of the first experiment.
        excursion: how far (rad) from q* a joint whose growth is exponential
            may be extrapolated to go.
        reach: the same for a joint whose growth is a power of time (a drift).
        growth: the most the steps may grow from one experiment to the next.
        min_steps: the fewest steps an experiment runs.
    """
    low = min(min_steps, full)

    def clip(steps: float) -> int:
        return int(min(max(math.floor(steps), low), full))

    if qpos is None:
        return clip(probe)
    if fall_step is not None:
        return clip(fall_step // 2)
    steps = len(qpos) - 1
    if steps < 4:
        return clip(growth * max(steps, 1))
    env = np.maximum.accumulate(np.maximum(np.abs(np.asarray(qpos, dtype=float)), FLOOR), axis=0)
    p, rho = growth_fit(env)
    exponential = rho * (steps - steps // 2) > p * math.log(2.0)
    cap = np.where(exponential, excursion, reach)
    limit = growth * steps
    for j in range(env.shape[1]):
        crossed = np.flatnonzero(env[:, j] >= cap[j])
        if len(crossed):
            limit = min(limit, float(crossed[0]))
        else:
            limit = min(limit, reach_step(steps, float(p[j]), float(rho[j]), cap[j] / env[steps, j], full))
    return clip(limit)

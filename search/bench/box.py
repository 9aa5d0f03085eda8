"""The benchmark's search box: drawn per seed so that 1.0 sits on no grid node or bisection midpoint."""

from __future__ import annotations

import numpy as np

from osc_env.core.checks import check_int

#: Where the per-seed box comes from: low in LOW_RANGE, high in HIGH_RANGE, per factor.
LOW_RANGE = (0.6, 0.9)
HIGH_RANGE = (1.6, 2.4)
#: 1.0 keeps at least this distance from the box centre and from every dyadic
#: point low + m (high - low) / 2^p, p <= FAIR_DEPTH (grid nodes, bisection midpoints).
FAIR_MARGIN = 1e-3
FAIR_DEPTH = 6


def box_is_fair(low: np.ndarray, high: np.ndarray, *, margin: float = FAIR_MARGIN, depth: int = FAIR_DEPTH) -> bool:
    """Whether 1.0 keeps `margin` from the centre and every dyadic point of depth <= `depth` on each side.

    Args:
        low: (d,) lower bounds.
        high: (d,) upper bounds.
        margin: the distance 1.0 must keep.
        depth: dyadic depth p of the points low + m (high - low) / 2^p checked.
    """
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    for lo, hi in zip(low, high, strict=True):
        points = lo + np.arange(2**depth + 1) * (hi - lo) / 2**depth
        if np.min(np.abs(points - 1.0)) <= margin:
            return False
    return True


def draw_box(seed: int, n_factors: int) -> tuple[np.ndarray, np.ndarray]:
    """The search box of one seed, (n_factors,) low and high.

    Per factor low is uniform in [0.6, 0.9] and high in [1.6, 2.4], from a
    generator seeded by (seed, n_factors); boxes that put 1.0 within 1e-3 of
    the centre, a grid node or a bisection midpoint (dyadic points to depth
    6) are drawn again. Every strategy of a seed gets the same box.
    """
    seed = check_int("seed", seed, low=0, unit="")
    n_factors = check_int("n_factors", n_factors, low=1)
    rng = np.random.default_rng([seed, n_factors])
    for _ in range(10_000):
        low = rng.uniform(*LOW_RANGE, size=n_factors)
        high = rng.uniform(*HIGH_RANGE, size=n_factors)
        if box_is_fair(low, high):
            return low, high
    raise RuntimeError(f"no fair box found for seed {seed}")  # pragma: no cover  (probability ~0)

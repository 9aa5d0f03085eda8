"""The factor space of an experiment: which factor is which (numpy only).

A strategy searches a box over factor vectors; what it may assume about each
coordinate comes from a `FactorSpace`: gravity factors each have their own
fall cliff at the optimum (bisection and the grid's boundary rule use them,
and the headline metric scores them), Coriolis factors are weakly
identifiable (reported, not scored), and factors in neither mask (a general
arm's unidentifiable bodies) are searched but neither scored nor reported.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["FactorSpace"]


@dataclass(frozen=True)
class FactorSpace:
    """Names and roles of the factors of one experiment, each tuple of length `dim`.

    Attributes:
        names: factor names in action order, e.g. ("f_g1", "f_g2", "f_c2").
        gravity: True for factors that each have their own fall cliff at the
            optimum (scored by `osc_env.core.scoring.max_gravity_error`).
        coriolis: True for factors reported as the max Coriolis error, not scored.
        chain: n of a planar n-link chain; None for a general serial arm.
    """

    names: tuple[str, ...]
    gravity: tuple[bool, ...]
    coriolis: tuple[bool, ...]
    chain: int | None = None

    def __post_init__(self) -> None:
        d = len(self.names)
        if d < 1 or len(self.gravity) != d or len(self.coriolis) != d:
            raise ValueError(
                f"names, gravity and coriolis must have one entry per factor (>= 1), got lengths "
                f"{len(self.names)}, {len(self.gravity)}, {len(self.coriolis)}"
            )
        both = [n for n, g, c in zip(self.names, self.gravity, self.coriolis, strict=True) if g and c]
        if both:
            raise ValueError(f"a factor is either gravity or Coriolis, not both: {both}")

    @property
    def dim(self) -> int:
        """Number of factors."""
        return len(self.names)

    @property
    def gravity_index(self) -> np.ndarray:
        """Indices of the gravity factors, ascending."""
        return np.flatnonzero(self.gravity)

    @property
    def coriolis_index(self) -> np.ndarray:
        """Indices of the Coriolis factors, ascending."""
        return np.flatnonzero(self.coriolis)

    @classmethod
    def for_chain(cls, n: int) -> FactorSpace:
        """The 2n - 1 factors of a planar n-link chain: `[f_g1 .. f_gn, f_c2 .. f_cn]`."""
        from osc_env.core.checks import check_int

        n = check_int("n_links", n, low=1)
        names = tuple(f"f_g{k}" for k in range(1, n + 1)) + tuple(f"f_c{k}" for k in range(2, n + 1))
        return cls(names, (True,) * n + (False,) * (n - 1), (False,) * n + (True,) * (n - 1), chain=n)

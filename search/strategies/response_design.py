"""The options `response-fit` takes on a planar chain and on a serial arm alike, checked once.

`search.strategies.response_fit.ResponseFit` (chains) and
`search.strategies.response_fit_arm.ArmResponseFit` (arms) both walk the
design down towards the estimated cliff, one standing experiment at a time,
from the recorded readings; the options of that walk and of its early stop
are this base class's.
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np

from osc_env.core.checks import check_real, show
from search.base import Readings, Strategy


class ResponseDesign(Strategy):
    """The shared options of the response fits' design and early stop (`ResponseFit`, `ArmResponseFit`).

    Args:
        margin: the smallest distance kept above the estimated cliff.
        sigmas: standard deviations added to the margin.
        first_step: step of the first lowering, as a fraction of the box (below 1).
        max_step: most of the way from the last design to the target in one move (at most 1).
        gtol: early-stop tolerance on the gravity factors' std.
        ctol: early-stop tolerance on the Coriolis factors' std (a chain's; arms have none).
        friction: also fit unknown viscous and Coulomb joint friction of the plant.
        kinematics: what the searcher knows of the plant, a `kinematics_type`; None to
            take it from the objective in `optimize`.
        **kwargs: as for `Strategy`.
    """

    wants_records: ClassVar[bool] = True
    kinematics_type: ClassVar[type]  # each plant's: what `kinematics` must be

    def __init__(
        self,
        *,
        margin: float = 0.01,
        sigmas: float = 4.0,
        first_step: float = 0.15,
        max_step: float = 0.7,
        gtol: float = 1e-7,
        ctol: float = 1e-7,
        friction: bool = False,
        kinematics: Any = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        self.margin = check_real("margin", margin, low=0, low_open=True)
        self.sigmas = check_real("sigmas", sigmas, low=0, low_open=True)
        self.first_step = check_real("first_step", first_step, low=0, high=1, low_open=True, high_open=True)
        self.max_step = check_real("max_step", max_step, low=0, high=1, low_open=True)
        self.gtol = check_real("gtol", gtol, low=0, low_open=True)
        self.ctol = check_real("ctol", ctol, low=0, low_open=True)
        if not isinstance(friction, bool):
            raise ValueError(f"friction must be True or False, got {friction!r}")
        self.friction = friction
        if kinematics is not None and not isinstance(kinematics, self.kinematics_type):
            raise ValueError(f"kinematics must be a {self.kinematics_type.__name__} or None, got {show(kinematics)}")
        self.kinematics: Any = kinematics  # each subclass's `kinematics_type` or None

    def _recorded(
        self, factors: np.ndarray, fell: np.ndarray, records: list[Readings] | None
    ) -> list[tuple[np.ndarray, Readings, bool]]:
        """The batch told, as (factors, readings, fell) per experiment, once all of it is checked (before any is used).

        Raises:
            ValueError: no records, no kinematics, or readings without qpos and qvel.
        """
        if records is None:
            raise ValueError("response-fit needs the recorded readings of its experiments (records=...)")
        if self.kinematics is None:
            raise ValueError(f"response-fit needs the plant's kinematics (a {self.kinematics_type.__name__})")
        told = list(zip(np.atleast_2d(factors), records, np.atleast_1d(fell), strict=True))
        if any(r.qpos is None or r.qvel is None for _, r, _ in told):
            raise ValueError("response-fit needs qpos and qvel readings; run the objective with record=True")
        return [(np.array(x, dtype=float), r, bool(f)) for x, r, f in told]

    def _above_falls(self, x: np.ndarray) -> np.ndarray:
        """`x`, the design's leading factors, kept `margin` above the highest design that fell (factor by factor)."""
        fell = [e.factors[: len(x)] for e in self.history if e.fell]
        return np.maximum(x, np.max(fell, axis=0) + self.margin) if fell else x

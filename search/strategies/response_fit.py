"""`response-fit`: identify every factor from the recorded responses (docs/method.md section 9)."""

from __future__ import annotations

import inspect
from typing import Any, ClassVar

import numpy as np

from search.base import Evaluation, Readings, SearchResult
from search.response.estimator import METHODS, Estimate, Kinematics, accumulate, new_moments, solve
from search.response.threads import one_blas_thread
from search.strategies.response_design import ResponseDesign


def _arm_only_options() -> set[str]:
    """The options only the arm's variant takes (its `__init__`'s, less the shared design's and `method`)."""
    from search.strategies.response_fit_arm import ArmResponseFit

    def names(init: Any) -> set[str]:
        return {p.name for p in inspect.signature(init).parameters.values() if p.kind is p.KEYWORD_ONLY}

    return names(ArmResponseFit.__init__) - names(ResponseDesign.__init__) - {"method"}


class ResponseFit(ResponseDesign):
    """Fit the closed-loop equations to the recorded readings of all experiments so far.

    It sees the readings (joint angles and rates as the sensors saw them, up
    to a fall) of its own experiments, and the kinematics (link lengths,
    timestep, gravity) from the objective; never torques, masses or the true
    parameters. It does not assume the optimum: the estimate is the action
    times an unknown nominal, the truth unknown (`search.response`).

    Design, one experiment at a time:

    1. Gravity factors at the top of the box (where the arm surely stands),
       Coriolis factors at the box centre.
    2. Gravity factors `first_step` of the box width lower (still high): two
       distinct values per factor are what separates truth from nominal.
    3. Then each gravity factor at the running estimate plus a margin,
       `margin + sigmas * std` (the margin shrinks as the uncertainty does),
       never more than `max_step` of the way down from the last design at
       once (straight up when the target rose above it), and never below
       `margin` above the highest design that fell. Closer to the cliff the arm oscillates more
       slowly with a larger amplitude, so each experiment says more. A fall
       doubles `margin` for the rest of the run. Coriolis factors are drawn
       in the upper half of their box (larger compensation terms).

    Every experiment is pooled into one fit (`search.response.fit`, instrumental
    variables by default); of a recording it keeps only the fit's pooled sums
    (`search.response.stats.Moments`), so its memory does not grow with the
    steps. After each experiment the estimate is recorded:
    `best_at(k)` reports it (an estimate, not an experiment: its `value` is
    NaN) and `uncertainty` its standard deviation per factor (inf for a
    factor clipped to the box). `flags` says why the uncertainty may not
    cover the error: "biased" (a check of the model against the data failed,
    `search.response.stats`) and "clipped". It stops early
    once every gravity factor's std is below `gtol` and every Coriolis
    factor's below `ctol`.

    Args:
        method: estimator, one of `search.response.estimator.METHODS`.
        gtol: early-stop tolerance on the gravity factors' std.
        margin, sigmas, first_step, max_step, ctol: as for
            `search.strategies.response_design.ResponseDesign`.
        friction: also fit unknown viscous and Coulomb joint friction of the
            plant (`search.response.estimator.experiment_rows`).
        kinematics: the known kinematics (`search.response.estimator.Kinematics`);
            None to take `objective.kinematics` in `optimize`.
        **kwargs: as for `Strategy`.
    """

    kinematics_type: ClassVar[type] = Kinematics

    def __new__(cls, **kwargs: Any) -> Any:
        """A serial arm's space (`space.chain` None) gets `search.strategies.response_fit_arm.ArmResponseFit`."""
        if getattr(kwargs.get("space"), "chain", 0) is not None:
            return super().__new__(cls)
        if cls is not ResponseFit:
            raise ValueError(f"{cls.__name__} needs a planar chain (space.chain), got a general arm")
        from search.strategies.response_fit_arm import ArmResponseFit

        return ArmResponseFit(**kwargs)  # not a ResponseFit: Python does not initialise it again

    @classmethod
    def variants(cls) -> tuple[type, ...]:
        """The classes `__new__` may hand a space to, whose options `make_strategy` accepts too."""
        from search.strategies.response_fit_arm import ArmResponseFit

        return (ArmResponseFit,) if cls is ResponseFit else ()

    def __init__(self, *, method: str = "iv", gtol: float = 1e-10, **kwargs: Any) -> None:
        arm_only = sorted(set(kwargs) & _arm_only_options())
        if arm_only:
            raise ValueError(f"option(s) {arm_only} of response-fit apply on a serial arm's space, not a planar chain")
        super().__init__(gtol=gtol, **kwargs)
        if self.space.chain is None:
            raise ValueError("response-fit needs a planar chain (space.chain), got a general arm")
        self.n_links = self.space.chain
        if method not in METHODS:
            raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}")
        self.method = method
        self._factors: list[np.ndarray] = []  # of every experiment told
        self._pool = new_moments(self.n_links)  # the fit's pooled sums: no recording is kept
        self.estimates: list[Estimate | None] = []  # after each experiment
        self._design = self.high.copy()

    # -- the loop ---------------------------------------------------------------

    def optimize(self, objective: Any, *, callback: Any = None) -> SearchResult:
        """The base loop (readings come as `Readings`); the kinematics from `objective.kinematics` first.

        Refuses a plant whose controller does not apply the compensation of
        the current readings as computed (a control `delay` or a
        `torque_limit`): the closed-loop equations would not hold. A one-link
        plant with reading or actuator noise (`config.noisy`) is fitted with
        predetermined instruments (`search.response.estimator.new_moments`).
        """
        cfg = getattr(getattr(objective, "experiment", None), "config", None)
        delay = int(getattr(cfg, "delay", 0))
        limit = getattr(cfg, "torque_limit", None)
        if delay or limit is not None:
            raise ValueError(
                f"response-fit models the compensation of the current readings; got delay={delay!r}, "
                f"torque_limit={limit!r} (use delay=0 and no torque limit)"
            )
        if self.kinematics is None:
            self.kinematics = objective.kinematics
        if bool(getattr(cfg, "noisy", False)) and self.n_links == 1 and self._pool.experiments == 0:
            # Under noise the equations' own filtered instruments are biased (errors in variables, and the
            # feedback of each step's noise into the later motion): predetermined ones are not. With two links
            # or more they are weak (docs/method.md section 9): their coupling columns hold twice-differenced
            # angles, whose noise only the long two-sided kernel removes.
            self._pool = new_moments(self.n_links, predetermined=True)
        return super().optimize(objective, callback=callback)

    def _propose(self) -> np.ndarray:
        n, k = self.n_links, len(self.history)
        x = (self.low + self.high) / 2.0
        if k == 0:
            x[:n] = self.high[:n]
        else:
            x[n:] = self.rng.uniform(x[n:], self.high[n:])
            prev = self.history[-1].factors[:n]
            est = self.estimates[-1]
            if k == 1 or est is None or not np.all(np.isfinite(est.factors[:n])):
                x[:n] = prev - self.first_step * (self.high[:n] - self.low[:n])
            else:
                target = est.factors[:n] + self.margin + self.sigmas * est.spread[:n]
                # Down towards the target a step at a time; straight up when the target rose above.
                x[:n] = np.where(target < prev, prev - self.max_step * (prev - target), target)
                # Never back into a region that fell (under actuator noise a stiff-enough arm still
                # random-walks out of the window): stay `margin` above the highest design that fell.
                x[:n] = self._above_falls(x[:n])
            x[:n] = np.clip(x[:n], self.low[:n], self.high[:n])
        self._design = x.copy()
        return x[None, :]

    def _update(
        self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray, records: list[Readings] | None
    ) -> None:
        for x, r, f in self._recorded(factors, fell, records):
            rec = Readings(x, np.asarray(r.qpos), np.asarray(r.qvel))
            self._factors.append(rec.factors)
            accumulate(self._pool, rec, self.kinematics, method=self.method)
            if f:
                self.margin *= 2.0
            self.estimates.append(self._fit())

    def _fit(self) -> Estimate | None:
        n = self.n_links
        distinct = all(len({round(float(f[a]), 12) for f in self._factors}) >= 2 for a in range(n))
        if not distinct:
            return None
        with one_blas_thread():
            est = solve(self._pool, n, friction=self.friction)
        return est if np.all(np.isfinite(est.factors[:n])) else None

    def stop(self) -> bool:
        if super().stop():
            return True
        est = self.estimates[-1] if self.estimates else None
        if est is None or len(self.history) < 3:
            return False
        n = self.n_links
        # The spread (noise and model shift): the round-off floor in `std` does not shrink with more data.
        return bool(np.all(est.spread[:n] < self.gtol) and np.all(est.spread[n:] < self.ctol))

    # -- what it reports ----------------------------------------------------------

    def best_at(self, k: int) -> Evaluation | None:
        """The estimate after the first `k` experiments (None before there is one)."""
        for est in reversed(self.estimates[: max(k, 0)]):
            if est is not None:
                return Evaluation(self._clean(est.factors), float("nan"), False)
        return None

    def _clean(self, f: np.ndarray) -> np.ndarray:
        """The estimate as reported: clipped to the box, unidentified (NaN) Coriolis factors at its centre.

        Under noise a Coriolis factor's ratio kappa / kappa' can leave the box
        when kappa' (seen only through the small velocity-squared terms of
        the compensation) is barely identified; its `uncertainty` says so.
        """
        centre = (self.low + self.high) / 2.0
        return np.clip(np.where(np.isfinite(f), f, centre), self.low, self.high)

    def _current(self) -> Estimate | None:
        return next((e for e in reversed(self.estimates) if e is not None), None)

    def _outside(self, est: Estimate) -> np.ndarray:
        """Factors whose estimate left the box (reported clipped to its edge)."""
        return np.isfinite(est.factors) & ((est.factors < self.low) | (est.factors > self.high))

    @property
    def uncertainty(self) -> np.ndarray:
        """(2n - 1,) standard deviation of each factor of the current estimate (inf before one, and where clipped)."""
        est = self._current()
        if est is None:
            return np.full(self.dim, np.inf)
        return np.where(self._outside(est), np.inf, est.std)

    @property
    def flags(self) -> dict[str, str]:
        """Why `uncertainty` may not cover the error of the current estimate, by code ("biased", "clipped")."""
        est = self._current()
        if est is None:
            return {}
        flags = dict(est.flags)
        out = np.flatnonzero(self._outside(est))
        if len(out):
            names = ", ".join(f"{self.space.names[i]} = {est.factors[i]:.6g}" for i in out)
            flags["clipped"] = f"the estimate left the box ({names}); reported at the box edge, uncertainty inf"
        return flags

    def _answer(self) -> Evaluation | None:
        """The last estimate (`value` NaN: no experiment ran at it); before one, the base rule."""
        best = self.best_at(len(self.history))
        return super()._answer() if best is None else best

    @property
    def result(self) -> SearchResult:
        """The answer with its `uncertainty` and `flags`."""
        base = super().result
        base.uncertainty = self.uncertainty
        base.flags = self.flags
        return base


class ResponseFitFriction(ResponseFit):
    """`response-fit` that also fits unknown viscous and Coulomb joint friction of the plant (`friction=True`)."""

    def __init__(self, *, friction: bool = True, **kwargs: Any) -> None:
        super().__init__(friction=friction, **kwargs)

"""`response-fit` on a serial arm: every seen body's factor from a few standing experiments (docs/method.md section 12).

`ResponseFit` hands an arm's space (`space.chain is None`) to `ArmResponseFit`;
one strategy name for chains and arms.
"""

from __future__ import annotations

import importlib.util
from typing import Any, ClassVar

import numpy as np

from osc_env.core.checks import check_int, check_real
from search.base import Evaluation, Readings, SearchResult
from search.response.arm_fit import ArmEstimate, Pool, misfit, solve
from search.response.arm_horizon import held, next_steps, passed, sensor_noise
from search.response.arm_rows import (
    FORMS,
    MISSING_PIN,
    SLIDE_SHARE,
    ArmKinematics,
    RowBuilder,
    kinematics_of,
    n_unknowns,
)
from search.response.threads import one_blas_thread
from search.strategies.response_design import ResponseDesign

#: Under sensor noise, the shortest low-pass kernel of the rows, s (`search.response.arm_rows.RowBuilder`).
NOISY_SPAN = 0.5
#: After a record whose motion was held (`search.response.arm_horizon.held`), the next push is this many times
#: larger, up to the plant's bound (`osc_env.arm.experiment.ArmExperiment.max_push`).
PUSH_GROWTH = 4.0


class ArmResponseFit(ResponseDesign):
    """Fit the arm's closed-loop rows to the recorded readings of all experiments so far.

    It sees the readings (joint angles and rates, up to a fall) of its own
    experiments and the arm's kinematics (`search.response.arm_rows.ArmKinematics`):
    never torques, masses, inertias, armatures or the true parameters. It does
    not assume the optimum: each body's nominal is an unknown psi_b and the
    plant's body theta_b psi_b, theta_b the optimum factor.

    Design, one experiment at a time:

    1. The first n_seen + 1 experiments separate the bodies (affinely
       independent factor vectors, which the fit needs): every factor at
       the top of the box, then each body the space marks as seen
       (`space.gravity`) lowered alone by `first_step` of the box width.
    2. Then each identified factor at the running estimate plus
       `margin + sigmas * std`, but at least halfway down from the last
       design to the estimate plus `margin` (an std that stays large, inf
       at the box's edge or on bodies whose gravity loads are nearly alike,
       must not hold the design where the data says little), at most
       `max_step` of the way down at once (straight up when the target rose
       above it), never below `margin` above the highest design that fell
       (a fall doubles `margin`), with a seeded jitter of 10% of the step;
       a factor whose estimate the refinement holds at the top of the box
       (it says nothing) steps down by `first_step` of the box instead.
       Under sensor noise, by a seeded coin per body, half the identified bodies are
       raised by `spread` times U(0.5, 1): designs that stay apart body by
       body keep separating each plant body from its unknown nominal (30
       designs at one point add nothing to that). Unidentified bodies keep
       the top of the box.

    Each experiment is shortened (`horizon`) so that it ends before its
    unstable modes tip the arm (`search.response.arm_horizon.next_steps`):
    the first runs `probe` steps; each next one ends where the growth its
    predecessor's rate readings show, carried on, would take a joint
    `reach` rad from q* (its exponential part counted `safety` times), at
    most 4 times as long as its predecessor and at most the plant's steps;
    after a fall, half the fall step; and no longer than the step at which
    any earlier experiment whose design lies within 2 `first_step` of the
    box of the next one (every factor) had a joint at `reach / safety` rad
    from q* while its rate grew fast (`search.response.arm_horizon.passed`; or
    half its fall step): nearby designs
    grow alike, give or take the push's share in each mode. Under sensor
    noise an experiment after one that stood runs the plant's steps (every
    step counts, and a rate's growth is the noise's), but no longer than half
    the fall step of an earlier nearby design that fell. It reads its own
    readings only.

    Joint friction: each joint's viscous damping is always in the rows; a
    standing record whose motion died (`held`) switches each joint's Coulomb
    friction in too and grows the next push `PUSH_GROWTH` times, up to the plant's bound
    (`ArmExperiment.max_push`); a record whose push was then grown is
    repeated at the larger one (it does not count among the designs).

    It stops once every identified factor's std is below `gtol`. The
    answer's unidentified bodies (nothing in the data depends on their
    factor: G_b = 0 and no Coriolis effect) are NaN with an uncertainty of
    inf.

    Args:
        method: "naive" (exact rows from the rate readings; the only one for now).
        margin, sigmas, first_step, max_step: as for
            `search.strategies.response_design.ResponseDesign`; on an arm
            `max_step` defaults to 1 (straight to the target: an experiment
            that would fall there is shortened instead).
        spread: how far the coin raises a body above the design (factor
            units), under sensor noise only (the last experiment's readings
            break the Euler identity, `search.response.arm_horizon.sensor_noise`):
            noiseless, the rows are exact and a raised body only brings the
            unstable modes on sooner (kinova3, seed 2: 6e-4 after 12 with
            it, 4.5e-6 without).
        shorten: shorten the experiments as above (False: every one runs the
            plant's steps).
        probe: steps of the first experiment (the plant's, if fewer).
        reach, safety: how far (rad) from q* the next experiment's predicted
            excursion may go, and how many times its exponential part counts
            (`search.response.arm_horizon.next_steps`).
        rows: the rows' form (`search.response.arm_rows.RowBuilder`, `form`):
            "euler" (each step as semi-implicit Euler at the reading period),
            "integral" (the dynamics averaged over each reading interval), or
            "auto": the form of smaller misfit (`ArmEstimate.misfit`) at the
            first fit, kept from there on (`form` says which).
        gtol: early-stop tolerance on the identified factors' std.
        ctol, friction: `ResponseFit`'s options, checked alike; arms have no
            Coriolis factors, and friction=True is refused.
        kinematics: an `ArmKinematics`; None to read it from the objective's experiment.
        **kwargs: as for `Strategy`.
    """

    name = "response-fit"  # the registry's name: the arm variant `ResponseFit` hands an arm's space to

    kinematics_type: ClassVar[type] = ArmKinematics

    def __init__(
        self,
        *,
        method: str = "naive",
        max_step: float = 1.0,
        shorten: bool = True,
        probe: int = 30,
        reach: float = 1.0,
        safety: float = 5.0,
        spread: float = 0.3,
        rows: str = "euler",
        **kwargs: Any,
    ) -> None:
        super().__init__(max_step=max_step, **kwargs)
        if rows != "auto" and rows not in FORMS:
            raise ValueError(f"rows must be 'auto' or one of {FORMS}, got {rows!r}")
        self.rows = rows
        self.form = "euler" if rows == "auto" else rows  # the rows' form (`RowBuilder(form=)`) in use
        self.spread = check_real("spread", spread, low=0, unit="")
        if importlib.util.find_spec("pinocchio") is None:
            raise ValueError(MISSING_PIN)
        if method != "naive":
            raise ValueError(f"response-fit on arms supports method='naive' only, got {method!r}")
        if self.friction:
            raise ValueError("response-fit on arms does not fit joint friction, got friction=True")
        if not isinstance(shorten, bool):
            raise ValueError(f"shorten must be True or False, got {shorten!r}")
        self.shorten = shorten
        self.probe = check_int("probe", probe, low=1, unit=" steps")
        self.reach = check_real("reach", reach, low=0, low_open=True, unit=" rad")
        self.safety = check_real("safety", safety, low=1, unit="")
        self.seen = np.array(self.space.gravity, dtype=bool)
        self._builder: RowBuilder | None = None
        self._pool: Pool | None = None
        self.estimates: list[ArmEstimate | None] = []  # after each experiment
        self.full_steps: int | None = None  # the plant's steps, from the objective (`optimize`)
        self._readings: list[Readings] = []  # every experiment's readings, for the steps of the next (`horizon`)
        self._next: np.ndarray | None = None  # the design of the last `ask()`
        self._base: np.ndarray | None = None  # the last design before its spread
        self._noisy = False  # whether the last experiment's readings carry sensor noise (`_update`)
        self._push_base: np.ndarray | None = None  # the plant's default push (`optimize`)
        self._push_cap = np.inf  # the plant's bound on a joint's push rate
        self._push_now: np.ndarray | None = None  # the next experiments' push (None: the plant's default)
        self._decided: str | None = None  # with rows='auto', the form the first fit chose
        self._slide = 0.0  # with friction rows, the rate (rad/s) below which a joint's rows are left out
        self._moved = 0  # the records that count as designs (not those repeated at a grown push)

    def optimize(self, objective: Any, *, callback: Any = None) -> SearchResult:
        """The base loop; the kinematics from the objective's experiment first (`kinematics_of`).

        Refuses a controller that does not apply the compensation of the
        current readings as computed (a control `delay` or a `torque_limit`).
        """
        exp = objective.experiment
        cfg = exp.config
        delay, limit = int(getattr(cfg, "delay", 0)), getattr(cfg, "torque_limit", None)
        if delay or limit is not None:
            raise ValueError(
                f"response-fit's rows need the compensation of the current readings; got delay={delay!r}, "
                f"torque_limit={limit!r} (use delay=0 and no torque limit)"
            )
        if self.kinematics is None:
            self.kinematics = kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos)
        self.full_steps = int(cfg.steps)
        default = getattr(exp, "push", None)  # a wrapper of a plant may not say; then the push stays its own
        self._push_base = None if default is None else np.asarray(default, dtype=float)
        self._push_cap = float(getattr(exp, "max_push", np.inf))
        return super().optimize(objective, callback=callback)

    def horizon(self) -> int | None:
        """Steps of the next experiment (`search.response.arm_horizon.next_steps`; None before `optimize` or
        with `shorten` off: the plant's own)."""
        if self.full_steps is None or not self.shorten:
            return None
        if not self._readings:
            return next_steps(None, None, None, full=self.full_steps, probe=self.probe, timestep=1.0)
        assert self.kinematics is not None
        last = self._readings[-1]
        timestep = self.kinematics.timestep if last.timestep is None else last.timestep
        if last.fall_step is None and self._noisy:
            steps = self.full_steps  # noisy rows: every step counts, only falls shorten the next
        else:
            steps = next_steps(
                last.qpos,
                last.qvel,
                last.fall_step,
                full=self.full_steps,
                probe=self.probe,
                timestep=timestep,
                reach=self.reach,
                safety=self.safety,
            )
        if self._next is None:
            return steps
        width = self.high - self.low
        for r in self._readings[:-1]:
            if self._noisy and r.fall_step is None:
                continue  # under noise a standing record's rate growth is the noise's; a nearby fall still bounds
            stop = passed(r.qpos, r.qvel, r.fall_step, self.reach, self.safety)
            if stop is not None and np.max(np.abs(r.factors - self._next) / width) <= 2 * self.first_step:
                steps = min(steps, max(stop, 1))
        return steps

    def push(self) -> np.ndarray | None:
        """The next experiments' push: the plant's default until a record shows it held, then `PUSH_GROWTH` times."""
        return self._push_now

    # -- the loop ---------------------------------------------------------------

    def _propose(self) -> np.ndarray:
        k, width = self._moved, self.high - self.low
        seen_ids = np.flatnonzero(self.seen)
        x = self.high.copy()
        if k == 0:
            pass
        elif k <= len(seen_ids):
            x[seen_ids[k - 1]] -= self.first_step * width[seen_ids[k - 1]]
        else:
            est = self.estimates[-1] if self.estimates else None
            prev = self.history[-1].factors if self._base is None else self._base
            if est is None:
                x = self.high - self.first_step * width * self.rng.uniform(0.0, 1.0, self.dim)
            else:
                ok = est.identified
                guess = np.where(ok, est.factors, x)
                # at least halfway down to the estimate: an uncertainty that stays large (inf at the box's edge,
                # or bodies whose gravity loads are nearly alike) must not hold the design where the data says
                # little; never closer than `margin` above the estimate
                above = guess + self.margin + self.sigmas * np.where(ok, est.std, 0.0)
                target = np.where(ok, np.maximum(np.minimum(above, (prev + guess) / 2.0), guess + self.margin), x)
                # an estimate the refinement holds at the top of the box says nothing: probe down by `first_step`
                pinned = ok & (guess >= self.high - 1e-9 * width)
                target = np.where(pinned, prev - self.first_step * width, target)
                step = np.where(target < prev, self.max_step * (prev - target), 0.0)
                x = self._above_falls(
                    np.where(target < prev, prev - step * self.rng.uniform(0.9, 1.0, self.dim), target)
                )
                self._base = x.copy()
                # each identified body, by a coin, raised by spread * U(0.5, 1): designs that stay apart body by
                # body keep separating each plant body from its nominal (designs all at one point do not)
                lift = self.rng.uniform(0.5, 1.0, self.dim) * (self.rng.uniform(size=self.dim) < 0.5)
                x = np.where(ok & self._noisy, x + self.spread * lift, x)
        self._next = np.clip(x, self.low, self.high)
        return self._next[None, :]

    def _update(
        self, factors: np.ndarray, values: np.ndarray, fell: np.ndarray, records: list[Readings] | None
    ) -> None:
        told = self._recorded(factors, fell, records)  # checked: records, kinematics, qpos and qvel
        if self._builder is None:
            self._builder = RowBuilder(self.kinematics, form=self.form)
            self._pool = Pool(n_unknowns(self._builder.n), block=25)
        assert self._pool is not None
        for x, r, f in told:
            # sensor noise (the readings break the Euler identity): a floor on the rows' kernel, the spread in the
            # next design, and full-length experiments (`horizon`)
            self._noisy = sensor_noise(r.qpos, r.qvel, self.kinematics.timestep)
            self._builder.min_span = NOISY_SPAN if self._noisy else 0.0
            stuck = not f and held(r.qvel)
            self._readings.append(r)
            if stuck and not self._builder.friction:
                self._rebuild(friction=True)  # the readings show the joints held: friction is in the rows from now on
            elif self._builder.friction and SLIDE_SHARE * self._fastest() > 2.0 * self._slide:
                self._rebuild(friction=True)  # a larger push: the slide floor of the earlier, slower records rises
            elif len(r.qpos) >= 3:
                self._add(x, r)
            self._moved += 1
            if stuck and self._push_base is not None:
                last = self._push_base if self._push_now is None else self._push_now
                grown = last * PUSH_GROWTH
                top = float(np.max(np.abs(grown)))
                grown = grown * min(1.0, self._push_cap / top) if top > 0 else last
                # a record whose push is then grown is repeated at the larger push: it does not count as a design
                self._moved -= bool(np.any(np.abs(grown) > np.abs(last)))
                self._push_now = grown
            if f:
                self.margin *= 2.0
            self.estimates.append(self._fit_arm())

    def _add(self, factors: np.ndarray, r: Readings) -> None:
        """One record's filtered rows into the pool."""
        assert self._builder is not None and self._pool is not None
        rows = self._builder.record_rows(factors, r.qpos, r.qvel, filtered=True)
        self._pool.add(rows, lag=self._builder.lag(r.qpos))

    def _rebuild(self, *, friction: bool | None = None, form: str | None = None) -> None:
        """The rows built again from every record so far: with friction as unknowns (`RowBuilder(friction=True)`,
        the slide floor `SLIDE_SHARE` of the largest rate read so far) or in another form."""
        assert self._builder is not None and self.kinematics is not None
        friction = self._builder.friction if friction is None else friction
        self.form = self.form if form is None else form
        span = self._builder.min_span
        self._slide = SLIDE_SHARE * self._fastest() if friction else 0.0
        self._builder = RowBuilder(
            self.kinematics, min_span=span, friction=friction, slide=self._slide if friction else None, form=self.form
        )
        self._pool = Pool(n_unknowns(self._builder.n, friction=friction), block=25)
        for r in self._readings:
            if len(r.qpos) >= 3:
                self._add(np.asarray(r.factors, dtype=float), r)

    def _fastest(self) -> float:
        """The largest rate reading of any record so far."""
        return max((float(np.max(np.abs(r.qvel), initial=0.0)) for r in self._readings), default=0.0)

    def _fit_arm(self) -> ArmEstimate | None:
        if self._pool is None or self._moved < int(self.seen.sum()) + 1:
            return None
        # earlier estimates start the refinement too (its criterion has local minima under noise)
        starts = [e.factors for e in self.estimates[-3:] if e is not None]
        box = (self.low, self.high)
        with one_blas_thread():
            est = solve(self._pool, self.dim, box, self.seen, starts=starts)
            if self.rows == "auto" and self._decided is None and est.identified.any():
                # the first fit chooses the rows' form: the one whose structured fit leaves the smaller misfit
                euler = self._pool, self._builder
                self._rebuild(form="integral")
                assert self._pool is not None
                if misfit(self._pool, self.dim, box) < est.misfit:
                    est = solve(self._pool, self.dim, box, self.seen, starts=starts)
                else:
                    self._pool, self._builder = euler
                    self.form = "euler"
                self._decided = self.form
        return est if est.identified.any() else None

    def stop(self) -> bool:
        """The budget is spent, or every identified factor's std is below `gtol`."""
        if super().stop():
            return True
        est = self.estimates[-1] if self.estimates else None
        if est is None:
            return False
        return bool(np.all(est.std[est.identified] < self.gtol))

    # -- what it reports ----------------------------------------------------------

    @property
    def result(self) -> SearchResult:
        """The answer (the last estimate, unidentified bodies NaN; before one, the base rule) and its `uncertainty`."""
        out = super().result
        out.uncertainty = self.uncertainty
        return out

    def _answer(self) -> Evaluation | None:
        return self.best_at(len(self.history)) or super()._answer()

    def best_at(self, k: int) -> Evaluation | None:
        """The estimate after the first `k` experiments (None before there is one); unidentified bodies NaN.

        Its `value` is NaN: no experiment ran at it.
        """
        est = self._estimate(k)
        if est is None:
            return None
        return Evaluation(np.where(est.identified, np.clip(est.factors, self.low, self.high), np.nan), np.nan, False)

    @property
    def uncertainty(self) -> np.ndarray:
        """(n,) standard deviation of each factor of the current estimate (inf where unidentified, or before one)."""
        return self.uncertainty_at(len(self.history))

    def uncertainty_at(self, k: int) -> np.ndarray:
        """(n,) the standard deviation of each factor of the estimate after the first `k` experiments (inf where
        unidentified, or before there is one): the std that goes with `best_at(k)`."""
        est = self._estimate(k)
        return np.full(self.dim, np.inf) if est is None else est.std.copy()

    def _estimate(self, k: int) -> ArmEstimate | None:
        """The last estimate after the first `k` experiments."""
        return next((e for e in reversed(self.estimates[: max(k, 0)]) if e is not None), None)

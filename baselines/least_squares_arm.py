"""Classical least squares on a serial arm: its base parameters from its own tracked excitation (docs/method.md
section 7).

The anchor `response-fit` on arms is measured against, on the same plant. It
sees what a user of a real arm would have, and nothing of the plant's
inertials:

- what it knows (`ArmPrior`, built by `prior_of`): the kinematics
  (`search.response.arm_rows.kinematics_of`: frames, joint anchors and axes,
  gravity, timestep), the upright pose q*, the joints' ranges, and, for the
  factors' unit only, the nominal model whose factors are the action (the
  experiment's `nominal` model if it has one, else the model as it was given,
  `ArmExperiment.source`). Never the plant's masses, centres of mass, inertias,
  armature, damping or friction (`exp.model`'s inertial arrays are the plant:
  only its MuJoCo steps read them);
- what it reads: its own readings of the joint angles and rates, carrying the
  experiment's `angle_noise` (rad) and `rate_noise` (rad/s) as white Gaussian
  noise per step (the tracker sees them too), and readings of the torque that
  acted, carrying white Gaussian noise of std `torque_noise` (N m) per step and
  joint (noise on the records, as the chain's baseline has it: the torque acts
  as commanded; the experiment's control `delay` is not applied here).

1. Base parameters (`base_parameters`): Pinocchio's joint-torque regressor
   (kinematics only) of the ten inertial parameters per body, with one armature
   column per joint, stacked at random states and reduced by a QR factorisation
   with column pivoting to its identifiable combinations beta = K x (x the
   11 n parameters, K the base map): the standard base-parameter reduction
   (Gautier 1990; FIGAROH's and BIRDy's). Each joint adds a viscous (rate after
   the step) and a Coulomb (its sign) friction column.
2. Excitation (`excite`): a tracker (its model's torque at the readings and
   the desired acceleration, plus PID on the readings through the nominal's
   mass matrix, a triple pole at -`omega0`) follows a sum of three sines per joint about q*
   (amplitude `amplitude` rad in all, less where a joint range is nearer,
   periods 4-20 s, phases from the seeded generator), `steps` steps per pass.
   Its model is the baseline's running estimate (`Estimate`): the nominal (all
   factors 1, the nominal model's armature, no friction) in the first pass; in
   each next one (`passes`) the factors, armature and friction identified from
   all the passes before it (held to the box and to >= 0: a physical model,
   whose mass matrix stays positive).
3. Identification (`reduce_record`, `fit`): accelerations are differenced rate
   readings; each row is weighted by `slide_weights` (0 where the joint's rate
   is near zero before or after the step: static friction may hold it there,
   its force anywhere in [-F, F]); with noise on, both sides pass the same
   zero-phase low-pass (`baselines.records.lowpass`, 2 Hz); least squares in
   beta and the friction, each record reduced to its QR triangle as it comes.
4. Factors: the body factors f and the armature a with beta = K (Psi f, a)
   (Psi the nominal bodies' parameter columns), by least squares weighted by
   the information the data hold on beta (the friction marginalised: the
   Gauss-Markov mapping of the estimate's covariance). A body the base
   parameters cannot tell from the others and the armature, with the
   kinematics and nominal alone (`ArmPrior.seen`), is NaN.

Cost: `passes` experiments (the excitations, fewer when the budget is smaller),
plus 1 oscillation experiment at the estimate when the budget allows (its
value and fall are the row's), as `baselines.least_squares.ExcitationStrategy`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from baselines.records import ExcitationIdentifier, lowpass
from osc_env.core.checks import check_int, check_real
from search.base import Evaluation, SearchResult
from search.response.arm_rows import SLIDE_SHARE, ArmKinematics, RowBuilder, kinematics_of, true_parameters

#: Random states the base-parameter reduction stacks the regressor at (per unknown of x), from a fixed seed: the
#: reduction is a property of the kinematics, the same in every run.
BASE_SAMPLES_PER_UNKNOWN = 4
BASE_SEED = 0
#: A pivot of the regressor stack's QR below this share of the first is a combination of the ones before it.
BASE_RANK_TOL = 1e-9
#: A body whose torque columns over the random states leave less than this share of their norm outside the span of
#: the others' and the armature's is one the data cannot see (NaN).
SEEN_TOL = 1e-7
#: A joint's rows are left out within this many rate-noise stds of zero (besides SLIDE_SHARE of the top rate).
SLIDE_NOISE = 4.0
#: An angle reading this far (rad) from the desired motion, beyond what a joint held by static friction lags
#: (twice the amplitude): the tracker has lost it and the excitation stops there (its rows so far are still exact;
#: an unstable loop would only carry the arm out of its workspace).
LOST_TRACK = 1.5


@dataclass(frozen=True)
class BaseParameters:
    """The identifiable combinations of the 11 n parameters x = [pi (10 n), armature (n)] of an arm.

    Attributes:
        index: (p,) the columns of x's regressor kept (its base columns).
        K: (p, 11 n) the base map: beta = K x, and Y_x(q, v, a) x = Y_x(q, v, a)[:, index] beta at every state.
    """

    index: np.ndarray
    K: np.ndarray


def augmented_regressor(builder: RowBuilder, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The regressor of x = [pi, armature] at one state, (n, 11 n): Pinocchio's and diag(a)."""
    return np.hstack([builder.regressor(q, v, a), np.diag(a)])


def base_parameters(builder: RowBuilder, pose: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> BaseParameters:
    """The base parameters of the arm `builder` models (kinematics only), by QR with column pivoting.

    The regressor of x is stacked at `BASE_SAMPLES_PER_UNKNOWN` x 11 n random
    states (angles uniform in [lo, hi], rates and accelerations standard
    normal, from `default_rng(BASE_SEED)`), Y P = Q R; the first p pivots
    above `BASE_RANK_TOL` of the first are the base columns, and
    beta = x_base + R11^-1 R12 x_rest.

    Args:
        builder: the arm's `RowBuilder`.
        pose: (n,) q* (the first state).
        lo, hi: (n,) the angle range of the random states.
    """
    from scipy.linalg import qr, solve_triangular

    n = builder.n
    rng = np.random.default_rng(BASE_SEED)
    count = BASE_SAMPLES_PER_UNKNOWN * 11 * n
    qs = np.vstack([pose[None], rng.uniform(lo, hi, (count - 1, n))])
    vs, acc = rng.standard_normal((2, count, n))
    stack = np.vstack([augmented_regressor(builder, q, v, a) for q, v, a in zip(qs, vs, acc, strict=True)])
    _, r, perm = qr(stack, mode="economic", pivoting=True)
    diag = np.abs(np.diag(r))
    p = int(np.sum(diag > BASE_RANK_TOL * diag[0]))
    r11, r12 = r[:p, :p], r[:p, p:]
    K = np.zeros((p, 11 * n))
    K[:, perm[:p]] = np.eye(p)
    K[:, perm[p:]] = solve_triangular(r11, r12)
    return BaseParameters(np.sort(perm[:p]), K[np.argsort(perm[:p])])


@dataclass(frozen=True)
class ArmPrior:
    """What the arm baseline knows before its first reading (`prior_of`): nothing of the plant's inertials.

    Attributes:
        kinematics: the `ArmKinematics` (frames, anchors, axes, gravity, timestep, q*).
        nominal: (10 n,) the nominal model's body parameters (the factors' unit: factor f_b is body b's
            parameters over these).
        lo, hi: (n,) the joints' ranges (+-pi where a joint is unlimited).
        limited: (n,) bool, the joints whose range the plant enforces.
        base: the `BaseParameters`.
        seen: (n,) bool, the bodies whose factor the base parameters tell apart from the others' and the armature.
        armature: (n,) the nominal model's joint armature (kg m^2): the first pass's tracker's.
    """

    kinematics: ArmKinematics
    nominal: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    limited: np.ndarray
    base: BaseParameters
    seen: np.ndarray
    armature: np.ndarray

    @property
    def n(self) -> int:
        return self.kinematics.n

    def design(self) -> np.ndarray:
        """D, (p, 2 n): beta = D [f, a] for body factors f (the nominal times f) and armature a."""
        n, K = self.n, self.base.K
        psi = np.zeros((10 * n, n))
        for b in range(n):
            psi[10 * b : 10 * b + 10, b] = self.nominal[10 * b : 10 * b + 10]
        return np.hstack([K[:, : 10 * n] @ psi, K[:, 10 * n :]])


def prior_of(exp: Any) -> ArmPrior:
    """The `ArmPrior` of an arm experiment: its kinematics (`kinematics_of`, frames only), pose, joint ranges and
    nominal (its `nominal` model if it has one, else `source`, the model as given), never `exp.model`'s inertials."""
    m = exp.model
    ids = np.asarray(exp.arm.body_ids, dtype=int)
    n = len(ids)
    pose = np.asarray(exp.arm.pose.qpos, dtype=float)
    kin = kinematics_of(m, ids, pose)
    nominal_model = getattr(exp, "nominal", None)
    if nominal_model is None:
        nominal_model = exp.source
    # The nominal's inertials are the factors' unit, which every searcher is given with the action.
    nominal = true_parameters(nominal_model, ids)
    limits_on = not m.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
    limited = np.asarray(m.jnt_limited[:n], dtype=bool) & limits_on
    lo = np.where(limited, m.jnt_range[:n, 0], -math.pi)
    hi = np.where(limited, m.jnt_range[:n, 1], math.pi)
    builder = RowBuilder(kin)
    base = base_parameters(builder, pose, lo, hi)
    seen = _seen(builder, nominal, pose, lo, hi)
    armature = np.array(nominal_model.dof_armature[:n], dtype=float)
    return ArmPrior(kin, nominal, lo, hi, limited, base, seen, armature)


def _seen(builder: RowBuilder, nominal: np.ndarray, pose: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(n,) bool: each body's torque columns over random states keep more than `SEEN_TOL` of their norm outside
    the span of the other bodies' and the armature's."""
    n = builder.n
    rng = np.random.default_rng(BASE_SEED + 1)
    count = BASE_SAMPLES_PER_UNKNOWN * 11 * n
    qs = np.vstack([pose[None], rng.uniform(lo, hi, (count - 1, n))])
    vs, acc = rng.standard_normal((2, count, n))
    cols = []
    for q, v, a in zip(qs, vs, acc, strict=True):
        y = builder.regressor(q, v, a)
        cols.append(np.hstack([(y * nominal).reshape(n, n, 10).sum(axis=2), np.diag(a)]))
    t = np.vstack(cols)  # (count n, 2 n): the bodies' torques at the nominal, then the armature's
    seen = np.zeros(n, dtype=bool)
    for b in range(n):
        own = t[:, b]
        others = np.delete(t, b, axis=1)
        coef = np.linalg.lstsq(others, own, rcond=None)[0]
        seen[b] = np.linalg.norm(own - others @ coef) > SEEN_TOL * np.linalg.norm(own)
    return seen


@dataclass(frozen=True)
class Estimate:
    """The baseline's running model of the plant: parameters x = [pi, armature] (11 n,) and joint friction.

    Attributes:
        x: (11 n,) the bodies' parameters and the joints' armature.
        viscous, coulomb: (n,) N m s / rad and N m.
    """

    x: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray

    @classmethod
    def of(
        cls,
        prior: ArmPrior,
        factors: np.ndarray,
        armature: np.ndarray | None = None,
        viscous: np.ndarray | None = None,
        coulomb: np.ndarray | None = None,
    ) -> Estimate:
        """A physical model: the nominal bodies times `factors` (n,) (NaN: 1), armature and friction (n,) each, at
        least 0 (None: 0). With positive factors its mass matrix is positive definite, so the tracker stays stable
        whatever noise did to the estimate."""
        n = prior.n
        f = np.where(np.isfinite(factors), factors, 1.0)

        def floor(x: np.ndarray | None) -> np.ndarray:
            return np.zeros(n) if x is None else np.maximum(np.where(np.isfinite(x), x, 0.0), 0.0)

        x = np.concatenate([prior.nominal * np.repeat(f, 10), floor(armature)])
        return cls(x, floor(viscous), floor(coulomb))

    def torque(
        self, builder: RowBuilder, q: np.ndarray, v: np.ndarray, a: np.ndarray, v_friction: np.ndarray
    ) -> np.ndarray:
        """The torque (n,) this model needs at (q, v, a), its friction at the rate `v_friction`."""
        friction = self.viscous * v_friction + self.coulomb * np.sign(v_friction)
        return augmented_regressor(builder, q, v, a) @ self.x + friction

    def inertia_times(self, builder: RowBuilder, q: np.ndarray, a: np.ndarray) -> np.ndarray:
        """M(q) a of this model (armature included), (n,)."""
        zero = np.zeros_like(a)
        return (augmented_regressor(builder, q, zero, a) - augmented_regressor(builder, q, zero, zero)) @ self.x


@dataclass(frozen=True)
class Record:
    """One excitation as the baseline read it: angle and rate readings (T + 1, n), torque readings (T, n); `lost`:
    the tracker lost the desired motion (it stopped there, `LOST_TRACK`)."""

    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    lost: bool = False


def excite(
    exp: Any,
    prior: ArmPrior,
    model: Estimate,
    rng: np.random.Generator,
    *,
    steps: int,
    amplitude: float,
    omega0: float,
    levels: dict[str, float],
) -> Record:
    """Run one tracked excitation on the experiment's plant, the tracker computing its torques from the readings
    with `model`.

    The plant is the only part that reads `exp.model` (as MuJoCo steps, `substeps` of them per reading and
    control update, the torque held). The command, clipped to the config's `torque_limit`, acts on the plant; the
    record holds the readings the tracker saw and the torque readings: the command plus white Gaussian noise of
    std `levels["torque_noise"]`.

    Returns:
        The `Record`, ended early (`lost`) before the first reading `LOST_TRACK` or more from the desired motion.
    """
    cfg = exp.config
    stepped = getattr(exp, "stepped", exp.model)
    substeps = int(getattr(cfg, "substeps", 1))
    n, h = prior.n, prior.kinematics.timestep
    builder = RowBuilder(prior.kinematics)
    q_star = prior.kinematics.pose
    # Each joint's amplitude: `amplitude`, or 80% of the way to its nearer range end where the plant has one.
    room = np.where(prior.limited, 0.8 * np.minimum(q_star - prior.lo, prior.hi - q_star), np.inf)
    amp = np.minimum(amplitude, room) / 3.0
    periods = rng.uniform(4.0, 20.0, (3, n))
    phases = rng.uniform(0, 2 * math.pi, (3, n))
    w = 2 * math.pi / periods

    def desired(t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        arg = w * t + phases
        return (
            q_star + amp * np.sum(np.sin(arg) - np.sin(phases), axis=0),
            amp * np.sum(w * np.cos(arg), axis=0),
            -amp * np.sum(w * w * np.sin(arg), axis=0),
        )

    d = mujoco.MjData(stepped)
    d.qpos[:], d.qvel[:] = desired(0.0)[0], desired(0.0)[1]
    mujoco.mj_forward(stepped, d)
    sq, sv, st = levels["angle_noise"], levels["rate_noise"], levels["torque_noise"]
    limit = getattr(cfg, "torque_limit", None)
    q, v, tau = np.zeros((steps + 1, n)), np.zeros((steps + 1, n)), np.zeros((steps, n))
    # The model's torque along the readings with the desired acceleration, plus PID in acceleration (a triple pole
    # at -omega0) through the nominal's mass matrix: the integral breaks a joint out of the static friction the
    # model does not (yet) compensate, and the feedback's gains never follow an estimate noise or friction threw
    # off (an inflated inertia on a light joint makes the sampled loop unstable); its friction along the desired
    # rate (an estimate's excess damping on the readings would be negative damping there).
    kp, kd, ki = 3 * omega0**2, 3 * omega0, omega0**3
    feedback = Estimate.of(prior, np.ones(n), prior.armature)
    integral = np.zeros(n)
    for k in range(steps + 1):
        q[k] = d.qpos + sq * rng.standard_normal(n)
        v[k] = d.qvel + sv * rng.standard_normal(n)
        if k == steps:
            break
        qd, vd, ad = desired(k * h)
        error = qd - q[k]
        if not np.max(np.abs(error)) <= LOST_TRACK:  # NaN included
            return Record(q[:k], v[:k], tau[: max(k - 1, 0)], lost=True)  # up to the last reading on track
        integral += h * error
        push = kd * (vd - v[k]) + kp * error + ki * integral
        command = model.torque(builder, q[k], v[k], ad, vd) + feedback.inertia_times(builder, q[k], push)
        if limit is not None:
            command = np.clip(command, -limit, limit)
        d.qfrc_applied[:] = command
        tau[k] = command + st * rng.standard_normal(n)  # the torque reading
        for _ in range(substeps):
            mujoco.mj_step(stepped, d)
    return Record(q, v, tau)


def slide_threshold(record: Record, rate_noise: float) -> float:
    """The rate (rad/s) within which of zero a joint's rows are left out: `SLIDE_SHARE` of the record's top rate
    reading, or `SLIDE_NOISE` rate-noise stds, the larger."""
    return max(SLIDE_SHARE * float(np.max(np.abs(record.v))), SLIDE_NOISE * rate_noise)


def slide_weights(record: Record, *, cutoff: float, timestep: float, rate_noise: float) -> np.ndarray:
    """Each row's weight, (T, n) in [0, 1]: 0 where the joint's rate is within `slide_threshold` of zero before or
    after the step (static friction may hold it there, its force anywhere in [-F, F]), else 1; with a filter
    (`cutoff` > 0) tapered over one cutoff period.

    A weight multiplies both sides of a row, so every weighted row is still exact. Without noise the rate
    readings decide; with it their low-pass by the same zero-phase filter does (a raw reading would choose rows
    by their own noise), and the weights fall to 0 along a Hann taper inside the sliding spans rather than at a
    step: the differenced rate noise telescopes to almost nothing under the low-pass, except where a weight jumps,
    where it would leave one reading's noise over h.
    """
    from scipy.ndimage import convolve1d, minimum_filter1d

    threshold = slide_threshold(record, rate_noise)
    rates = lowpass(record.v, cutoff, timestep) if cutoff > 0 else record.v
    keep = ((np.abs(rates[:-1]) > threshold) & (np.abs(rates[1:]) > threshold)).astype(float)
    if cutoff <= 0:
        return keep
    half = max(1, int(round(0.5 / (cutoff * timestep))))
    inner = minimum_filter1d(keep, size=2 * half + 1, axis=0, mode="constant", cval=0.0)
    window = np.hanning(2 * half + 3)[1:-1]
    return np.asarray(convolve1d(inner, window / window.sum(), axis=0, mode="constant", cval=0.0))


def reduce_record(record: Record, prior: ArmPrior, *, cutoff: float, rate_noise: float) -> np.ndarray:
    """One record's rows [A y] in the base parameters and the joints' friction, reduced to their QR triangle,
    (p + 2 n + 1, p + 2 n + 1) at most: the same least squares as the rows themselves.

    Row (k, i) is joint i's torque at step k: the base regressor at the readings with the differenced rate as the
    acceleration, the rate after the step (viscous) and its sign (Coulomb), weighted by `slide_weights`.

    Args:
        record: one excitation.
        prior: the `ArmPrior`.
        cutoff: the low-pass cutoff (Hz) applied to both sides (0: none); two cutoff periods of edge are dropped.
        rate_noise: the rate readings' noise std (rad/s), for `slide_threshold`.
    """
    n, h = prior.n, prior.kinematics.timestep
    builder = RowBuilder(prior.kinematics)
    index = prior.base.index
    p = len(index)
    a = (record.v[1:] - record.v[:-1]) / h
    after = record.v[1:]
    rows = np.zeros((len(a), n, p + 2 * n + 1))
    for k in range(len(a)):
        rows[k, :, :p] = augmented_regressor(builder, record.q[k], record.v[k], a[k])[:, index]
    eye = np.eye(n)
    rows[:, :, p : p + n] = after[:, :, None] * eye
    rows[:, :, p + n : p + 2 * n] = np.sign(after)[:, :, None] * eye
    rows[:, :, -1] = record.tau
    rows *= slide_weights(record, cutoff=cutoff, timestep=h, rate_noise=rate_noise)[:, :, None]
    if cutoff > 0:
        edge = int(2 / (cutoff * h))
        if len(rows) <= 2 * edge + 1:
            raise ValueError(
                f"an excitation of {len(rows)} steps is too short for the {cutoff:g} Hz filter's edges "
                f"({edge} steps each); give more steps"
            )
        rows = lowpass(rows, cutoff, h)[edge:-edge]
    flat = rows.reshape(-1, rows.shape[2])
    return np.asarray(np.linalg.qr(flat[np.any(flat != 0, axis=1)], mode="r"))


@dataclass(frozen=True)
class Fit:
    """One least-squares identification of the base parameters and friction.

    Attributes:
        beta: (p,) the base parameters.
        viscous, coulomb: (n,) joint friction.
        info: (p, p) the information the rows hold on beta, the friction marginalised (up to the noise's scale).
    """

    beta: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray
    info: np.ndarray


def fit(reduced: list[np.ndarray], prior: ArmPrior) -> Fit:
    """Least squares in the base parameters and the joints' friction over records reduced by `reduce_record`."""
    n, p = prior.n, len(prior.base.index)
    r = np.asarray(np.linalg.qr(np.vstack(reduced), mode="r"))
    A, y = r[:, :-1], r[:, -1]
    scale = np.linalg.norm(A, axis=0)
    scale[scale == 0] = 1.0
    z = np.linalg.lstsq(A / scale, y, rcond=None)[0] / scale
    info = A.T @ A
    b, f = slice(0, p), slice(p, p + 2 * n)
    marginal = info[b, b] - info[b, f] @ np.linalg.pinv(info[f, f]) @ info[f, b]
    return Fit(z[:p], z[p : p + n], z[p + n :], marginal)


def factors_of(result: Fit, prior: ArmPrior) -> tuple[np.ndarray, np.ndarray]:
    """The body factors (n,) (NaN where `prior.seen` is False) and armature (n,) whose base parameters are
    nearest `result.beta` in the metric of `result.info` (least squares over the bodies' nominal contributions)."""
    n = prior.n
    D = prior.design()
    keep = np.concatenate([prior.seen, np.ones(n, dtype=bool)])
    lam, u = np.linalg.eigh(0.5 * (result.info + result.info.T))
    root = u * np.sqrt(np.maximum(lam, 0.0))  # info = root root^T
    sol = np.linalg.lstsq(root.T @ D[:, keep], root.T @ result.beta, rcond=None)[0]
    z = np.full(2 * n, np.nan)
    z[keep] = sol
    return z[:n], z[n:]


class ArmLeastSquares(ExcitationIdentifier):
    """`least-squares` on a serial arm (an arm's space is handed here by `LeastSquaresStrategy`).

    Options (keyword): those of `baselines.records.ExcitationIdentifier`
    (angle_noise, rate_noise, torque_noise, steps per pass, verify), passes
    (2: excitations, each tracked with the estimate of the ones before it; at
    most the budget), amplitude (0.6 rad), omega0 (8 rad/s, the tracker's
    bandwidth), filter_hz (None: 2 Hz with noise on, else none); the chain's
    consistent, derivatives and solver are accepted and have no meaning here.
    A ValueError names a bad passes, amplitude or omega0.
    """

    name = "least-squares"  # the registry's name: the arm variant `LeastSquaresStrategy` hands an arm to

    def __init__(
        self,
        *,
        passes: int = 2,
        amplitude: float = 0.6,
        omega0: float = 8.0,
        filter_hz: float | None = None,
        consistent: bool = True,
        derivatives: str = "auto",
        solver: str | None = None,
        **kwargs: Any,
    ) -> None:
        super().__init__(**kwargs)
        del consistent, derivatives, solver  # the chain's solve options
        self.passes = check_int("passes", passes, low=1)
        self.amplitude = check_real("amplitude", amplitude, low=0.0, low_open=True, unit=" rad")
        self.omega0 = check_real("omega0", omega0, low=0.0, low_open=True, unit=" rad/s")
        self.filter_hz = filter_hz
        self.factors: np.ndarray | None = None
        self.armature: np.ndarray | None = None
        self.prior: ArmPrior | None = None
        self.fits: list[Fit] = []
        self.lost: list[bool] = []  # per excitation: whether the tracker lost the desired motion

    def identify(self, objective: Any) -> SearchResult:
        """Excite (`passes` times, budget allowing), fit, map to factors, and (budget allowing) check once."""
        if objective.space != self.space:
            raise ValueError(f"strategy built for factors {self.space.names}, objective has {objective.space.names}")
        exp = objective.experiment
        levels = self.noise_levels(objective)
        self.prior = prior = prior_of(exp)
        cutoff = self.filter_hz if self.filter_hz is not None else (2.0 if any(levels.values()) else 0.0)
        model = Estimate.of(prior, np.ones(prior.n), prior.armature)
        reduced: list[np.ndarray] = []
        # One experiment of the budget is kept for the check (`verify`), the excitations get the rest (at least 1).
        passes = max(1, min(self.passes, self.remaining - int(self.verify)))
        edge = int(2 / (cutoff * prior.kinematics.timestep)) if cutoff > 0 else 0
        for k in range(passes):
            record = excite(
                exp, prior, model, self.rng, steps=self.steps, amplitude=self.amplitude, omega0=self.omega0,
                levels=levels,
            )  # fmt: skip
            objective.experiments += 1  # each excitation is one experiment on the plant
            self.lost.append(record.lost)
            if not record.lost or len(record.tau) > 2 * edge + 1:  # a lost record keeps its exact rows
                reduced.append(reduce_record(record, prior, cutoff=cutoff, rate_noise=levels["rate_noise"]))
            if not reduced:
                raise RuntimeError(
                    f"the first excitation lost the desired motion after {len(record.tau)} steps (a reading "
                    f"{LOST_TRACK} rad off): no rows to identify from; try a smaller amplitude or omega0"
                )
            result = fit(reduced, prior)
            self.fits.append(result)
            f, self.armature = factors_of(result, prior)
            self.factors = f
            # The next pass tracks with this estimate, its factors held to the box (a physical model).
            model = Estimate.of(prior, np.clip(f, self.low, self.high), self.armature, result.viscous, result.coulomb)
            if record.lost:  # no further pass: the model it tracked with was one to lose it
                break
            if k < passes - 1:
                self.history.append(Evaluation(f.copy(), math.inf, False))
        assert self.factors is not None
        f = self.factors
        return self.tell_estimate(objective, f, np.clip(np.where(np.isfinite(f), f, 1.0), self.low, self.high))

    def estimated_factors(self) -> np.ndarray | None:
        return self.factors

"""What the response fit keeps of its experiments, and how it solves and checks the pooled equations.

`Moments` holds P x P sums of the filtered equations (`search.response.estimator.experiment_rows`,
the joint-friction columns always included): its memory depends on neither the steps nor the
number of experiments. `solve_moments` gives the instrumental-variables estimate (J_1 = 1), its
sandwich covariance with batch means (widened to the delete-one-batch jackknife where that is
larger), and three checks of the model against the data:

- omitted joint friction (a model without friction only): the same equations with the 2n
  friction columns added; a Wald test on their coefficients. Unmodelled damping or Coulomb
  friction are forces the model lacks; they bias every factor by an amount the residual
  scatter cannot show (the decaying oscillation is fitted as a shifted undamped one). When
  the test rejects, the shift of each factor to the friction fit joins its standard
  deviation (in quadrature) and the fit is flagged.
- the two halves of the recordings (the first and the second half of every experiment's
  equations) must give the same factors within their standard deviations: a model
  mismatch that changes along the run (sticking friction, noise larger than the motion)
  moves them apart. The fit is flagged when they differ by more than `HALVES_Z` std.
- whiteness: under the model the per-step residual X_k theta is the actuator noise plus reading
  noise at steps k and k + 1, so it is uncorrelated beyond lag 1. A force the model lacks and
  that persists (a joint that sticks: MuJoCo's soft friction constraint holds it with whatever
  force it takes, not F sign(v)) correlates it over many steps. The statistic is
  T = sum_k r_k (r_{k+2} + ... + r_{k+WHITE_LAGS}), whose batch-means z above `WHITE_Z` flags
  the fit (one-sided: a persistent force correlates the residual positively).

The jackknife: the sandwich's batch means take each batch's score at the pooled estimate; when
few batches carry the fit (a factor told apart by one short experiment, as when noise far
larger than the motion makes every experiment fall within a few hundred steps), those scores
are small exactly because the fit leans on them, and the sandwich understates the spread (by
60x at 0.1 rad angle noise on 1-DOF). The delete-one-batch jackknife refits without each batch
(from the same stored sums) and does not share that blind spot; each factor's standard deviation
is the larger of the two.

None of the checks runs when the data fit the model to round-off (no noise, no mismatch): the
filtered residual below `ROUND_OFF` of its terms. The solve's own round-off bounds what any
fit can claim: the componentwise (Bauer-Skeel) bound of the solve under relative perturbations
of eps, carried to each factor (`Solution.round_off`); it joins the standard deviation. Without it a noiseless fit
of a million steps claimed 1e-15 with errors of 7e-14 (round-off residuals are not noise).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2

from search.response.regressor import n_unknowns, unknown_slices

#: Doubles one pool of batches may hold (about 16 MiB); beyond it neighbouring batches merge.
BATCH_DOUBLES = 2**21
#: Significance of the omitted-friction Wald test.
WALD_LEVEL = 1e-3
#: The halves differing by more than this many standard deviations flag the fit.
HALVES_Z = 4.0
#: Lags (steps) of the whiteness statistic, from 2 up to this.
WHITE_LAGS = 128
#: The whiteness statistic's z above this flags the fit.
WHITE_Z = 4.0
#: Filtered residual below this share of its terms: the data fit the model as well as the sums
#: X^T X can tell (their round-off hides a residual below about sqrt(eps) of the terms).
ROUND_OFF = 1e-6


class Batches:
    """Z^T X over consecutive time blocks, in time order, at most `limit` of them.

    When full, neighbours merge pairwise: longer batches, and the batch-means
    estimate stays unbiased (independent scores add their variances).
    """

    def __init__(self, p: int) -> None:
        self.items: list[np.ndarray] = []
        self.limit = max(64, BATCH_DOUBLES // (p * p))

    def add(self, block: np.ndarray) -> None:
        self.items.append(block)
        if len(self.items) >= self.limit:
            odd = self.items[-1:] if len(self.items) % 2 else []
            self.items = [self.items[i] + self.items[i + 1] for i in range(0, len(self.items) - 1, 2)] + odd


class Moments:
    """The pooled sums of the filtered equations of every experiment so far (bounded memory).

    Attributes:
        p: columns (5n - 2 unknowns and 2n friction columns).
        cross: (P, P) Z^T X over every equation.
        gram: (P, P) X^T X (the filtered residual's power at unknowns u is u^T gram u).
        batches: the time blocks of every equation, for the batch-means covariance.
        halves: (2, P, P) Z^T X over the first and the second half of each
            experiment's equations, and `half_batches` their time blocks.
        lagged: time blocks of sum_k X_k^T (X_{k+2} + ... + X_{k+WHITE_LAGS}) over
            the per-step (unfiltered) rows, for the whiteness check.
        rows: equations pooled; experiments: experiments pooled.
        predetermined: the instruments are predetermined (`search.response.estimator.instrument_kernel`:
            the instrument of an equation uses only readings at least two steps before it, paired with the
            unfiltered equation), not the equation's own filtered instruments. Fixed when the pool is made.
    """

    def __init__(self, p: int, *, predetermined: bool = False) -> None:
        self.p = p
        self.predetermined = bool(predetermined)
        self.cross = np.zeros((p, p))
        self.gram = np.zeros((p, p))
        self.batches = Batches(p)
        self.halves = np.zeros((2, p, p))
        self.half_batches = (Batches(p), Batches(p))
        self.lagged = Batches(p)
        self.rows = 0
        self.experiments = 0

    def add_block(self, part: str, block: np.ndarray) -> None:
        """One time block's Z^T X, in time order: `part` "all" (the covariance's blocks), "first" or "second" half."""
        if part == "all":
            self.batches.add(block)
        else:
            h = ("first", "second").index(part)
            self.halves[h] += block
            self.half_batches[h].add(block)

    def add_lagged(self, block: np.ndarray) -> None:
        """One time block's lagged sums of the per-step rows (`lagged`)."""
        self.lagged.add(block)

    def add_totals(self, cross: np.ndarray, gram: np.ndarray, rows: int) -> None:
        """Close one experiment: its Z^T X (the sum of its "all" blocks in time order), X^T X and equations."""
        self.cross += cross
        self.gram += gram
        self.rows += rows
        self.experiments += 1

    @property
    def nbytes(self) -> int:
        """Bytes held: independent of the steps, bounded in the number of experiments."""
        held = len(self.batches.items) + len(self.lagged.items) + sum(len(b.items) for b in self.half_batches)
        return 8 * self.p * self.p * (4 + held)


@dataclass(frozen=True)
class Solution:
    """One pooled solve: factors, their standard deviations, the unknowns and the checks' flags.

    `std` is the whole uncertainty (noise, a detected model shift and `round_off`); `spread`
    leaves the round-off floor and the jackknife's widening out (what the experiment design
    steps by: the sandwich and the model shift).
    """

    factors: np.ndarray
    std: np.ndarray
    spread: np.ndarray
    round_off: np.ndarray
    unknowns: np.ndarray
    flags: dict[str, str] = field(default_factory=dict)


def _round_off(cross: np.ndarray, cols: int, theta: np.ndarray) -> np.ndarray:
    """The covariance of the solve's round-off: the Bauer-Skeel bound eps |A^-1| (|A| |theta| + |b|), squared.

    (The forward error of the solve under relative perturbations of eps in the sums, on the diagonal.)
    """
    c = cross[:cols, :cols]
    bound = np.finfo(float).eps * (np.abs(np.linalg.inv(c[1:, 1:])) @ (np.abs(c[1:, :]) @ np.abs(theta)))
    cov = np.zeros((cols, cols))
    cov[1:, 1:] = np.diag(bound**2)
    return cov


def _iv(cross: np.ndarray, batches: list[np.ndarray], cols: int) -> tuple[np.ndarray, np.ndarray] | None:
    """theta (J_1 = 1) and its sandwich covariance from the first `cols` columns; None when singular."""
    c = cross[:cols, :cols]
    a_mat, b_vec = c[1:, 1:], -c[1:, 0]
    scale = np.sqrt(np.abs(np.diag(a_mat)))
    scale[scale == 0] = 1.0
    a_s = a_mat / scale[:, None] / scale[None, :]
    cond = np.linalg.cond(a_s)
    if not np.isfinite(cond) or cond > 1e14:
        return None
    a_inv = np.linalg.inv(a_s) / scale[:, None] / scale[None, :]
    theta = np.concatenate([[1.0], a_inv @ b_vec])
    scores = np.stack([b[1:cols, :cols] for b in batches]) @ theta  # (B, cols - 1)
    meat = scores.T @ scores
    cov = np.zeros((cols, cols))
    cov[1:, 1:] = a_inv @ meat @ a_inv.T
    return theta, cov


def solve_moments(m: Moments, n: int, *, friction: bool = False) -> Solution | None:
    """The pooled estimate of the model (with friction columns when `friction`), checked; None when singular."""
    p = n_unknowns(n)
    cols = m.p if friction else p
    if not m.batches.items or (solved := _iv(m.cross, m.batches.items, cols)) is None:
        return None
    theta, cov = solved
    f, sd = ratios(theta, cov, n)
    _, round_off = ratios(theta, _round_off(m.cross, cols, theta), n)
    flags: dict[str, str] = {}
    g = m.gram[:cols, :cols]
    terms = float(np.sum(theta**2 * np.diag(g)))
    wider = np.zeros_like(sd)  # what the jackknife adds to the sandwich (in quadrature): `std` only
    if terms > 0 and float(theta @ g @ theta) > ROUND_OFF**2 * terms:
        wider = np.sqrt(np.maximum(_jackknife(m.cross, m.batches.items, cols, n) ** 2 - sd**2, 0.0))
        if not friction:
            sd = _omitted_friction(m, n, f, sd, flags)
        _halves(m, n, cols, f, sd, flags)
        _whiteness(m, cols, theta, flags)
    return Solution(f, np.sqrt(sd**2 + wider**2 + round_off**2), sd, round_off, theta, flags)


def _jackknife(cross: np.ndarray, batches: list[np.ndarray], cols: int, n: int) -> np.ndarray:
    """The delete-one-batch jackknife standard deviation of each factor (inf where a batch cannot be left out)."""
    if len(batches) < 2:
        return np.zeros(2 * n - 1)
    c = cross[:cols, :cols] - np.stack([b[:cols, :cols] for b in batches])  # (B, cols, cols): without each batch
    a_mat, b_vec = c[:, 1:, 1:], -c[:, 1:, 0]
    scale = np.sqrt(np.abs(np.diagonal(cross[1:cols, 1:cols])))
    scale[scale == 0] = 1.0
    a_s = a_mat / scale[None, :, None] / scale[None, None, :]
    with np.errstate(all="ignore"):
        if not np.all(np.linalg.cond(a_s) < 1e14):  # a batch the fit cannot do without: no spread to measure
            return np.full(2 * n - 1, np.inf)
        sol = np.linalg.solve(a_s, (b_vec / scale)[..., None])[..., 0] / scale
    thetas = np.hstack([np.ones((len(sol), 1)), sol])
    num, den = np.array(_pairs(n)).T
    k = len(thetas)
    with np.errstate(all="ignore"):
        fs = thetas[:, num] / thetas[:, den]
        var = (k - 1) / k * np.sum((fs - fs.mean(axis=0)) ** 2, axis=0)
    return np.where(np.isfinite(var), np.sqrt(var), np.inf)


def _whiteness(m: Moments, cols: int, theta: np.ndarray, flags: dict[str, str]) -> None:
    """Flag the fit when the per-step residual is correlated beyond lag 1 by more than `WHITE_Z` std."""
    items = m.lagged.items
    if len(items) < 2:
        return
    t = np.array([theta @ b[:cols, :cols] @ theta for b in items])
    spread = float(np.sqrt(np.sum(t**2)))
    if not spread > 0:
        return
    z = float(t.sum()) / spread
    if z > WHITE_Z:
        text = (
            f"the residuals are not white: their correlation at lags 2-{WHITE_LAGS} steps is {z:.3g} std above "
            "zero (a persistent force the model lacks, such as a joint that sticks)"
        )
        flags["biased"] = f"{flags['biased']}; {text}" if "biased" in flags else text


def _omitted_friction(m: Moments, n: int, f: np.ndarray, sd: np.ndarray, flags: dict[str, str]) -> np.ndarray:
    """The Wald test of the friction columns; when it rejects, the shift to the friction fit joins `sd`."""
    solved = _iv(m.cross, m.batches.items, m.p)
    if solved is None:
        return sd
    theta, cov = solved
    p = n_unknowns(n)
    c, v = theta[p:], cov[p:, p:]
    wald = float(c @ np.linalg.pinv(v) @ c) if np.all(np.isfinite(v)) else 0.0
    if not wald > chi2.isf(WALD_LEVEL, len(c)):
        return sd
    fa, _ = ratios(theta, cov, n)
    shift = np.where(np.isfinite(fa), np.abs(f - fa), np.inf)
    if not np.any(shift > sd):  # significant, but small beside the noise: it only widens the std
        return np.sqrt(sd**2 + shift**2)
    worst = int(np.argmax(np.where(shift > sd, shift / sd, 0.0)))
    flags["biased"] = (
        f"unmodelled joint friction or damping: the friction columns' Wald statistic is {wald:.3g} on "
        f"{len(c)} (p < {WALD_LEVEL:g}); the fit with them moves factor {worst} by {shift[worst]:.3g} "
        "(each factor's shift is in its uncertainty)"
    )
    return np.sqrt(sd**2 + shift**2)


def _halves(m: Moments, n: int, cols: int, f: np.ndarray, sd: np.ndarray, flags: dict[str, str]) -> None:
    """Flag the fit when the first and second halves of the recordings disagree by more than `HALVES_Z` std."""
    parts = []
    for h in (0, 1):
        batches = m.half_batches[h].items
        solved = _iv(m.halves[h], batches, cols) if len(batches) >= 2 else None
        if solved is None:
            return
        parts.append(ratios(*solved, n))
    (f0, s0), (f1, s1) = parts
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.abs(f0 - f1) / np.sqrt(s0**2 + s1**2)
    z = np.where(np.isfinite(z), z, 0.0)
    if z.max() > HALVES_Z:
        i = int(np.argmax(z))
        text = (
            f"the first and second halves of the recordings disagree on factor {i} "
            f"({f0[i]:.6g} versus {f1[i]:.6g}, {z[i]:.3g} std apart): the model does not hold along the run"
        )
        flags["biased"] = f"{flags['biased']}; {text}" if "biased" in flags else text


def _pairs(n: int) -> list[tuple[int, int]]:
    """(numerator, denominator) of each factor in the unknowns: (phi_a, psi_a), then (kappa_c, kappa'_c)."""
    s = unknown_slices(n)
    pairs = [(s["phi"].start + a, s["psi"].start + a) for a in range(n)]
    return pairs + [(s["kappa"].start + c, s["kappa_nominal"].start + c) for c in range(n - 1)]


def ratios(theta: np.ndarray, cov: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """f_g* = phi / psi and f_c* = kappa / kappa' with delta-method standard deviations."""
    pairs = _pairs(n)
    f = np.empty(len(pairs))
    sd = np.empty(len(pairs))
    for i, (num, den) in enumerate(pairs):
        with np.errstate(divide="ignore", invalid="ignore"):
            f[i] = theta[num] / theta[den]
            grad = np.zeros(len(theta))
            grad[num] = 1.0 / theta[den]
            grad[den] = -theta[num] / theta[den] ** 2
            var = grad @ cov @ grad
        sd[i] = np.sqrt(var) if np.isfinite(var) and var >= 0 else np.inf
        if not np.isfinite(f[i]):
            f[i], sd[i] = np.nan, np.inf
    return f, sd

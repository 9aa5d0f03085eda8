"""Estimate an arm's optimum factors from the rows of its recorded experiments (docs/method.md section 12).

The rows (`search.response.arm_rows`) are X x = w in x = [pi, a, psi] with
the structure pi_b = theta_b psi_b; theta_b is the optimum factor of body b.
Every experiment's rows are compressed at once into square-root form (the R factor of a QR of each time block's
rows, (p, p), p = 22 n or 23 n with friction): bounded memory, nothing squared (the weakest directions the data
sees sit near 1e-9 of the strongest). The fit (`solve`), on the stacked R of all blocks:

1. Per body b, the columns of its nominal (the compensation's bias, scaled by
   the factors) split psi_b into what the data sees, S_b (singular values
   above `RTOL` of the largest of the whole problem, each direction scaled
   by 1 / its singular value: by what it can do at these amplitudes), and
   the null space N_b it never sees. A body with nothing seen (G_b = 0 and
   no Coriolis terms: e.g. a body turned only by a vertical axis) is
   unidentified: NaN, std inf.
2. The plant's columns (pi, the armature and the joints' friction) span what any plant could do;
   removing their span from the seen nominal columns leaves the part only
   the right nominal explains: its null vector is psi on S (up to scale).
   This needs factor vectors that separate the bodies (n + 1 affinely
   independent ones): with all-equal factors a mass moved between adjacent
   bodies would fit as well.
3. Then pi_b = theta_b psi_b + N_b nu_b (the unseen part of psi_b is free)
   makes the rows linear in (theta, nu, a): least squares. A body is
   identified when the data sees part of its nominal and the experiment can
   see it at all (`mask`: G_b != 0, the factor space's gravity mask).
4. From there, theta is refined by minimising the smallest singular value of
   the rows with pi_b = theta_b psi_b imposed (`_refine`): the structure
   steps 2-3 did not use.

The rows may be low-pass filtered first (`RowBuilder.record_rows`), which
keeps exact rows exact.

Under noise. Step 4 is a total-least-squares criterion: it treats every
column as equally noisy, while the noise sits in the plant's columns (the
accelerations from differenced rate readings, the angle noise in the
gravity terms) and the actuator noise enters through the accelerations;
its estimate is biased, and its jackknife spread is often inf (the
refinement at the box's edge). So when the rows do not fit to round-off
(the misfit sigma_min / sigma_max of step 4 above `NOISE_MISFIT`; 4e-16
noiseless on both shipped arms, 1e-6 at `--noise 1e-4`), step 4 is run
again on the instrumented rows (two-stage least squares): the instrument
of each filtered row is the row of the same experiment `lag` steps earlier
(`RowBuilder.lag`: beyond the filter's span), whose readings and whose
torque noise are independent of the noise in the row, so its correlation
with the row's error is zero in expectation and the criterion is
consistent. What is kept of it is the R factor of the stacked [Z X] per
jackknife group ((2p, 2p), bounded memory); its top-right block is Q_Z^T X,
so the instrumented rows come without squaring anything (the sums Z^T X and
Z^T Z kept before lost the directions near 1e-8 of the strongest, which on
the UR5e are the ones that separate the heavy bodies). The refinement's
criterion has local minima under noise, so it starts from the
total-least-squares result and from each earlier estimate the caller
passes (`solve(..., starts=)`), and keeps the least misfit; each
leave-one-out fit of the jackknife starts from all of those and from the
full fit's result, and keeps its own least misfit.

What the data can tell at these amplitudes: the joints move by 5e-3 to
0.3 rad, so the rows see each body's gravity stiffness about q* and the
mass matrix there, little else. Where factor directions are gravity-blind
(`osc_env.arm.model.ArmModel.gravity_blind`: on the UR5e, d =
(upper_arm, forearm, wrist_1) = (0.194, -0.717, 0.669), because wrist_1's
COM lies on its own axis), the rest of the dynamics along them is a change
of rotational inertias, which the unknown nominal absorbs. Only the
compensation's velocity terms are left to see them, so under noise the fit
wanders along d (about 1e6 per N m of torque noise, docs/method.md section
12) while the rest of the estimate stays within the noise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from search.response.arm_rows import slices_of

#: Singular values below this fraction of the largest count as directions the data never sees.
RTOL = 1e-11
#: Groups of time blocks for the jackknife.
GROUPS = 6
#: Steps per compressed block.
BLOCK = 250
#: Above this misfit (sigma_min / sigma_max of the structured rows at the estimate) the rows carry noise,
#: and the estimate is refined on the instrumented rows.
NOISE_MISFIT = 1e-10
#: Instrument directions with singular values of Z below this fraction of the largest are left out.
ZTOL = 1e-11


@dataclass(frozen=True)
class ArmEstimate:
    """The estimated optimum per body and its uncertainty.

    Attributes:
        factors: (n,) theta_b, NaN where unidentified.
        std: (n,) one standard deviation each (inf where unidentified).
        identified: (n,) bool.
        gap: smallest over next-smallest singular value of step 2 (near 0
            when the nominal is singled out; near 1 when the design does not
            separate the bodies).
        misfit: sigma_min / sigma_max of the structured rows at the step-4
            estimate (round-off when the rows hold exactly; 0 if none identified).
    """

    factors: np.ndarray
    std: np.ndarray
    identified: np.ndarray
    gap: float
    misfit: float = 0.0


class Pool:
    """The compressed rows of all experiments so far: a running R and one R per jackknife group (bounded memory).

    Args:
        p: unknowns (22 n, or 23 n with friction).
        groups: jackknife groups; time blocks are dealt to them in turn, so
            every group spans every experiment.
        block: steps per block.
    """

    def __init__(self, p: int, *, groups: int = GROUPS, block: int = BLOCK) -> None:
        self.p = p
        self.block = block
        self.total = np.zeros((0, p))
        self.groups = [np.zeros((0, p)) for _ in range(groups)]
        # per group: the R factor of the stacked [Z X] (instruments, rows): Q_Z^T X without squaring anything
        self.paired = [np.zeros((0, 2 * p)) for _ in range(groups)]
        self.blocks = 0
        self.rows = 0

    def add(self, rows: np.ndarray, lag: int | None = None) -> None:
        """Add one experiment's rows (T, n, p); with `lag`, each row paired with its instrument too (`paired`).

        The instrument of row k is row k - lag of the same experiment
        (`search.response.arm_rows.RowBuilder.lag`: beyond the filter's span,
        so its readings and the torque noise before it are independent of
        the noise in row k); rows k < lag have none.
        """
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 3 or rows.shape[-1] != self.p:
            raise ValueError(f"rows must have shape (T, n, {self.p}), got {rows.shape}")
        if lag is not None and (int(lag) != lag or lag < 1):
            raise ValueError(f"lag must be a positive integer, got {lag!r}")
        fresh: list[list[np.ndarray]] = [[] for _ in range(len(self.groups))]
        pairs: list[list[np.ndarray]] = [[] for _ in range(len(self.groups))]
        for start in range(0, len(rows), self.block):
            g = self.blocks % len(self.groups)
            stop = min(start + self.block, len(rows))
            chunk = rows[start:stop].reshape(-1, self.p)
            fresh[g].append(chunk)
            lo = max(start, int(lag or 0))
            if lag is not None and lo < stop:
                x, z = rows[lo:stop].reshape(-1, self.p), rows[lo - lag : stop - lag].reshape(-1, self.p)
                pairs[g].append(np.hstack([z, x]))
            self.blocks += 1
            self.rows += len(chunk)
        for i, new in enumerate(fresh):
            if new:
                self.groups[i] = _stack([self.groups[i], *new])
            if pairs[i]:
                self.paired[i] = _stack([self.paired[i], *pairs[i]])
        self.total = _stack([g for g in self.groups if len(g)])  # the stack of the groups: every block once


def _stack(blocks: Sequence[np.ndarray]) -> np.ndarray:
    """The R factor of the stacked rows (the rows themselves while there are fewer than columns)."""
    r = np.vstack(blocks)
    if r.shape[0] <= r.shape[1]:
        return r
    return np.asarray(np.linalg.qr(r, mode="r"))


def _orth(m: np.ndarray, tol: float) -> np.ndarray:
    u, s, _ = np.linalg.svd(m, full_matrices=False)
    return u[:, s > tol]


def _split(r: np.ndarray, n: int, tol: float) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per body, the nominal's directions the data sees (scaled by 1 / singular value) and those it never sees."""
    psi_cols = r[:, slices_of(r, n)["psi"]]
    seen, unseen = [], []
    for b in range(n):
        _, sv, vt = np.linalg.svd(psi_cols[:, 10 * b : 10 * b + 10])
        k = int(np.sum(sv > tol))
        seen.append(vt[:k].T / sv[:k])
        unseen.append(vt[k:].T)
    return seen, unseen


def _point(r: np.ndarray, n: int, tol: float) -> tuple[np.ndarray, np.ndarray, float]:
    """theta (n,) (NaN where unidentified), the identified mask and the gap, from one stacked R: steps 1-3."""
    s = slices_of(r, n)
    psi_cols, pi_cols = r[:, s["psi"]], r[:, s["pi"]]
    seen, unseen = _split(r, n, tol)
    q = _orth(r[:, : s["joints"].stop], tol)
    nom = np.hstack([psi_cols[:, 10 * b : 10 * b + 10] @ seen[b] for b in range(n)])
    theta = np.full(n, np.nan)
    ident = np.zeros(n, dtype=bool)
    if nom.shape[1] == 0:
        return theta, ident, 1.0
    resid = nom - q @ (q.T @ nom)
    _, sv, vt = np.linalg.svd(resid)
    gap = float(sv[-1] / sv[-2]) if len(sv) > 1 and sv[-2] > 0 else 0.0
    psi = _unpack(vt[-1], seen, n)
    has = [b for b in range(n) if seen[b].shape[1] > 0]
    theta_cols = [pi_cols[:, 10 * b : 10 * b + 10] @ psi[10 * b : 10 * b + 10] for b in has]
    nuisance = np.hstack([pi_cols[:, 10 * b : 10 * b + 10] @ unseen[b] for b in range(n)] + [r[:, s["joints"]]])
    design = np.column_stack([*theta_cols, nuisance])
    sol = np.linalg.lstsq(design, -psi_cols @ psi, rcond=None)[0]
    theta[has], ident[has] = sol[: len(has)], True
    return theta, ident, gap


def _unpack(w: np.ndarray, seen: list[np.ndarray], n: int) -> np.ndarray:
    psi = np.zeros(10 * n)
    start = 0
    for b in range(n):
        k = seen[b].shape[1]
        psi[10 * b : 10 * b + 10] = seen[b] @ w[start : start + k]
        start += k
    return psi


def _refine(
    r: np.ndarray, n: int, tol: float, theta: np.ndarray, ident: np.ndarray, box: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, float]:
    """theta minimising the smallest singular value of the rows with pi_b = theta_b psi_b imposed (step 4).

    With the unseen parts of pi (and the joints: armature, friction) projected out, the rows
    are M(theta) w = sum_b (theta_b A_b + B_b) w_b in the seen nominal w;
    J(theta) = sigma_min(M)^2 is zero at the truth without noise and its
    gradient is 2 sigma u^T A_b w_b (u, w the singular vectors). L-BFGS-B
    from `theta`, over the identified bodies, within `box`. Also returns
    the misfit sigma_min / sigma_max of M at the result (round-off without
    noise). `r` is the stacked R (total least squares) or the whitened
    instrumental-variables matrix (`_instrumented`): the same algebra.
    """
    from scipy.optimize import minimize

    s = slices_of(r, n)
    pi_cols, psi_cols = r[:, s["pi"]], r[:, s["psi"]]
    seen, unseen = _split(r, n, tol)
    nuisance = np.hstack([pi_cols[:, 10 * b : 10 * b + 10] @ unseen[b] for b in range(n)] + [r[:, s["joints"]]])
    q = _orth(nuisance, tol)
    a = [pi_cols[:, 10 * b : 10 * b + 10] @ seen[b] for b in range(n)]
    a = [m - q @ (q.T @ m) for m in a]
    c = [psi_cols[:, 10 * b : 10 * b + 10] @ seen[b] for b in range(n)]
    c = [m - q @ (q.T @ m) for m in c]
    idx = np.flatnonzero(ident)
    edges = np.cumsum([0] + [m.shape[1] for m in seen])
    full = np.where(ident, theta, 1.0)

    def svd(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        th = full.copy()
        th[idx] = t
        u, sv, vt = np.linalg.svd(np.hstack([th[b] * a[b] + c[b] for b in range(n)]), full_matrices=False)
        return u, sv, vt

    def value_grad(t: np.ndarray) -> tuple[float, np.ndarray]:
        u, sv, vt = svd(t)
        sig, left, right = sv[-1], u[:, -1], vt[-1]
        grad = np.array([2 * sig * left @ (a[b] @ right[edges[b] : edges[b + 1]]) for b in idx])
        return float(sig * sig), grad

    lo, hi = box[0][idx], box[1][idx]
    start = np.clip(theta[idx], lo, hi)
    scale = value_grad(start)[0] + 1e-300
    out = minimize(
        lambda t: tuple(v / scale for v in value_grad(t)),
        start,
        jac=True,
        method="L-BFGS-B",
        bounds=list(zip(lo, hi, strict=True)),
        options={"ftol": 1e-30, "gtol": 1e-14, "maxiter": 300},
    )
    refined = theta.copy()
    refined[idx] = out.x
    sv = svd(out.x)[1]
    return refined, float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0


def _estimate(
    r: np.ndarray, n: int, tol: float, box: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Steps 1-4 on one stacked R: theta (NaN where unidentified), the identified mask, the gap, the misfit."""
    theta, ident, gap = _point(r, n, tol)
    misfit = 0.0
    if ident.any():
        refined, misfit = _refine(r, n, tol, theta, ident, box)
        theta = np.where(ident, refined, np.nan)
    return theta, ident, gap, misfit


def _instrumented(paired: Sequence[np.ndarray], p: int) -> np.ndarray:
    """The instrumented rows from the R factor of the stacked [Z X]: the rows' coordinates in the instruments' span.

    With [Z X] = Q [[R_zz, R_zx], [0, R_xx]], Q_Z^T X = R_zx; on the
    directions Z sees (the left singular vectors U_k of R_zz above `ZTOL`
    of the largest) the projection of X on the span of Z has coordinates
    U_k^T R_zx, and |A x|^2 is the power of the rows' projection on the
    instruments (two-stage least squares). Nothing is squared, so directions
    near 1e-9 of the strongest survive.
    """
    r = _stack([m for m in paired if len(m)])
    top = np.zeros((p, 2 * p))
    top[: min(p, len(r))] = r[:p]
    u, sv, _ = np.linalg.svd(top[:, :p])
    keep = sv > ZTOL * max(float(sv[0]), 0.0)
    return np.asarray(u[:, keep].T @ top[:, p:])


def _iv(
    paired: Sequence[np.ndarray],
    n: int,
    starts: Sequence[np.ndarray],
    ident: np.ndarray,
    box: tuple[np.ndarray, np.ndarray],
) -> np.ndarray:
    """Step 4 on the instrumented rows from each of `starts`: the theta of least misfit (NaN where unidentified).

    The criterion has local minima along the directions the data sees
    least: at `--noise 1e-4` on the iiwa, from the total-least-squares
    result the refinement stopped at a misfit of 1.4e-7 (errors 0.06-0.64),
    from the previous experiment's estimate at 2.1e-8 (errors below 7e-3).
    """
    p = paired[0].shape[1] // 2  # each group's [Z X]: twice the unknowns
    a = _instrumented(paired, p)
    tol = RTOL * float(np.max(np.linalg.norm(a, axis=0)))
    fits = [_refine(a, n, tol, t, ident, box) for t in starts]
    best = int(np.argmin([m for _, m in fits]))
    return np.where(ident, fits[best][0], np.nan)


def misfit(pool: Pool, n: int, box: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """`ArmEstimate.misfit` of the pooled rows (steps 1-4 only; inf while nothing is identified)."""
    if pool.rows == 0:
        return np.inf
    bounds = (np.zeros(n), np.full(n, np.inf)) if box is None else (np.asarray(box[0]), np.asarray(box[1]))
    r = pool.total
    _, ident, _, value = _estimate(r, n, RTOL * float(np.max(np.linalg.norm(r, axis=0))), bounds)
    return value if ident.any() else np.inf


def solve(
    pool: Pool,
    n: int,
    box: tuple[np.ndarray, np.ndarray] | None = None,
    mask: np.ndarray | None = None,
    starts: Sequence[np.ndarray] = (),
) -> ArmEstimate:
    """The estimate from the pooled rows of all experiments, with its grouped-jackknife std.

    Args:
        pool: the compressed rows.
        n: bodies.
        box: (low, high) bounds of theta for the refinement (default (0, inf)).
        mask: (n,) the bodies the experiment can see (default all).
        starts: more (n,) starting points of the instrumented refinement
            under noise (e.g. earlier estimates; NaN entries take the
            total-least-squares value); the least misfit wins.
    """
    nan = ArmEstimate(np.full(n, np.nan), np.full(n, np.inf), np.zeros(n, dtype=bool), 1.0)
    if pool.rows == 0:
        return nan
    bounds = (np.zeros(n), np.full(n, np.inf)) if box is None else (np.asarray(box[0]), np.asarray(box[1]))
    r = pool.total
    tol = RTOL * float(np.max(np.linalg.norm(r, axis=0)))
    theta, ident, gap, misfit = _estimate(r, n, tol, bounds)
    if mask is not None:
        ident &= np.asarray(mask, dtype=bool)
    live = [m for m in pool.paired if len(m)]
    loo = None
    noisy = misfit > NOISE_MISFIT
    if ident.any() and noisy and len(live) >= 2:  # noise: refine on the instrumented rows
        tried = [theta] + [np.where(np.isfinite(t), t, theta) for t in (np.asarray(t, dtype=float) for t in starts)]
        theta = _iv(live, n, tried, ident, bounds)
        # each leave-one-out fit from every start and from the full fit's result, its own least misfit kept: along
        # a direction the data hardly sees the minima of the parts lie apart, and so does the spread
        tried.append(np.where(ident, theta, tried[0]))
        loo = np.array([_iv(live[:i] + live[i + 1 :], n, tried, ident, bounds) for i in range(len(live))])
    elif ident.any():
        parts = [g for g in pool.groups if len(g)]
        if len(parts) >= 2:
            loo = np.array(
                [_estimate(_stack(parts[:i] + parts[i + 1 :]), n, tol, bounds)[0] for i in range(len(parts))]
            )
    std = np.full(n, np.inf)
    if loo is not None:
        g = len(loo)
        spread = np.sqrt((g - 1) / g * np.sum((loo - loo.mean(axis=0)) ** 2, axis=0))
        # a factor held at the box's edge by the refinement has no honest spread: report it unknown
        edge = np.isclose(theta, bounds[0], rtol=0, atol=1e-9) | np.isclose(theta, bounds[1], rtol=0, atol=1e-9)
        if noisy and np.any(edge & ident):
            # under noise the bodies' factors are coupled (nearly proportional gravity Jacobians): with one held at
            # the edge the others sit at a constrained minimum, whose spread does not cover their error either
            edge = ident.copy()
        std = np.where(ident & np.all(np.isfinite(loo), axis=0) & ~edge, spread, np.inf)
    return ArmEstimate(np.where(ident, theta, np.nan), std, ident, gap, misfit)

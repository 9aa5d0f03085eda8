"""Estimate the optimum factors from recorded readings of closed-loop experiments.

The closed-loop equations (`search.response.regressor`) are linear and
homogeneous in the unknowns; fixing the first diagonal inertia J_1 = 1 makes
them an ordinary linear problem y = X theta + residual. Three estimators of
it, all exact without noise:

- `"naive"`: least squares on the raw per-step equations, accelerations from
  differenced rate readings. Under noise the differenced rate noise (variance
  2 sigma_v^2 / dt^2, about 2e-3 rad^2/s^4 at 1e-3 rad/s and 1/60 s) swamps
  the accelerations (about 1e-2 rad/s^2) and, sitting in regressor columns
  too, biases the fit (errors in variables).
- `"filtered"`: least squares on the equations low-pass filtered in time (a
  Hann FIR kernel, 'valid' part only, so every filtered row is a linear
  combination of exact rows). The differenced rate noise has a spectrum
  rising like omega^2 while the oscillation sits at a few rad/s, so the
  filter removes nearly all of it; what is left still biases the inertia
  columns a little.
- `"iv"` (default): the filtered equations solved with instrumental
  variables: the instruments are the same filtered rows built from the angle
  readings alone (rates and accelerations from differenced angles), whose
  noise is independent of the rate readings' noise that enters X and y. The
  kernel's span is chosen per experiment from the angle readings' spectrum
  (`band_limit`). These instruments hold noise of the residual (errors in
  variables, and the feedback of each step's noise into the later motion
  the two-sided filter pairs it with), so a `predetermined` pool
  (`new_moments`) pairs each unfiltered equation k with instruments from
  readings up to step k - 1 alone (`instrument_kernel`; docs/method.md
  section 9).

The uncertainty is the sandwich covariance of the (IV or least-squares)
estimate with a batch-means estimate of the residual correlation (blocks of
several kernel spans, all joints together), carried to each factor by the
delta method: f_g* = phi / psi, f_c* = kappa / kappa'. It models the noise
from the residuals themselves; no noise level is given. The delete-one-batch
jackknife widens it where the fit leans on few blocks, and three checks of
the model against the data widen it or flag the fit as biased
(`search.response.stats`). What a fit keeps of an experiment is the pooled
sums of `Moments`, never the recording (`accumulate`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import oaconvolve

from search.base import Readings
from search.response.regressor import closed_loop_rows, n_unknowns
from search.response.stats import WHITE_LAGS, Moments, solve_moments

Recording = Readings  # the old name of the readings of one experiment (`search.base.Readings`)

METHODS = ("naive", "filtered", "iv")


@dataclass(frozen=True)
class Kinematics:
    """What the estimator knows of the robot: no masses, no inertias.

    Attributes:
        lengths: (n,) link lengths (m).
        timestep: seconds per step.
        gravity: m/s^2.
    """

    lengths: np.ndarray
    timestep: float
    gravity: float

    @property
    def n(self) -> int:
        return len(self.lengths)


@dataclass(frozen=True)
class Estimate:
    """The estimated optimum and its uncertainty.

    Attributes:
        factors: (2n - 1,) the estimated optimum [f_g1..f_gn, f_c2..f_cn].
        std: (2n - 1,) one standard deviation per factor (inf where the data
            cannot tell): the noise, a detected model shift and the solve's
            round-off floor (`search.response.stats`).
        spread: `std` without the round-off floor and the jackknife's widening
            (the sandwich and a detected model shift: what a design steps by).
        unknowns: (5n - 2,) the homogeneous unknowns scaled to J_1 = 1.
        rows: equations used.
        flags: why `std` may not cover the error, by code: "biased" (a check
            of the model against the data failed; `search.response.stats`).
    """

    factors: np.ndarray
    std: np.ndarray
    spread: np.ndarray
    unknowns: np.ndarray
    rows: int
    flags: dict[str, str] = field(default_factory=dict)


def hann_kernel(length: int) -> np.ndarray:
    """A Hann low-pass FIR kernel of odd `length` (>= 1) samples, summing to 1."""
    length = max(1, int(length) | 1)
    if length == 1:
        return np.ones(1)
    k = np.hanning(length + 2)[1:-1]
    return k / k.sum()


def band_limit(qpos: np.ndarray, timestep: float, *, fraction: float = 0.995) -> float:
    """The frequency (rad/s) below which `fraction` of the absolute angles' power lies.

    Args:
        qpos: (T + 1, n) angle readings.
        timestep: seconds per step.
        fraction: share of the (mean-removed) power to enclose.
    """
    theta = np.cumsum(qpos, axis=1)
    x = theta - theta.mean(axis=0)
    power = (np.abs(np.fft.rfft(x, axis=0)) ** 2).sum(axis=1)
    if len(power) < 2 or power.sum() <= 0:
        return np.pi / timestep
    cum = np.cumsum(power) / power.sum()
    k = int(np.searchsorted(cum, fraction))
    freq = 2 * np.pi * np.fft.rfftfreq(len(x), d=timestep)
    return float(freq[min(max(k, 1), len(freq) - 1)])


#: The predetermined instruments' causal kernel, as a share of the equations' kernel length (`instrument_kernel`).
INSTRUMENT_SPAN = 0.25
#: Steps from the newest instrument row to its equation: row k - 2 holds the angle reading of step k - 1 (its
#: differenced acceleration), the last reading whose noise and whose motion the residual of equation k cannot hold.
INSTRUMENT_GAP = 2


def instrument_kernel(length: int) -> np.ndarray:
    """The causal kernel (`length` >= 3 taps, 'valid' convolution) of the predetermined instruments.

    Output m is the instrument of the unfiltered equation m + length - 1 (where the equations' Hann kernel of
    `length` ends): a Hann kernel of `INSTRUMENT_SPAN` of that length, summing to 1, over the instrument rows
    `INSTRUMENT_GAP` steps and more before it (short: a longer lag loses the motion). Raises ValueError for a
    `length` below INSTRUMENT_GAP + 1.
    """
    if length < INSTRUMENT_GAP + 1:
        raise ValueError(f"predetermined instruments need a kernel of at least {INSTRUMENT_GAP + 1} taps, got {length}")
    taps = max(1, min(int(round(INSTRUMENT_SPAN * length)), length - INSTRUMENT_GAP))
    span = hann_kernel(taps if taps % 2 else taps - 1)  # odd, and within the `length` taps
    kern = np.zeros(length)
    kern[INSTRUMENT_GAP : INSTRUMENT_GAP + len(span)] = span
    return kern


def kernel_length(qpos: np.ndarray, timestep: float, *, span: float = 1.0) -> int:
    """Hann kernel length for one experiment: its first zero at 3x the band limit, times `span`.

    The Hann kernel of L samples has its first spectral zero at 4 pi / (L dt);
    putting it at three times `band_limit` keeps the oscillation in the
    passband and removes the differenced-rate noise above it.
    """
    w = max(band_limit(qpos, timestep), 0.05)
    length = int(round(span * 4 * np.pi / (3 * w * timestep)))
    return int(np.clip(length, 1, max(1, (len(qpos) - 3) // 4))) | 1


def _abs(x: np.ndarray) -> np.ndarray:
    return np.cumsum(x, axis=1)


def experiment_rows(
    rec: Readings, kin: Kinematics, *, method: str, length: int, friction: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """Filtered regressor rows of one experiment: X (K, n, p) and the instruments Z (or None).

    Uses steps k = 1 .. T - 1 (the angle-based accelerations need k - 1).
    With `friction`, 2n columns are appended for unknown joint friction of
    the plant, on joint i's row: viscous damping D_i times v_{k+1, i} (MuJoCo's
    Euler integrates damping implicitly) and Coulomb friction F_i times
    sign(v_{k+1, i}) (exact while the joint slides, not while it sticks).
    """
    x, z = raw_rows(rec, kin, method=method, friction=friction)
    return filtered(x, 1 if method == "naive" else length), None if z is None else filtered(z, length)


def filtered(rows: np.ndarray, length: int) -> np.ndarray:
    """Rows (K, n, p) low-pass filtered in time by the Hann kernel of `length`, 'valid' part only."""
    kern = hann_kernel(length)
    return rows if len(kern) == 1 else oaconvolve(rows, kern[:, None, None], mode="valid", axes=0)


def raw_rows(
    rec: Readings, kin: Kinematics, *, method: str, friction: bool = False
) -> tuple[np.ndarray, np.ndarray | None]:
    """The per-step rows of `experiment_rows` before the filter: X (T - 1, n, p) and Z (or None)."""
    dt, g = kin.timestep, kin.gravity
    q, v = np.asarray(rec.qpos, float), np.asarray(rec.qvel, float)
    th, om = _abs(q), _abs(v)
    k = slice(1, len(q) - 1)
    alpha = (om[2:] - om[1:-1]) / dt
    x = closed_loop_rows(kin.lengths, g, rec.factors, th[k], om[k], alpha, th[k], om[k])
    z = None
    if method == "iv":
        om_q = (th[1:-1] - th[:-2]) / dt  # true rate v_k = (q_k - q_{k-1}) / dt under semi-implicit Euler
        alpha_q = (th[2:] - 2 * th[1:-1] + th[:-2]) / dt**2
        z = closed_loop_rows(kin.lengths, g, rec.factors, th[k], om_q, alpha_q, th[k], om_q)
    if friction:
        n = kin.n
        eye = np.eye(n)[None, :, :]
        v_next = v[2:]
        x = np.concatenate([x, eye * v_next[:, None, :], eye * np.sign(v_next)[:, None, :]], axis=2)
        if z is not None:
            vq_next = (q[2:] - q[1:-1]) / dt
            z = np.concatenate([z, eye * vq_next[:, None, :], eye * np.sign(vq_next)[:, None, :]], axis=2)
    return x, z


def check_recordings(records: Sequence[Readings], kin: Kinematics) -> None:
    n = kin.n
    if len(records) == 0:
        raise ValueError("need at least one recorded experiment, got none")
    for i, r in enumerate(records):
        q, v = np.asarray(r.qpos), np.asarray(r.qvel)
        if q.ndim != 2 or q.shape[1] != n or v.shape != q.shape:
            raise ValueError(f"recording {i}: qpos and qvel must both be (T + 1, {n}), got {q.shape} and {v.shape}")
        if np.asarray(r.factors).shape != (2 * n - 1,):
            raise ValueError(f"recording {i}: factors must have shape ({2 * n - 1},), got {np.shape(r.factors)}")
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(v))):
            raise ValueError(f"recording {i}: readings must be finite")


#: Doubles per array of equations built at once (16 MiB): a long recording is streamed in chunks.
CHUNK_DOUBLES = 2**21


def new_moments(n: int, *, predetermined: bool = False) -> Moments:
    """An empty pool for an n-link chain: the 5n - 2 unknowns and the 2n friction columns.

    With `predetermined`, method "iv" pools its equations with predetermined instruments (`instrument_kernel`):
    consistent under noise; without, each equation's own filtered instruments (exact without noise, and what
    a noiseless fit has always pooled, to the bit).
    """
    return Moments(n_unknowns(n) + 2 * n, predetermined=predetermined)


def _edges(start: int, stop: int, b: int) -> list[tuple[int, int]]:
    """Blocks of `b` equations from `start` to `stop`; a short tail (under b / 2) joins the last block."""
    edges = list(range(start, stop, b)) + [stop]
    if len(edges) > 2 and edges[-1] - edges[-2] < b // 2:
        edges.pop(-2)
    return list(zip(edges[:-1], edges[1:], strict=True))


def _zx(z: np.ndarray, x: np.ndarray, i: int, j: int, p: int) -> np.ndarray:
    """Z^T X over equations i:j; the model's own p columns summed exactly as a fit without friction sums them."""
    zi, xi = z[i:j], x[i:j]
    out = np.einsum("kip,kiq->pq", zi, xi)
    out[:p, :p] = np.einsum("kip,kiq->pq", np.ascontiguousarray(zi[..., :p]), np.ascontiguousarray(xi[..., :p]))
    return out


def accumulate(
    pool: Moments, rec: Readings, kin: Kinematics, *, method: str = "iv", span: float = 1.0, min_steps: int = 20
) -> bool:
    """Add one recorded experiment's filtered equations to `pool`; False when it has too few steps.

    The recording is streamed in chunks of whole time blocks (at most
    `CHUNK_DOUBLES` per array), so the memory it takes does not grow with its
    steps; nothing of it is kept but the pool's sums.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}")
    check_recordings([rec], kin)
    steps = len(rec.qpos)
    if steps < min_steps:
        return False
    length = kernel_length(rec.qpos, kin.timestep, span=span)
    causal = pool.predetermined and method == "iv"
    if causal:
        length = max(length, INSTRUMENT_GAP + 1)
    total = steps - 2 - (1 if method == "naive" else length) + 1  # filtered equations
    if total <= 0:
        return False
    width = 1 if method == "naive" else length
    b = max(4 * length, 20)
    every = _edges(0, total, b)
    mid = total // 2
    straddle = [(i, j) for i, j in every if i < mid < j]
    parts: dict[str, list[tuple[int, int]]] = {  # the halves reuse the blocks they hold whole
        "all": every,
        "first": [(i, j) for i, j in every if j <= mid] + [(i, mid) for i, _ in straddle],
        "second": [(mid, j) for _, j in straddle] + [(i, j) for i, j in every if i >= mid],
    }
    cuts = sorted({e for pair in every for e in pair} | {mid})
    bounds = [0]  # chunks end on cuts, about CHUNK_DOUBLES per array of equations
    for c in cuts[1:]:
        if c == total or c - bounds[-1] >= max(b, CHUNK_DOUBLES // (kin.n * pool.p)):
            bounds.append(c)
    p = n_unknowns(kin.n)
    pieces: dict[tuple[int, int], np.ndarray] = {}  # of blocks that straddle two chunks
    cross = np.zeros((pool.p, pool.p))
    gram = np.zeros((pool.p, pool.p))
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        part = Readings(rec.factors, rec.qpos[lo : hi + width + 1], rec.qvel[lo : hi + width + 1])
        raw, z_raw = raw_rows(part, kin, method=method, friction=True)
        _lagged_sums(pool, raw, hi - lo, b)
        xf = filtered(raw, width)  # the filtered equations: their power is the round-off check's (`gram`)
        if causal and z_raw is not None:  # equation m + length - 1 unfiltered, with its predetermined instruments
            x = raw[length - 1 :]
            z = oaconvolve(z_raw, instrument_kernel(length)[:, None, None], mode="valid", axes=0)
        else:
            x, z = xf, xf if z_raw is None else filtered(z_raw, length)

        done: dict[tuple[int, int], np.ndarray] = {}
        for key, spans in parts.items():
            for i, j in spans:
                if (i, j) in done:
                    blk = done[i, j]
                elif lo <= i and j <= hi:
                    blk = done[i, j] = _zx(z, x, i - lo, j - lo, p)
                elif i < hi and j > lo:  # straddles two chunks: its piece here, added up when complete
                    if (i, j) not in pieces or key == "all":
                        pieces[i, j] = pieces.get((i, j), 0) + _zx(z, x, max(i, lo) - lo, min(j, hi) - lo, p)
                    if j > hi:
                        continue
                    blk = done[i, j] = pieces.pop((i, j))
                else:
                    continue
                pool.add_block(key, blk)
                if key == "all":
                    cross += blk
        gram += np.einsum("kip,kiq->pq", xf, xf)
    pool.add_totals(cross, gram, total * kin.n)
    return True


def _lagged_sums(pool: Moments, raw: np.ndarray, owned: int, b: int) -> None:
    """Add sum_k X_k^T (X_{k+2} + ... + X_{k+WHITE_LAGS}) of the per-step rows, in blocks of `b`, to `pool`.

    Rows k < `owned` are this chunk's; their partners may lie in the rows after
    (a pair that crosses into the next chunk is left out: at most WHITE_LAGS
    per chunk). Under the model the per-step residual X_k theta is white
    beyond lag 1 (`search.response.stats`).
    """
    total = np.concatenate([np.zeros((1, *raw.shape[1:])), np.cumsum(raw, axis=0)])
    k = np.arange(min(owned, len(raw)))
    if len(k) == 0:
        return
    ahead = total[np.minimum(k + WHITE_LAGS + 1, len(raw))]
    ahead -= total[np.minimum(k + 2, len(raw))]
    del total  # a chunk-sized array fewer while the blocks are summed
    for i, j in _edges(0, len(k), b):
        pool.add_lagged(np.einsum("kip,kiq->pq", raw[i:j], ahead[i:j]))


def fit(
    records: Sequence[Readings],
    kin: Kinematics,
    *,
    method: str = "iv",
    span: float = 1.0,
    min_steps: int = 20,
    friction: bool = False,
    predetermined: bool = False,
) -> Estimate:
    """Estimate the optimum factors from several recorded experiments, pooled.

    Args:
        records: the experiments (at least two distinct values of every
            gravity factor are needed to tell truth from nominal).
        kin: the known kinematics, timestep and gravity.
        method: "iv" (default), "filtered" or "naive" (see the module).
        span: multiplies every experiment's kernel length (1.0: first
            spectral zero at 3x its band limit).
        min_steps: experiments with fewer recorded steps are left out.
        friction: also fit unknown viscous and Coulomb joint friction of the
            plant (2n more unknowns, see `experiment_rows`).
        predetermined: method "iv" with predetermined instruments (`new_moments`): for noisy records.

    Returns:
        The estimate; factors are NaN and std inf where the pooled data
        cannot separate truth from nominal.
    """
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose one of {list(METHODS)}")
    check_recordings(records, kin)
    pool = new_moments(kin.n, predetermined=predetermined)
    for r in records:
        accumulate(pool, r, kin, method=method, span=span, min_steps=min_steps)
    return solve(pool, kin.n, friction=friction)


def solve(pool: Moments, n: int, *, friction: bool = False) -> Estimate:
    """The pooled estimate from `pool` (J_1 = 1), with its checked uncertainty (`search.response.stats`)."""
    p = n_unknowns(n) + (2 * n if friction else 0)
    out = solve_moments(pool, n, friction=friction)
    if out is None:
        nan, inf = np.full(2 * n - 1, np.nan), np.full(2 * n - 1, np.inf)
        return Estimate(nan, inf, inf, np.full(p, np.nan), pool.rows)
    return Estimate(out.factors, out.std, out.spread, out.unknowns, pool.rows, out.flags)

"""The compiled engine: N experiments of one planar chain in numba, on the MuJoCo engine's equations.

The plant is the chain itself in closed form (docs/method.md section 3): with
absolute angles theta and D_ab = H_ab cos(theta_a - theta_b), D_aa = J_a, the
mass matrix is M = T^T D T (T lower-triangular ones; these models have no
armature) and the bias is the closed-form `qfrc_bias`. One step is MuJoCo's
semi-implicit Euler (`mj_step` with integrator Euler) in MuJoCo's order:

1. the torque: the compensation from the current readings (zero-order hold,
   the operations of `dynamics.kernel_columns`), the control delay, the
   actuator noise, then the ctrlrange clamp (`torque_limit`);
2. f = (-damping qdot - bias) + torque (MuJoCo's `qfrc_smooth`);
3. qacc = (M + h damping I)^-1 f: MuJoCo's Euler integrates joint damping
   implicitly (its `eulerdamp` default); without damping qacc = M^-1 f;
4. qdot += h qacc, then q += h qdot.

MuJoCo's warnings (a value that is NaN or beyond 1e10 in qpos, qvel, the
clamped ctrl or the explicit qacc M^-1 f) mark a fall at that step, as in the
MuJoCo engine; so do the fall rule's absolute angles outside the window and a
non-finite rate. The measurement is `osc_env.plant.measure.Meter` computed inline,
sample by sample (the same floating-point operations and the same 256-step
chunk boundaries as `osc_env.chain.batch`), with the same per-experiment bands
(`ExperimentConfig.bands`: the noise band or the motion floor the push sets,
whichever is larger), and the noise comes from the same seeded
streams, drawn in numpy chunk by chunk, so results agree with
`Experiment.run_batch` up to the round-off of the closed form (frequencies
within about 1e-14 relative; a fall decided by round-off is a knife edge).

Covered: euler (and implicitfast, which for these models is the same
equations: its velocity derivative is the joint damping alone), damping,
torque_limit, angle/rate/torque noise, delay, any fall window, any robot.
Refused with a ValueError: frictionloss > 0 (MuJoCo's constraint solver) and
the rk4 and implicit integrators.

Compilation is cached on disk (`cache=True`): the first call on a machine
compiles (seconds), later processes load the cache.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numba
import numpy as np

from osc_env.chain.batch import MIN_BATCH
from osc_env.chain.dynamics import check_factors, scaled_terms
from osc_env.plant.config import check_compiled
from osc_env.plant.protocol import CHUNK
from osc_env.plant.result import ExperimentResult, make_results

if TYPE_CHECKING:
    from osc_env.chain.experiment import Experiment
MAX_VAL = 1e10  # MuJoCo's mjMAXVAL: beyond it a value is "bad" and MuJoCo warns
PARALLEL_FROM = 8  # fewer simulations run on one thread (thread start-up outweighs the work)


@numba.njit(cache=True, inline="always")
def _bad(x: float) -> bool:
    return x != x or x > MAX_VAL or x < -MAX_VAL


@numba.njit(cache=True)
def _simulate(  # type: ignore[no-untyped-def]  # numba kernel: scalars and arrays, typed by numba
    i,
    first,
    rows,
    steps,
    chunk,
    q,
    v,
    qr,
    vr,
    gphi,
    coup,
    tg,
    th_true,
    jd,
    pending,
    h,
    damping,
    limit,
    window,
    sq,
    sv,
    tn,
    zs,
    zt,
    fall_step,
    cnt,
    side,
    last_raw,
    last_ev,
    chunk_t,
    chunk_seen,
    band_q,
    band_v,
    strict_q,
    strict_v,
    amp,
    record,
    traj_q,
    traj_v,
):
    """Advance simulation i by steps first .. first + rows - 1 (1-based), or until it falls."""
    n = q.shape[1]
    nd = pending.shape[1]
    dt = h
    noisy_sensor = zs.shape[1] > 0
    noisy_torque = zt.shape[1] > 0
    s = np.empty(n)
    c = np.empty(n)
    w2 = np.empty(n)
    qa = np.empty(n)
    tau = np.empty(n)
    mm = np.empty((n, n))
    dm = np.empty((n, n))
    f = np.empty(n)
    x_ = np.empty(n)
    dg_ = np.empty(n)
    dinv = np.empty(n)
    st = np.empty(n)
    ct = np.empty(n)
    wt = np.empty(n)
    to_flush = chunk - (first - 1) % chunk  # steps until the next measurement-chunk boundary
    for j in range(rows):
        k = first + j
        # 1. Compensation from the readings: `kernel_columns`' operations in its order.
        t_abs = 0.0
        r_abs = 0.0
        for a in range(n):
            t_abs = qr[i, a] if a == 0 else t_abs + qr[i, a]
            r_abs = vr[i, a] if a == 0 else r_abs + vr[i, a]
            s[a] = math.sin(t_abs)
            c[a] = math.cos(t_abs)
            w2[a] = r_abs * r_abs
        for a in range(n):
            acc = 0.0
            for b in range(n):
                term = coup[i, a, b] * (s[a] * c[b] - c[a] * s[b]) * w2[b]
                acc = term if b == 0 else acc + term
            qa[a] = acc - gphi[i, a] * s[a]
        for a in range(n - 1, -1, -1):
            tau[a] = qa[a] if a == n - 1 else tau[a + 1] + qa[a]
        if nd > 0:  # the torque computed now goes out `delay` steps later
            slot = (k - 1) % nd
            for a in range(n):
                out = pending[i, slot, a]
                pending[i, slot, a] = tau[a]
                tau[a] = out
        bad = False
        for a in range(n):
            if noisy_torque:
                tau[a] = tau[a] + tn * zt[i, j, a]
            x = tau[a]
            tau[a] = -limit if x < -limit else (limit if x > limit else x)  # mju_clip; NaN passes
            bad = bad or _bad(tau[a]) or _bad(q[i, a]) or _bad(v[i, a])
        # 2. The plant's mass matrix and bias at the true state.
        if noisy_sensor:
            t_abs = 0.0
            r_abs = 0.0
            for a in range(n):
                t_abs = q[i, a] if a == 0 else t_abs + q[i, a]
                r_abs = v[i, a] if a == 0 else r_abs + v[i, a]
                st[a] = math.sin(t_abs)
                ct[a] = math.cos(t_abs)
                wt[a] = r_abs * r_abs
        else:  # the readings are the state: reuse their sines and cosines
            for a in range(n):
                st[a] = s[a]
                ct[a] = c[a]
                wt[a] = w2[a]
        for a in range(n):
            acc = 0.0
            for b in range(n):
                if b != a:
                    acc += th_true[a, b] * (st[a] * ct[b] - ct[a] * st[b]) * wt[b]
                    dm[a, b] = th_true[a, b] * (ct[a] * ct[b] + st[a] * st[b])
            dm[a, a] = jd[a]
            qa[a] = acc - tg[a] * st[a]
        # M_ij = sum over a >= i, b >= j of D_ab: suffix sums down the columns, then along the rows.
        for b in range(n):
            for a in range(n - 2, -1, -1):
                dm[a, b] += dm[a + 1, b]
        for a in range(n):
            for b in range(n - 2, -1, -1):
                dm[a, b] += dm[a, b + 1]
        bias = 0.0
        for a in range(n - 1, -1, -1):
            bias += qa[a]
            f[a] = (-damping * v[i, a] - bias) + tau[a]
        # 3. qacc = M^-1 f (MuJoCo warns on it) and, with damping, the implicit (M + h damping I)^-1 f.
        #    LDL^T written out here: a helper taking arrays costs reference counting every step.
        for rep in range(2 if damping > 0.0 else 1):
            implicit = damping > 0.0 and rep == 1
            for a in range(n):
                x_[a] = f[a]
                for b in range(n):
                    mm[a, b] = dm[a, b]
                if implicit:
                    mm[a, a] += h * damping
            # LDL^T: L below the diagonal of mm, 1 / D in dinv; one division per column, no square root.
            for col in range(n):
                acc = mm[col, col]
                for kk in range(col):
                    acc -= mm[col, kk] * mm[col, kk] * dg_[kk]
                dg_[col] = acc
                dinv[col] = 1.0 / acc
                for r in range(col + 1, n):
                    acc = mm[r, col]
                    for kk in range(col):
                        acc -= mm[r, kk] * mm[col, kk] * dg_[kk]
                    mm[r, col] = acc * dinv[col]
            for r in range(n):
                acc = x_[r]
                for kk in range(r):
                    acc -= mm[r, kk] * x_[kk]
                x_[r] = acc
            for r in range(n - 1, -1, -1):
                acc = x_[r] * dinv[r]
                for kk in range(r + 1, n):
                    acc -= mm[kk, r] * x_[kk]
                x_[r] = acc
            if rep == 0:
                for a in range(n):
                    bad = bad or _bad(x_[a])
        # 4. Semi-implicit Euler, then the fall rule on the true state.
        inside = True
        t_abs = 0.0
        vsum = 0.0
        for a in range(n):
            v[i, a] = v[i, a] + h * x_[a]
            q[i, a] = q[i, a] + h * v[i, a]
            t_abs = q[i, a] if a == 0 else t_abs + q[i, a]
            inside = inside and abs(t_abs) <= window
            vsum += v[i, a]
        if bad or not inside or not math.isfinite(vsum):
            fall_step[i] = k
            for g in range(2):  # the end of a measurement chunk: its last crossing joins the maximum
                for a in range(n):
                    if chunk_seen[i, g, a]:
                        if chunk_t[i, g, a] > last_ev[i, g, a]:
                            last_ev[i, g, a] = chunk_t[i, g, a]
                        chunk_seen[i, g, a] = False
            return
        # 5. The readings and the measurement.
        tp = float(k - 1) * dt
        for a in range(n):
            xq = q[i, a]
            xv = v[i, a]
            if noisy_sensor:
                xq = xq + sq * zs[i, j, 0, a]
                xv = xv + sv * zs[i, j, 1, a]
            for g in range(2):  # `measure._Crossings.update`, one valid sample at a time
                x = xq if g == 0 else xv
                prev = qr[i, a] if g == 0 else vr[i, a]
                band = band_q[i] if g == 0 else band_v[i]
                raw = prev * x < 0.0
                strict = strict_q[i] if g == 0 else strict_v[i]
                if strict:  # `_Crossings.strict`: every sign change; the chunk's last one counts
                    if raw:
                        cnt[i, g, a] += 1
                        chunk_t[i, g, a] = tp + dt * (prev / (prev - x))
                        chunk_seen[i, g, a] = True
                else:  # the Schmitt trigger: an event when the signal leaves the band on the other side
                    if raw:
                        t = tp + dt * (prev / (prev - x))
                        if t > last_raw[i, g, a]:
                            last_raw[i, g, a] = t
                    if abs(x) > band:
                        sign = 1.0 if x > 0.0 else -1.0
                        if side[i, g, a] != 0.0 and sign != side[i, g, a]:
                            cnt[i, g, a] += 1
                            if last_raw[i, g, a] > last_ev[i, g, a]:
                                last_ev[i, g, a] = last_raw[i, g, a]
                        side[i, g, a] = sign
            ab = abs(xq)
            if ab > amp[i, a]:
                amp[i, a] = ab
            qr[i, a] = xq
            vr[i, a] = xv
            if record:
                traj_q[i, k, a] = xq
                traj_v[i, k, a] = xv
        to_flush -= 1
        if to_flush == 0 or k == steps:
            to_flush = chunk
            for g in range(2):  # the end of a measurement chunk: its last crossing joins the maximum
                for a in range(n):
                    if chunk_seen[i, g, a]:
                        if chunk_t[i, g, a] > last_ev[i, g, a]:
                            last_ev[i, g, a] = chunk_t[i, g, a]
                        chunk_seen[i, g, a] = False


@numba.njit(cache=True)
def _advance_serial(  # type: ignore[no-untyped-def]  # numba kernel
    first,
    rows,
    steps,
    chunk,
    q,
    v,
    qr,
    vr,
    gphi,
    coup,
    tg,
    th_true,
    jd,
    pending,
    h,
    damping,
    limit,
    window,
    sq,
    sv,
    tn,
    zs,
    zt,
    fall_step,
    cnt,
    side,
    last_raw,
    last_ev,
    chunk_t,
    chunk_seen,
    band_q,
    band_v,
    strict_q,
    strict_v,
    amp,
    record,
    traj_q,
    traj_v,
):
    """Every live simulation by `rows` steps, one after another (one thread)."""
    for i in range(q.shape[0]):
        if fall_step[i] == 0:
            _simulate(
                i,
                first,
                rows,
                steps,
                chunk,
                q,
                v,
                qr,
                vr,
                gphi,
                coup,
                tg,
                th_true,
                jd,
                pending,
                h,
                damping,
                limit,
                window,
                sq,
                sv,
                tn,
                zs,
                zt,
                fall_step,
                cnt,
                side,
                last_raw,
                last_ev,
                chunk_t,
                chunk_seen,
                band_q,
                band_v,
                strict_q,
                strict_v,
                amp,
                record,
                traj_q,
                traj_v,
            )


@numba.njit(cache=True, parallel=True)
def _advance_parallel(  # type: ignore[no-untyped-def]  # numba kernel
    first,
    rows,
    steps,
    chunk,
    q,
    v,
    qr,
    vr,
    gphi,
    coup,
    tg,
    th_true,
    jd,
    pending,
    h,
    damping,
    limit,
    window,
    sq,
    sv,
    tn,
    zs,
    zt,
    fall_step,
    cnt,
    side,
    last_raw,
    last_ev,
    chunk_t,
    chunk_seen,
    band_q,
    band_v,
    strict_q,
    strict_v,
    amp,
    record,
    traj_q,
    traj_v,
):
    """Every live simulation by `rows` steps, spread over numba's threads."""
    for i in numba.prange(q.shape[0]):
        if fall_step[i] == 0:
            _simulate(
                i,
                first,
                rows,
                steps,
                chunk,
                q,
                v,
                qr,
                vr,
                gphi,
                coup,
                tg,
                th_true,
                jd,
                pending,
                h,
                damping,
                limit,
                window,
                sq,
                sv,
                tn,
                zs,
                zt,
                fall_step,
                cnt,
                side,
                last_raw,
                last_ev,
                chunk_t,
                chunk_seen,
                band_q,
                band_v,
                strict_q,
                strict_v,
                amp,
                record,
                traj_q,
                traj_v,
            )


def _draw(rngs: list, rows: int, shape: tuple[int, ...], alive: np.ndarray) -> np.ndarray:
    """(N, rows, *shape) standard normals: simulation i's next draws from its own stream (live ones only).

    The same numbers `osc_env.plant.protocol.NoiseStreams.draw` takes from the same streams.
    """
    out = np.zeros((len(rngs), rows, *shape))
    for i in np.flatnonzero(alive):
        out[i] = rngs[i].standard_normal((rows, *shape))
    return out


def run_batch(
    exp: Experiment,
    factors: np.ndarray,
    *,
    pushes: np.ndarray | None = None,
    seeds: Sequence[int | None] | np.ndarray | None = None,
    record: bool = False,
    nthread: int | None = None,
) -> list[ExperimentResult]:
    """Run N experiments of `exp` on the compiled engine; the interface of `Experiment.run_batch`.

    Args:
        exp: the experiment (its robot, config and default push); its config
            must pass `config.check_compiled`.
        factors: (N, 2n - 1) one factor vector per experiment.
        pushes: (N, n), (n,) or None (the default push).
        seeds: (N,) noise seeds (required when noise is on).
        record: keep the (steps_run + 1, n) readings in each result.
        nthread: threads; None for all CPUs from `PARALLEL_FROM` simulations
            up and one below; 0 for all CPUs.

    Returns:
        N results, equal to `Experiment.run_batch`'s up to the closed form's
        round-off (see the module docstring).
    """
    cfg, n = exp.config, exp.n
    check_compiled(cfg)
    f_all, p_all, seed_list = exp.check_batch(factors, pushes, seeds, nthread, record)
    count = f_all.shape[0]

    steps = cfg.steps
    chunk = min(CHUNK, steps)
    lumped = exp.lumped
    gphi, coupling = scaled_terms(lumped, f_all)
    gphi = np.ascontiguousarray(gphi.T)  # (N, n)
    coup = np.ascontiguousarray(coupling.transpose(2, 0, 1))  # (N, n, n)
    tg = lumped.g * lumped.phi
    th_true = np.ascontiguousarray(lumped.coupling)
    jd = np.ascontiguousarray(lumped.diag)

    q = np.zeros((count, n))
    v = np.ascontiguousarray(p_all, dtype=float).copy()
    sq, sv = cfg.angle_noise, cfg.rate_noise
    alive = np.ones(count, dtype=bool)
    sensor = [np.random.default_rng(s) for s in seed_list] if cfg.sensor_noisy else None
    torque = [np.random.default_rng([int(s or 0), 1]) for s in seed_list] if cfg.torque_noise > 0 else None
    qr, vr = q.copy(), v.copy()
    if sensor is not None:  # reading 0
        z0 = _draw(sensor, 1, (2, n), alive)[:, 0]
        qr = qr + sq * z0[:, 0]
        vr = vr + sv * z0[:, 1]
    # The measurement's bands, per experiment: the noise band or the motion floor the push sets
    # (`ExperimentConfig.bands`, what `cfg.meter` gives the MuJoCo engine's `Meter`).
    bq, bv = cfg.bands(p_all.T)
    band_q, band_v = np.ascontiguousarray(bq[0]), np.ascontiguousarray(bv[0])  # (N,)
    # A `Meter` counts every sign change (its strict path) when all of its bands are zero. The MuJoCo
    # engine measures a batch of `MIN_BATCH` or more in one Meter and a smaller one experiment by
    # experiment (`Experiment.run`, a Meter each), so the same rule decides here.
    if count < MIN_BATCH:
        strict_q, strict_v = band_q == 0.0, band_v == 0.0
    else:
        strict_q = np.full(count, not band_q.any())
        strict_v = np.full(count, not band_v.any())
    # Meter state per (sim, signal q/v, joint), as `measure._Crossings` starts it.
    start = np.stack([qr, vr], axis=1)
    bands = np.stack([band_q, band_v], axis=1)[:, :, None]
    side = np.where(np.abs(start) > bands, np.sign(start), 0.0)
    cnt = np.zeros((count, 2, n), dtype=np.int64)
    last_raw = np.zeros((count, 2, n))
    last_ev = np.zeros((count, 2, n))
    chunk_t = np.zeros((count, 2, n))
    chunk_seen = np.zeros((count, 2, n), dtype=np.bool_)
    amp = np.zeros((count, n))
    traj_q = traj_v = np.zeros((1, 1, n))
    if record:
        traj_q = np.zeros((count, steps + 1, n))
        traj_v = np.zeros((count, steps + 1, n))
        traj_q[:, 0], traj_v[:, 0] = qr, vr
    pending = np.zeros((count, cfg.delay, n))
    fall_step = np.zeros(count, dtype=np.int64)
    limit = math.inf if cfg.torque_limit is None else float(cfg.torque_limit)
    none_s = np.zeros((count, 0, 2, n))
    none_t = np.zeros((count, 0, n))

    parallel = count >= PARALLEL_FROM if nthread is None else nthread != 1
    advance = _advance_parallel if parallel else _advance_serial
    previous = numba.get_num_threads()
    if parallel and nthread:
        numba.set_num_threads(min(int(nthread), numba.config.NUMBA_NUM_THREADS))  # type: ignore[attr-defined]
    try:
        # Without noise the whole horizon is one call; with noise, one call per drawn chunk.
        span = chunk if (sensor is not None or torque is not None) else steps
        first = 1
        while first <= steps:
            rows = min(span, steps - first + 1)
            alive = fall_step == 0
            if not alive.any():
                break
            zs = none_s if sensor is None else _draw(sensor, rows, (2, n), alive)
            zt = none_t if torque is None else _draw(torque, rows, (n,), alive)
            advance(
                first,
                rows,
                steps,
                chunk,
                q,
                v,
                qr,
                vr,
                gphi,
                coup,
                tg,
                th_true,
                jd,
                pending,
                exp.model.opt.timestep,
                cfg.damping,
                limit,
                cfg.fall_window,
                sq,
                sv,
                cfg.torque_noise,
                zs,
                zt,
                fall_step,
                cnt,
                side,
                last_raw,
                last_ev,
                chunk_t,
                chunk_seen,
                band_q,
                band_v,
                strict_q,
                strict_v,
                amp,
                record,
                traj_q,
                traj_v,
            )
            first += rows
    finally:
        numba.set_num_threads(previous)

    # `Meter.results`, on (N, n) arrays.
    events = cnt[:, 0] + cnt[:, 1]
    last = np.maximum(last_ev[:, 0], last_ev[:, 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        freq = np.where(events > 0, np.pi * events / (2.0 * last), 0.0)
    measured = (cnt[:, 0] / 2.0, freq, cnt[:, 0] < 2, amp)
    traj = (traj_q, traj_v) if record else (None, None)
    return make_results(measured, f_all, p_all, fall_step, steps, *traj)


def run(
    exp: Experiment,
    factors: Sequence[float] | np.ndarray,
    *,
    push: Sequence[float] | np.ndarray | None = None,
    seed: int | None = None,
    record: bool = False,
) -> ExperimentResult:
    """One experiment on the compiled engine (one thread); the interface of `Experiment.run`."""
    f = check_factors(factors, exp.n)
    p = exp.push if push is None else exp.check_push(push)
    seeds = None if seed is None else [seed]
    return run_batch(exp, f[None], pushes=p[None], seeds=seeds, record=record, nthread=1)[0]

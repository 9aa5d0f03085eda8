"""The batched engine: N experiments on one plant, stepped by `mujoco.batch.Batch`.

Each step computes the compensation of every live simulation in one pass of
the shared kernel over numpy columns (the same operations, in the same order,
as the single path's Python floats), writes the controls and steps only the
live simulations. A simulation that falls is dropped from the live set: it is
never stepped or compensated again, so it costs nothing and never turns NaN.
Samples go through a fixed-size chunk buffer into `Meter`, so memory does not
grow with the horizon unless trajectories are asked for.
"""

from __future__ import annotations

import numpy as np
from mujoco.batch import Batch

from osc_env.dynamics import check_factors, kernel_columns, n_factors, scaled_terms
from osc_env.experiment import Experiment, ExperimentResult, make_result
from osc_env.measure import Meter

CHUNK = 256  # steps per measurement chunk: (N, CHUNK, n) buffers


def check_batch_factors(factors: np.ndarray, n: int) -> np.ndarray:
    """A batch of factor vectors as a finite (N, 2n - 1) array, or a ValueError."""
    f = np.asarray(factors, dtype=float)
    if f.ndim != 2 or f.shape[0] < 1:
        raise ValueError(f"factors must have shape (N, {n_factors(n)}) with N >= 1, got shape {f.shape}")
    for row in f:
        check_factors(row, n)
    return f


def cumulative(rows: np.ndarray) -> np.ndarray:
    """Running sum down the joints, (n, N): relative to absolute angles.

    Row by row, in the order the single path adds its floats.
    """
    out = rows.copy()
    for a in range(1, len(out)):
        out[a] += out[a - 1]
    return out


def run_batch(
    exp: Experiment,
    factors: np.ndarray,
    *,
    pushes: np.ndarray | None = None,
    record: bool = False,
    nthread: int | None = None,
) -> list[ExperimentResult]:
    """Run N experiments of `exp` at once; see `Experiment.run_batch`."""
    n, cfg = exp.n, exp.config
    f_all = check_batch_factors(factors, n)
    count = f_all.shape[0]
    if pushes is None:
        p_all = np.tile(exp.push, (count, 1))
    else:
        p_arr = np.asarray(pushes, dtype=float)
        if p_arr.ndim == 1:
            p_arr = np.tile(exp.check_push(p_arr), (count, 1))
        if p_arr.shape != (count, n):
            raise ValueError(f"pushes must have shape ({count}, {n}) or ({n},), got shape {p_arr.shape}")
        p_all = np.array([exp.check_push(row) for row in p_arr])
    if nthread is not None and (isinstance(nthread, bool) or not isinstance(nthread, (int, np.integer)) or nthread < 0):
        raise ValueError(f"nthread must be a non-negative integer or None, got {nthread!r}")

    batch = Batch(exp.model, nsim=count, nthread=0 if nthread is None else int(nthread))
    qpos, qvel, ctrl = batch.bind("qpos"), batch.bind("qvel"), batch.bind("ctrl")
    batch.reset()
    qvel[:] = p_all

    steps, window = cfg.steps, cfg.fall_window
    chunk = min(CHUNK, steps)
    # Chunk buffers laid out (step, joint, sim) so each step writes contiguous rows.
    buf_q = np.zeros((chunk, n, count))
    buf_v = np.zeros((chunk, n, count))
    valid = np.zeros((chunk, count), dtype=bool)
    meter = Meter(np.zeros((count, n)), p_all, cfg.timestep)
    traj_q = traj_v = None
    if record:
        traj_q = np.zeros((count, steps + 1, n))
        traj_v = np.zeros((count, steps + 1, n))
        traj_v[:, 0] = p_all
    fall_step = np.zeros(count, dtype=np.int64)  # 0: still standing

    alive = np.arange(count)
    gphi, coupling = scaled_terms(exp.lumped, f_all)
    q_t = np.zeros((n, count))  # live state as (n, live) rows
    v_t = np.ascontiguousarray(p_all.T)
    theta = cumulative(q_t)
    rate = cumulative(v_t)
    first = 1
    everyone = True  # no simulation has fallen yet: whole-array writes, no index lists
    for k in range(1, steps + 1):
        tau = kernel_columns(np.sin(theta), np.cos(theta), rate * rate, gphi, coupling)
        if everyone:
            ctrl[:] = tau.T
            batch.step()
            q_t = np.array(qpos.T)
            v_t = np.array(qvel.T)
        else:
            ctrl[alive] = tau.T
            batch.step(ids=alive)
            q_t = np.array(qpos[alive].T)
            v_t = np.array(qvel[alive].T)
        theta = cumulative(q_t)
        rate = cumulative(v_t)
        # Same rule as the single path: an absolute angle outside the window
        # (NaN included) or non-finite rates.
        down = ~(np.abs(theta) <= window).all(axis=0) | ~np.isfinite(v_t.sum(axis=0))
        j = k - first
        if everyone:
            buf_q[j] = q_t
            buf_v[j] = v_t
            valid[j] = ~down
        else:
            buf_q[j][:, alive] = q_t
            buf_v[j][:, alive] = v_t
            valid[j, alive] = ~down
        if down.any():
            fall_step[alive[down]] = k
            keep = ~down
            alive = alive[keep]
            everyone = False
            gphi, coupling = gphi[:, keep], coupling[:, :, keep]
            q_t, v_t, theta, rate = q_t[:, keep], v_t[:, keep], theta[:, keep], rate[:, keep]
        if j == chunk - 1 or k == steps or len(alive) == 0:
            width = j + 1
            chunk_q = buf_q[:width].transpose(2, 0, 1)  # (sim, step, joint)
            chunk_v = buf_v[:width].transpose(2, 0, 1)
            ok = valid[:width].T
            meter.update(chunk_q, chunk_v, first, ok)
            if record:
                traj_q[:, first : k + 1] = np.where(ok[:, :, None], chunk_q, 0.0)
                traj_v[:, first : k + 1] = np.where(ok[:, :, None], chunk_v, 0.0)
            valid[:] = False
            first = k + 1
        if len(alive) == 0:
            break

    measured = meter.results()
    out = []
    for i in range(count):
        fs = int(fall_step[i]) or None
        last = steps if fs is None else fs - 1
        tq = traj_q[i, : last + 1].copy() if record else None
        tv = traj_v[i, : last + 1].copy() if record else None
        out.append(make_result(measured, i, f_all[i], p_all[i], fs, steps, tq, tv))
    return out

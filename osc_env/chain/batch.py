"""The batched engine: N experiments on one plant, stepped by `mujoco.batch.Batch`.

Each step computes the compensation of every live simulation in one pass of
`kernel_columns` over (joint, sim) arrays (the same floating-point operations,
in the same order, as the single path's Python floats), writes the controls
and steps only the live simulations. A simulation that falls is dropped from
the live set: it is never stepped or compensated again, so it costs nothing
and never turns NaN. Samples go through a fixed-size chunk buffer into
`Meter`, so memory does not grow with the horizon unless trajectories are
asked for. Sensor noise is drawn per simulation from its own seeded stream,
chunk by chunk, which yields exactly the numbers the single path draws at once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from mujoco.batch import Batch

from osc_env.chain.dynamics import kernel_columns, scaled_terms
from osc_env.plant.protocol import CHUNK, batch_threads, sensor_streams, torque_streams
from osc_env.plant.result import ExperimentResult, make_results, quiet_mujoco

if TYPE_CHECKING:
    from osc_env.chain.experiment import Experiment

MIN_BATCH = 5  # smaller batches run one by one (same bits; Batch's per-step overhead costs more)
#: A chain's fall reasons by code (0: stood), the same in every engine: "window", an absolute link angle
#: left the fall window; "nonfinite", a non-finite rate or a MuJoCo warning (a value NaN or beyond 1e10,
#: which MuJoCo answers by resetting the state), which wins when both hold at the same step.
FALL_REASONS = (None, "window", "nonfinite")
WINDOW, NONFINITE = 1, 2


def cumulative(rows: np.ndarray) -> np.ndarray:
    """Running sum down the joints, (n, N): relative to absolute angles.

    Row by row, in the order the single path adds its floats.
    """
    out = rows.copy()
    for a in range(1, len(out)):
        out[a] += out[a - 1]
    return out


def drift(pushes: np.ndarray, timestep: float, window: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Where each push's own drift leaves the fall window: the perfectly compensated chain turns its absolute link
    angles at the push's absolute rates S = cumsum(push) (N, n), theta = S k dt, and leaves the window at the
    first step k with max |S| k dt > window (`exits` (N,) float, steps + 1 when never within the horizon).

    From that step on, every engine holds a state outside the window standing if it is inside once the drift
    (k dt) S is taken off it: the drift of a perfectly compensated chain is not a fall (docs/method.md section 6).
    """
    speeds = np.cumsum(pushes, axis=1)
    top = np.max(np.abs(speeds), axis=1)
    with np.errstate(divide="ignore"):
        k = np.floor(window / (timestep * top)) + 1.0
    return np.where(top > 0, np.minimum(k, steps + 1.0), steps + 1.0), speeds


def run_checked(
    exp: Experiment,
    f_all: np.ndarray,
    p_all: np.ndarray,
    seed_list: list[int | None],
    record: bool,
    nthread: int | None,
    *,
    min_batch: int = MIN_BATCH,
) -> list[ExperimentResult]:
    """Run N experiments of `exp` at once on inputs `Experiment.check_batch` has checked (`Experiment.run_batch`).

    Fewer than `min_batch` experiments run one by one through `Experiment.run_one`,
    which gives the same results to the bit: MuJoCo's `Batch` pays a fixed
    cost per step (the Python round trip and, with threads, the hand-off to
    the pool) that only many simulations amortise. The threads are
    `osc_env.plant.protocol.batch_threads`'s.
    """
    n, cfg = exp.n, exp.config
    count = f_all.shape[0]
    if count < min_batch:
        return [exp.run_one(f, p, s, record) for f, p, s in zip(f_all, p_all, seed_list, strict=True)]

    batch = Batch(exp.model, nsim=count, nthread=batch_threads(nthread, count))
    qpos, qvel, ctrl = batch.bind("qpos"), batch.bind("qvel"), batch.bind("ctrl")
    batch.reset()
    qvel[:] = p_all

    steps, window = cfg.steps, cfg.fall_window
    h = exp.model.opt.timestep
    exits, speeds = drift(p_all, h, window, steps)
    first_exit = float(exits.min())
    sq, sv = cfg.angle_noise, cfg.rate_noise
    noise = sensor_streams(cfg, seed_list, n)
    torque_noise = torque_streams(cfg, seed_list, n)
    chunk = min(CHUNK, steps)
    # Chunk buffers laid out (step, joint, sim) so each step writes contiguous rows.
    buf_q = np.zeros((chunk, n, count))
    buf_v = np.zeros((chunk, n, count))
    valid = np.zeros((chunk, count), dtype=bool)
    fall_step = np.zeros(count, dtype=np.int64)  # 0: still standing
    reason = np.zeros(count, dtype=np.int64)  # its code in FALL_REASONS
    alive = np.arange(count)

    # Reading 0: the state at t = 0 as the sensors see it.
    q_t = np.zeros((n, count))
    v_t = np.ascontiguousarray(p_all.T)
    if noise is not None:
        z0 = noise.draw(1, alive)[0]
        q_t = q_t + sq * z0[0]
        v_t = v_t + sv * z0[1]
    meter = cfg.meter(q_t, v_t, p_all.T, process=exp.process_noise(f_all))
    traj_q: np.ndarray | None = None
    traj_v: np.ndarray | None = None
    if record:
        traj_q = np.zeros((count, steps + 1, n))
        traj_v = np.zeros((count, steps + 1, n))
        traj_q[:, 0], traj_v[:, 0] = q_t.T, v_t.T

    gphi, coupling = scaled_terms(exp.lumped, f_all)
    pending = np.zeros((cfg.delay, n, count))  # torques waiting out the control delay
    slot = 0
    theta = cumulative(q_t)
    rate = cumulative(v_t)
    first = 1
    z = zt = None
    everyone = True  # no simulation has fallen yet: whole-array writes, no index lists
    with quiet_mujoco() as warned:
        for k in range(1, steps + 1):
            j = k - first
            if j == 0:
                rows = min(chunk, steps - first + 1)
                if noise is not None:
                    z = noise.draw(rows, alive)
                if torque_noise is not None:
                    zt = cfg.torque_noise * torque_noise.draw(rows, alive)
            tau = kernel_columns(np.sin(theta), np.cos(theta), rate * rate, gphi, coupling)
            if cfg.delay:
                tau, pending[slot] = pending[slot].copy(), tau
                slot = (slot + 1) % cfg.delay
            if zt is not None:
                tau = tau + (zt[j] if everyone else zt[j][:, alive])
            n_warned = len(warned)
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
            # Same rule as the single path, on the true state: an absolute
            # angle outside the window (NaN included), non-finite rates, or a
            # MuJoCo warning (a diverging simulation).
            theta = cumulative(q_t)
            bad = ~np.isfinite(v_t.sum(axis=0))
            if len(warned) > n_warned:
                bad |= batch.warning[alive, :, 1].any(axis=1)
            out = ~(np.abs(theta) <= window).all(axis=0)
            if k >= first_exit and out.any():  # past a push's own drift out of the window: take the drift off
                late = (k >= exits[alive]) & (np.abs(theta - (k * h) * speeds[alive].T) <= window).all(axis=0)
                out &= ~late
            down = out | bad
            if z is not None:  # the controller and the meter see the readings
                live_z = z[j] if everyone else z[j][..., alive]
                q_t = q_t + sq * live_z[0]
                v_t = v_t + sv * live_z[1]
                theta = cumulative(q_t)
            rate = cumulative(v_t)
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
                reason[alive[down]] = np.where(bad[down], NONFINITE, WINDOW)
                keep = ~down
                alive = alive[keep]
                everyone = False
                gphi, coupling, pending = gphi[:, keep], coupling[:, :, keep], pending[:, :, keep]
                q_t, v_t, theta, rate = q_t[:, keep], v_t[:, keep], theta[:, keep], rate[:, keep]
            if j == chunk - 1 or k == steps or len(alive) == 0:
                width = j + 1
                meter.update(buf_q[:width], buf_v[:width], first, valid[:width])
                if traj_q is not None and traj_v is not None:  # recording: trajectories are (sim, step, joint)
                    ok = valid[:width].T[:, :, None]
                    traj_q[:, first : k + 1] = np.where(ok, buf_q[:width].transpose(2, 0, 1), 0.0)
                    traj_v[:, first : k + 1] = np.where(ok, buf_v[:width].transpose(2, 0, 1), 0.0)
                valid[:] = False
                first = k + 1
            if len(alive) == 0:
                break

    reasons = [FALL_REASONS[c] for c in reason]
    return make_results(meter.results(), f_all, p_all, fall_step, steps, traj_q, traj_v, reasons=reasons)

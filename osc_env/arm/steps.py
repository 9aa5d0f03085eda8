"""One step's bookkeeping of the arm experiment, compiled: the fall rule (energy, joint stops, non-finite) and
the measurement buffers (docs/method.md section 10).

A fall has one reason (`FALL_REASONS`, codes 1..3):

- "energy": the moving bodies lost more potential energy than tipping as a
  whole by the fall window (`osc_env.arm.experiment`);
- "limit": a joint reached an active joint stop (q below its range's low end
  plus the joint's margin, or above the high end minus it, where MuJoCo's
  limit constraint engages). An arm held by a stop is not standing on its
  own: its "oscillation" is the bounce between stop and gravity (one arm
  with a body at 0.97 read 14.4 rad/s lying on three stops);
- "nonfinite": a non-finite rate, or a MuJoCo warning (a value beyond 1e10).

When several hold at the same step the later one in this list wins.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import njit

#: Fall reasons by code (0: stood).
FALL_REASONS = (None, "energy", "limit", "nonfinite")


def stops(model: mujoco.MjModel, active: bool) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) (n,) where each joint's limit constraint engages; -inf/inf for unlimited joints or when limits are
    off."""
    n = model.njnt
    if not active:
        return np.full(n, -np.inf), np.full(n, np.inf)
    limited = model.jnt_limited.astype(bool)
    lo = np.where(limited, model.jnt_range[:, 0] + model.jnt_margin, -np.inf)
    hi = np.where(limited, model.jnt_range[:, 1] - model.jnt_margin, np.inf)
    return lo, hi


@njit(cache=True)
def gather_heights(
    xipos: np.ndarray, body_ids: np.ndarray, alive: np.ndarray, z: np.ndarray
) -> None:  # pragma: no cover (compiled)
    """z[r, b] = xipos[alive[r], body_ids[b], 2]: xipos (N, nbody, 3), alive (na,) -> the first na rows of z (N, n)."""
    for r in range(alive.shape[0]):
        for b in range(body_ids.shape[0]):
            z[r, b] = xipos[alive[r], body_ids[b], 2]


@njit(cache=True)
def bookkeep(
    k: int,
    j: int,
    read_q: np.ndarray,
    read_v: np.ndarray,
    qpos: np.ndarray,
    qvel: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    q_star: np.ndarray,
    height: np.ndarray,
    threshold: float,
    warned: np.ndarray,
    alive: np.ndarray,
    buf_v: np.ndarray,
    valid: np.ndarray,
    amplitude: np.ndarray,
    fall_step: np.ndarray,
    reason: np.ndarray,
    record: bool,
    traj_q: np.ndarray,
    traj_v: np.ndarray,
) -> int:  # pragma: no cover (compiled)
    """One step's bookkeeping for the live simulations `alive` (na,); returns how many still stand.

    The fall rule on the true state (height (na,) below `threshold`, a true
    angle `qpos` (N, n) beyond a stop `lo`, `hi` (n,), a non-finite true rate
    `qvel`, or `warned` (na,) by MuJoCo), its reason's code into `reason`
    (N,) (`FALL_REASONS`); from the
    readings (read_q, read_v (N, n): the state, plus noise when it is on) the
    chunk buffers' row `j` (buf_v (chunk, n, N), valid (chunk, N)), the
    running amplitude (N, n), the trajectories' row `k` (N, steps + 1, n) if
    `record`; and `fall_step` (N,); `alive` is compacted in place (order
    kept). The same operations, element by element, as numpy's
    `read_q - q_star`, `np.maximum` (NaN propagates) and `np.where` (fallen
    rows 0). The
    finiteness test sums each row left to right, numpy's order for n < 8; for
    longer chains a sum could overflow in one order and not the other only
    for rates near 1e307, far above MuJoCo's 1e10 warning level, whose
    simulations are flagged down through `warned`.
    """
    n = q_star.shape[0]
    kept = 0
    for r in range(alive.shape[0]):
        i = alive[r]
        s = 0.0
        for c in range(n):
            s += qvel[i, c]
        code = 0 if height[r] >= threshold else 1
        for c in range(n):
            if qpos[i, c] < lo[c] or qpos[i, c] > hi[c]:
                code = 2
        if not np.isfinite(s) or warned[r]:
            code = 3
        down = code > 0
        valid[j, i] = not down
        for c in range(n):
            v = read_v[i, c]
            q = read_q[i, c] - q_star[c]
            buf_v[j, c, i] = v
            a = 0.0 if down else abs(q)
            old = amplitude[i, c]
            amplitude[i, c] = old if (old >= a or old != old) else a
            if record:
                traj_q[i, k, c] = 0.0 if down else q
                traj_v[i, k, c] = 0.0 if down else v
        if down:
            fall_step[i] = k
            reason[i] = code
        else:
            alive[kept] = i
            kept += 1
    return kept

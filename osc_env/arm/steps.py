"""One step's bookkeeping of the arm experiment, compiled: the fall rule (energy, joint stops, non-finite) and
the measurement buffers (docs/method.md section 10).

A fall has one reason (`FALL_REASONS`, codes 1..3):

- "energy": the moving bodies lost more potential energy than tipping as a
  whole by the fall window (`osc_env.arm.experiment`), or
  (`FallRule`) one body the pivot carries fell lower than tipping the arm
  rigidly by the window could take it;
- "limit": a joint reached an active joint stop (q below its range's low end
  plus the joint's margin, or above the high end minus it, where MuJoCo's
  limit constraint engages). An arm held by a stop is not standing on its
  own: its "oscillation" is the bounce between stop and gravity (one arm
  with a body at 0.97 read 14.4 rad/s lying on three stops);
- "nonfinite": a non-finite rate, or a MuJoCo warning (a value beyond 1e10).

When several hold at the same step the later one in this list wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from numba import njit

from osc_env.plant.measure import RateMeter, rate_band

#: Fall reasons by code (0: stood).
FALL_REASONS = (None, "energy", "limit", "nonfinite")
#: A joint whose |q - q*| never exceeds this (rad) did not move measurably: frequency 0, no periods.
STILL = 1e-9
#: How much further than the fall window (rad) one body may tip on its own (`FallRule`; docs/method.md section 10).
BODY_MARGIN = math.pi / 6


@dataclass(frozen=True)
class FallRule:
    """The arm's energy fall rule at one upright pose (docs/method.md section 10, the fall rule).

    The whole arm: the moving bodies' sum_b m_b z_b below `threshold`, their
    value at q* less (1 - cos window) times the lever sum_b m_b max(z_b - z_p,
    0) about the pivot's anchor height z_p. Each body the pivot carries
    (`bodies`, chain order), on its own: its COM height above the pivot's
    anchor below `floor`, its value at q* less (1 - cos(window +
    `BODY_MARGIN`)) times its COM's distance from the anchor (a body on the
    vertical above the pivot: tipped by 30 degrees more than the window).
    Bodies closer to the anchor than 1e-6 of the farthest are left to the
    whole-arm rule (round-off would decide them). On a planar arm (the pivot
    and every later joint turn about one horizontal direction, the chain
    env's case) each link is also held to the planar chain's own rule
    (`links`): its COM, from its own joint's anchor, below `link_floor`, its
    value at q* less (1 - cos window) times its distance from that anchor
    (a straight link: turned past the window from its upright direction).

    Attributes:
        masses: (n,) the moving bodies' masses (kg), chain order.
        threshold: kg m, the whole-arm bound.
        bodies: (c,) int64, the checked bodies' indices in chain order.
        floor: (c,) m, each one's lowest COM height above the pivot's anchor.
        pivot: the pivot joint.
        links: (l,) int64, on a planar arm the links checked on their own joints (empty otherwise).
        link_floor: (l,) m, each one's lowest COM height above its joint's anchor.
    """

    masses: np.ndarray
    threshold: float
    bodies: np.ndarray
    floor: np.ndarray
    pivot: int
    links: np.ndarray
    link_floor: np.ndarray

    @classmethod
    def at_pose(
        cls, model: mujoco.MjModel, body_ids: np.ndarray, qpos: np.ndarray, pivot: int, window: float
    ) -> FallRule:
        """The rule of the arm `model` (bodies `body_ids`, body k carrying joint k) at its upright pose `qpos`."""
        d = mujoco.MjData(model)
        d.qpos[:] = qpos
        mujoco.mj_kinematics(model, d)
        masses = np.array(model.body_mass[body_ids])
        z = np.array(d.xipos[body_ids, 2])
        lever = float(masses @ np.maximum(z - d.xanchor[pivot, 2], 0.0))
        r = d.xipos[body_ids] - d.xanchor[pivot]
        reach = np.linalg.norm(r, axis=1)
        reach[:pivot] = 0.0  # bodies before the pivot: it does not carry them
        bodies = np.flatnonzero(reach > 1e-6 * reach.max()).astype(np.int64)
        tip = 1.0 - math.cos(min(window + BODY_MARGIN, math.pi))
        scale = 1.0 - math.cos(window)
        threshold = float(masses @ z) - scale * lever
        # A planar arm (the pivot and every joint after it turn about one horizontal direction): each link on its
        # own joint, the planar chain's rule (its COM from its joint's anchor tipped past the window).
        n = len(body_ids)
        axes = np.array(d.xaxis[pivot:n])
        planar = bool(np.all(np.abs(np.cross(axes, axes[0])) <= 1e-9) and abs(axes[0, 2]) <= 1e-9)
        own = d.xipos[body_ids] - d.xanchor[:n]
        size = np.linalg.norm(own, axis=1)
        size[:pivot] = 0.0
        links = np.flatnonzero(size > 1e-6 * size.max()).astype(np.int64) if planar else np.zeros(0, dtype=np.int64)
        link_floor = own[links, 2] - scale * size[links]
        return cls(masses, threshold, bodies, r[bodies, 2] - tip * reach[bodies], pivot, links, link_floor)

    def fallen(self, xipos: np.ndarray, xanchor: np.ndarray) -> bool:
        """Whether one state, the moving bodies' COMs `xipos` (n, 3) in chain order and the joints' anchors
        `xanchor` (n, 3), has fallen."""
        z = xipos[:, 2]
        up = float(self.masses @ z) >= self.threshold
        up = up and bool(np.all(z[self.bodies] - xanchor[self.pivot, 2] >= self.floor))
        return not (up and bool(np.all(z[self.links] - xanchor[self.links, 2] >= self.link_floor)))


@njit(cache=True)
def tipped(
    xipos: np.ndarray,
    xanchor: np.ndarray,
    body_ids: np.ndarray,
    alive: np.ndarray,
    bodies: np.ndarray,
    floor: np.ndarray,
    pivot: int,
    links: np.ndarray,
    link_floor: np.ndarray,
    height: np.ndarray,
    threshold: float,
    out: np.ndarray,
) -> None:  # pragma: no cover (compiled)
    """out[r] = whether simulation alive[r] fell by `FallRule`'s energy rule: the whole arm's `height[r]` (na,)
    below `threshold`, one of `bodies` (c,) tipped, its COM height above the pivot's anchor below floor[c], or
    one of `links` tipped on its own joint, its COM above that joint's anchor below link_floor (NaN: fallen);
    xipos (N, nbody, 3), xanchor (N, njnt, 3)."""
    for r in range(alive.shape[0]):
        i = alive[r]
        down = not height[r] >= threshold
        zp = xanchor[i, pivot, 2]
        for c in range(bodies.shape[0]):
            if not xipos[i, body_ids[bodies[c]], 2] - zp >= floor[c]:
                down = True
        for c in range(links.shape[0]):
            b = links[c]
            if not xipos[i, body_ids[b], 2] - xanchor[i, b, 2] >= link_floor[c]:
                down = True
        out[r] = down


def drift_exit(
    rule: FallRule,
    model: mujoco.MjModel,
    body_ids: np.ndarray,
    q_star: np.ndarray,
    push: np.ndarray,
    timestep: float,
    steps: int,
) -> int:
    """The first step k <= steps at which the drift of the perfectly compensated arm, q* + push k dt (at f = 1
    the acceleration is exactly zero), would be a fall by `rule`; steps + 1 when it stays inside. Found on at most
    512 evenly spaced steps, then by bisection between the last inside and the first outside."""
    d = mujoco.MjData(model)
    n = len(q_star)

    def out(k: int) -> bool:
        d.qpos[:] = q_star + push * (k * timestep)
        mujoco.mj_kinematics(model, d)
        return rule.fallen(d.xipos[body_ids], d.xanchor[:n])

    if not np.any(push):
        return steps + 1
    grid = np.unique(np.linspace(0, steps, min(steps, 512) + 1).round().astype(np.int64))
    lo = 0
    for k in grid[1:]:
        if out(int(k)):
            hi = int(k)
            while hi - lo > 1:
                mid = (lo + hi) // 2
                lo, hi = (lo, mid) if out(mid) else (mid, hi)
            return hi
        lo = int(k)
    return steps + 1


def drift_clears(
    rule: FallRule,
    model: mujoco.MjModel,
    data: mujoco.MjData,
    body_ids: np.ndarray,
    k: int,
    timestep: float,
    qpos: np.ndarray,
    pushes: np.ndarray,
    exits: np.ndarray,
    alive: np.ndarray,
    energy: np.ndarray,
) -> None:
    """Clear `energy[r]` for each live simulation i = alive[r] that `tipped` flagged at step k >= exits[i] (its
    push's own drift is out of the rule by then, `drift_exit`) but whose state less that drift, qpos[i] -
    pushes[i] k dt, `rule` holds standing: the drift of a perfectly compensated arm is not a fall."""
    n = qpos.shape[1]
    for r in np.flatnonzero(energy[: len(alive)]):
        i = alive[r]
        if k >= exits[i]:
            data.qpos[:] = qpos[i] - pushes[i] * (k * timestep)
            mujoco.mj_kinematics(model, data)
            if not rule.fallen(data.xipos[body_ids], data.xanchor[:n]):
                energy[r] = False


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
    energy: np.ndarray,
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

    The fall rule on the true state (`energy` (na,) set: `tipped` and
    `drift_clears`, a true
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
        code = 1 if energy[r] else 0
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


def start_measurement(
    exp: Any, f_all: np.ndarray, p_all: np.ndarray, read_q: np.ndarray, read_v: np.ndarray, record: bool
) -> tuple[RateMeter, np.ndarray, np.ndarray]:
    """The meter and record buffers of a batch, as both arm engines start them from the first readings.

    The meter reads the rates, which oscillate about zero wherever the
    centre of q lies (`RateMeter`). Their band: the motion floor from the
    push, or the reading noise and the rate jitter of noisy torques
    (`rate_band`). The record holds the readings of q - q* and the rates,
    (N, steps + 1, n) each (width 0 without `record`), row 0 filled.

    Args:
        exp: the `osc_env.arm.experiment.ArmExperiment`.
        f_all, p_all: (N, n) the factors and pushes.
        read_q, read_v: (N, n) the first readings.
        record: keep the readings.
    """
    cfg = exp.config
    jitter = exp.arm.rate_jitter(
        f_all, angle_noise=cfg.angle_noise, torque_noise=cfg.torque_noise, timestep=cfg.timestep
    )
    band = rate_band(p_all.T, cfg.timestep, rate_noise=cfg.rate_noise, process=jitter.T, hysteresis=cfg.hysteresis)
    meter = RateMeter(read_v.T.copy(), cfg.timestep, band=band)
    rows = cfg.steps + 1 if record else 0
    traj_q = np.zeros((len(f_all), rows, exp.n))
    traj_v = np.zeros((len(f_all), rows, exp.n))
    if record:
        traj_q[:, 0], traj_v[:, 0] = read_q - exp.arm.pose.qpos, read_v
    return meter, traj_q, traj_v


def step_buffers(count: int, n: int, chunk: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The per-batch buffers `bookkeep` fills, zeroed: the chunk's rates (chunk, n, N), the peak amplitudes (N, n),
    the chunk's valid rows (chunk, N), the fall steps (N,) and reasons (N,)."""
    return (
        np.zeros((chunk, n, count)),
        np.zeros((count, n)),
        np.zeros((chunk, count), dtype=bool),
        np.zeros(count, dtype=np.int64),
        np.zeros(count, dtype=np.int64),
    )

"""How long an arm experiment may run before its unstable modes tip it: the steps of the next experiment, from the
readings of the last one (docs/method.md section 12).

On 3D arms, factors above the truth leave unstable modes, and joints that
gravity does not load can be spun up by the Coriolis mismatch until they
reach a stop, so a design that stands for a while falls before the horizon.
An experiment that ends before the arm has gone far stands, and its rows are
as exact as those of a long one. `next_steps` decides the length from what
the searcher sees of its own last experiment (angle and rate readings),
never from the truth:

- the first experiment runs `probe` steps; after a fall at step F, the next
  runs F // 2;
- after an experiment that stood for T steps, per joint j: its excursion
  e_j (the running maximum of |q_j - q*_j|), its rate r_j (the running
  maximum of |qdot_j|) and the growth rate the rate shows over the record's
  second half, g_j = ln(r_j(T) / r_j(T // 2)) / (T - T // 2), at least 0.
  The rate of an unstable mode grows like exp(g t); a joint drifting at the
  push's rate does not grow at all, and a bounded oscillation hardly. Carried
  on for tau more steps, the excursion would be

      e_j(T) + r_j(T) tau + safety * r_j(T) (exp(g_j tau) - 1 - g_j tau) / g_j

  (the drift at the current rate, plus `safety` times the exponential's
  excess over it). The next experiment ends where the first joint's would
  reach `reach` rad: with the defaults a pure drift may go to 1 rad (the
  default push drifts 0.83 rad over the default horizon, inside the fall
  window), an exponential's excess to 0.2 rad, a factor 5 (1.6 e-folds)
  below it. A record in which a joint went past `reach / safety` while its
  rate grew `GREW` times over the record's second half ends the next where
  such a joint had gone `reach / safety` (`passed`); one already past
  `reach` without such growth (a drift, or a random walk under torque
  noise) is not extended.
- never more than `growth` times the last experiment (the prediction is
  carried from one design to the next), nor more than the plant's steps,
  nor fewer than `min_steps`.

Under sensor noise the running maxima start at the noise level and grow no
faster than the state's, so noise does not shorten an experiment.

Under sensor noise (`sensor_noise`: the readings break MuJoCo's
semi-implicit Euler identity q_{k+1} = q_k + h qdot_{k+1}, which noiseless
readings keep to round-off, 2e-18 rad on the iiwa) the rows carry noise and
every step counts: an experiment after one that stood runs the plant's whole
horizon, and only a fall shortens the next (to F // 2). Shortened noisy
experiments starved the fit (`--noise 1e-4`, budget 30: the 30 experiments
held 12 000 steps instead of 150 000). Torque noise alone keeps the identity
and is not detected by it.
"""

from __future__ import annotations

import math

import numpy as np

#: Excursions below this (rad) are round-off, not motion: they are counted as this much.
FLOOR = 1e-12


#: Readings whose Euler residual |q_{k+1} - q_k - h qdot_{k+1}| exceeds this times (1 + max |q|) carry sensor noise.
EULER_RTOL = 1e-12


def sensor_noise(qpos: np.ndarray, qvel: np.ndarray, timestep: float) -> bool:
    """Whether readings (T + 1, n) break the semi-implicit Euler identity beyond round-off (angle or rate noise)."""
    q, v = np.asarray(qpos, dtype=float), np.asarray(qvel, dtype=float)
    if len(q) < 2:
        return False
    residual = np.abs(np.diff(q, axis=0) - timestep * v[1:])
    return bool(np.max(residual) > EULER_RTOL * (1.0 + np.max(np.abs(q))))


def growth_rate(env: np.ndarray) -> np.ndarray:
    """(n,) per step: ln(E(T) / E(T // 2)) / (T - T // 2) of each column of `env` (T + 1, n), at least 0."""
    steps = len(env) - 1
    half = steps // 2
    return np.maximum(np.log(env[steps] / env[half]) / (steps - half), 0.0)


def predicted(tau: float, angle: float, rate: float, growth: float, safety: float) -> float:
    """The excursion `tau` steps on: `angle` plus the drift `rate` tau plus `safety` times the exponential's excess
    over that drift, rate (exp(growth tau) - 1 - growth tau) / growth (rate per step, growth per step)."""
    x = growth * tau
    if x > 700.0:  # exp(x) beyond a float: further than any reach
        return math.inf
    excess = rate * tau * tau * growth / 2 if x < 1e-6 else rate * (math.expm1(x) - x) / growth
    return angle + rate * tau + safety * excess


#: A joint whose rate grew this many times over a record's second half is growing exponentially: a drift's rate
#: stays, a swing's is bounded, a random walk's under torque noise grows like the square root of time.
GREW = 3.0


def passed(qpos: np.ndarray, qvel: np.ndarray, fall_step: int | None, reach: float, safety: float) -> int | None:
    """What an experiment's readings (T + 1, n) of q - q* and of the rates say of a like design: half its fall step
    if it fell; if a joint went `reach / safety` rad from q* while its rate grew `GREW` times over the record's second
    half, the step at which such a joint had gone `reach / safety`; else None."""
    if fall_step is not None:
        return fall_step // 2
    q = np.abs(np.asarray(qpos, dtype=float))
    v = np.maximum.accumulate(np.maximum(np.abs(np.asarray(qvel, dtype=float)), FLOOR), axis=0)
    far = (q.max(axis=0) >= reach / safety) & (v[-1] >= GREW * v[(len(v) - 1) // 2])
    if not far.any():
        return None
    return int(np.flatnonzero(np.any(q[:, far] >= reach / safety, axis=1))[0])


def next_steps(
    qpos: np.ndarray | None,
    qvel: np.ndarray | None,
    fall_step: int | None,
    *,
    full: int,
    probe: int,
    timestep: float,
    reach: float = 1.0,
    safety: float = 5.0,
    growth: float = 4.0,
    min_steps: int = 10,
) -> int:
    """The steps of the next experiment, from the last one's readings (None before any experiment).

    Args:
        qpos, qvel: (T + 1, n) the last experiment's readings of q - q* and
            of the joint rates up to its end or fall, or None for the first
            experiment.
        fall_step: the step (1-based) at which it fell, or None.
        full: the plant's own steps (the most an experiment may run).
        probe: steps of the first experiment.
        timestep: seconds per step (the rates are per second).
        reach: how far (rad) from q* a joint's predicted excursion may go.
        safety: how many times the exponential part of the prediction counts.
        growth: the most the steps may grow from one experiment to the next.
        min_steps: the fewest steps an experiment runs.
    """
    low = min(min_steps, full)

    def clip(steps: float) -> int:
        return int(min(max(math.floor(steps), low), full))

    if qpos is None or qvel is None:
        return clip(probe)
    stop = passed(qpos, qvel, fall_step, reach, safety)
    if stop is not None:
        return clip(stop)
    steps = len(qpos) - 1
    if steps < 2:
        return clip(growth * max(steps, 1))
    angle = np.maximum.accumulate(np.abs(np.asarray(qpos, dtype=float)), axis=0)
    rate = np.maximum.accumulate(np.maximum(np.abs(np.asarray(qvel, dtype=float)), FLOOR), axis=0) * timestep
    rho = growth_rate(rate)
    limit = growth * steps
    for j in range(angle.shape[1]):
        args = (float(angle[steps, j]), float(rate[steps, j]), float(rho[j]), safety)
        horizon = float(full - steps)
        if predicted(horizon, *args) < reach:
            continue
        lo, hi = 0.0, horizon
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if predicted(mid, *args) < reach else (lo, mid)
        limit = min(limit, steps + lo)
    return clip(limit)


#: A standing record whose rates over its second half are below this share of the push (beyond their noise) was
#: held: static friction or damping took the push's motion.
HELD_SHARE = 0.1


def held(qvel: np.ndarray) -> bool:
    """Whether a record's motion died: the motion in the rates over its second half (their RMS with the noise's
    power taken out, the noise estimated from the rates' first differences as white noise on a smooth signal gives
    them) at most `HELD_SHARE` of the push (the largest first rate).

    Args:
        qvel: (T + 1, n) the record's rate readings.
    """
    v = np.asarray(qvel, dtype=float)
    if len(v) < 8:
        return False
    noise = np.mean(np.diff(v, axis=0) ** 2) / 2.0
    motion = float(np.sqrt(max(float(np.mean(v[len(v) // 2 :] ** 2)) - noise, 0.0)))
    return motion <= HELD_SHARE * float(np.max(np.abs(v[0])))

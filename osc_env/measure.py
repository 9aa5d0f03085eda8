"""Measuring an oscillation: period counts, frequency, amplitude.

The push starts every joint at q = 0, so t = 0 is a zero crossing. After it,
a sinusoid q = A sin(omega t) has an *event* every quarter period: zero
crossings of q at k pi / omega and of qdot (the extrema) at
(k + 1/2) pi / omega. With J events seen, the last at time t_J, the estimate
is omega = pi J / (2 t_J), with each event time linearly interpolated between
samples. That resolves frequencies down to one quarter period per horizon,
finer than whole periods. The paper's count is kept as `periods`: half the
number of sign changes of q.

Noisy readings chatter around zero, so a crossing counts only once the signal
has left a band of half-width h on the other side (a Schmitt trigger): the
event is the last raw zero crossing before the exit. With h = 0 this is
exactly "every sign change". The engines set h to a multiple of the sensor
noise (`ExperimentConfig.hysteresis`), zero without noise.

`Meter` accumulates over chunks of samples so a batch of many long
experiments never has to hold whole trajectories; one experiment is one
chunk. Both paths run the same array code, so they agree to the bit.
"""

from __future__ import annotations

import numpy as np


class _Crossings:
    """Schmitt-trigger zero crossings of one signal, for (n, N) channels (joint, simulation)."""

    def __init__(self, start: np.ndarray, band: float) -> None:
        self.band = float(band)
        self.prev = np.array(start, dtype=float)
        # Confirmed side (+1 / -1), 0 until the signal first leaves the band.
        self.side = np.where(np.abs(self.prev) > self.band, np.sign(self.prev), 0.0)
        self.last_raw = np.zeros(self.prev.shape)  # time of the last raw zero crossing
        self.count = np.zeros(self.prev.shape, dtype=np.int64)
        self.last_event = np.zeros(self.prev.shape)

    def update(self, x: np.ndarray, mask: np.ndarray, t_prev: np.ndarray, dt: float) -> None:
        """x: (K, n, N) samples; mask: (K, 1, N) valid; t_prev: (K, 1, 1) time of each predecessor."""
        prod = np.empty_like(x)  # each sample times its predecessor, without a shifted copy
        np.multiply(self.prev, x[0], out=prod[0])
        np.multiply(x[1:], x[:-1], out=prod[1:])
        raw = prod < 0.0
        raw &= mask
        if self.band == 0.0:
            self._strict(x, raw, t_prev, dt)
            return
        before = np.concatenate([self.prev[None], x[:-1]], axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            t_raw = np.where(raw, t_prev + dt * (before / (before - x)), 0.0)
        # Crossing times grow with time, so a running maximum carries the
        # last raw crossing forward.
        t_last = np.maximum(np.maximum.accumulate(t_raw, axis=0), self.last_raw)
        # The side confirmed at each sample is the sign at the last exit from
        # the band: encode (sample index, sign) in one integer and carry the
        # largest forward.
        exits = (np.abs(x) > self.band) & mask
        steps = np.arange(x.shape[0])[:, None, None]
        code = np.maximum.accumulate(np.where(exits, 2 * steps + (x > 0.0), -1), axis=0)
        side = np.where(code >= 0, np.where(code % 2 == 1, 1.0, -1.0), self.side)
        side_before = np.concatenate([self.side[None], side[:-1]], axis=0)
        event = exits & (side_before != 0.0) & (side != side_before)
        self.count += event.sum(axis=0)
        self.last_event = np.maximum(self.last_event, np.where(event, t_last, 0.0).max(axis=0))
        self.side = side[-1]
        self.last_raw = t_last[-1]

    def _strict(self, x: np.ndarray, raw: np.ndarray, t_prev: np.ndarray, dt: float) -> None:
        """Band 0: every strict sign change is an event (what the trigger reduces to), computed
        directly: only the last crossing of each channel needs its interpolated time."""
        self.count += raw.sum(axis=0)
        k = x.shape[0]
        seen = raw.any(axis=0)
        last = k - 1 - np.argmax(raw[::-1], axis=0)  # (n, N) index of the last crossing
        after = np.take_along_axis(x, last[None], axis=0)[0]
        before = np.where(last == 0, self.prev, np.take_along_axis(x, np.maximum(last - 1, 0)[None], axis=0)[0])
        with np.errstate(invalid="ignore", divide="ignore"):
            t = t_prev[:, 0, 0][last] + dt * (before / (before - after))
        self.last_event = np.where(seen, np.maximum(self.last_event, t), self.last_event)

    def carry(self, x_last: np.ndarray, has: np.ndarray) -> None:
        self.prev = np.where(has[None, :], x_last, self.prev)


class Meter:
    """Running per-joint measurement of N experiments with n joints.

    Arrays are time-major, (step, joint, simulation), the layout the batched
    engine fills, so every operation runs over contiguous memory.

    Args:
        q0: (n, N) joint-angle readings at t = 0.
        qdot0: (n, N) joint-rate readings at t = 0 (the push).
        timestep: seconds between samples.
        band_q: Schmitt band half-width for q (rad); 0 counts every sign change.
        band_v: the same for qdot (rad/s).
    """

    def __init__(
        self, q0: np.ndarray, qdot0: np.ndarray, timestep: float, *, band_q: float = 0.0, band_v: float = 0.0
    ) -> None:
        self.dt = float(timestep)
        self.q = _Crossings(q0, band_q)
        self.v = _Crossings(qdot0, band_v)
        self.amplitude = np.zeros(self.q.prev.shape)

    def update(self, q: np.ndarray, qdot: np.ndarray, first_step: int, valid: np.ndarray) -> None:
        """Take samples of steps first_step .. first_step + K - 1.

        Args:
            q: (K, n, N) joint angles after each of K steps.
            qdot: (K, n, N) joint rates.
            first_step: step number (1-based) of the chunk's first sample.
            valid: (K, N) whether each sample counts (False after a fall).
        """
        k = q.shape[0]
        if k == 0:
            return
        mask = valid[:, None, :]
        # Sample j of the chunk is step first_step + j; its predecessor sits
        # one timestep earlier.
        t_prev = (np.arange(first_step - 1, first_step - 1 + k, dtype=float) * self.dt)[:, None, None]
        self.q.update(q, mask, t_prev, self.dt)
        self.v.update(qdot, mask, t_prev, self.dt)
        self.amplitude = np.maximum(self.amplitude, np.where(mask, np.abs(q), 0.0).max(axis=0))
        # Carry the last valid sample of each experiment into the next chunk.
        has: np.ndarray = np.asarray(valid.any(axis=0))
        last = np.where(has, k - 1 - np.argmax(valid[::-1], axis=0), 0)
        sims = np.arange(q.shape[2])
        self.q.carry(q[last, :, sims].T, has)
        self.v.carry(qdot[last, :, sims].T, has)

    def results(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-joint measurement, each (N, n).

        Returns:
            periods: half the number of sign changes of q (the paper's count).
            frequency: pi J / (2 t_J) in rad/s from J quarter-period events,
                0.0 when no event was seen.
            below_one_period: fewer than two sign changes of q were seen, so the
                frequency rests on less than one period.
            amplitude: peak |q| (rad).
        """
        events = self.q.count + self.v.count
        last = np.maximum(self.q.last_event, self.v.last_event)
        with np.errstate(invalid="ignore", divide="ignore"):
            freq = np.where(events > 0, np.pi * events / (2.0 * last), 0.0)
        return (self.q.count / 2.0).T, freq.T, (self.q.count < 2).T, self.amplitude.T.copy()

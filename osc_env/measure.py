"""Measuring an oscillation: period counts, frequency, amplitude.

The push starts every joint at q = 0, so t = 0 is a zero crossing. After it,
a sinusoid q = A sin(omega t) has an *event* every quarter period: zero
crossings of q at k pi / omega and of qdot (the extrema) at
(k + 1/2) pi / omega. With J events seen, the last at time t_J, the estimate
is omega = pi J / (2 t_J), with each event time linearly interpolated between
samples. That resolves frequencies down to one quarter period per horizon,
finer than whole periods. The paper's count is kept as `periods`: half the
number of sign changes of q.

`Meter` accumulates over chunks of samples so a batch of many long
experiments never has to hold whole trajectories; one experiment is one
chunk. Both paths run the same array code, so they agree to the bit.
"""

from __future__ import annotations

import numpy as np


class Meter:
    """Running per-joint measurement of N experiments with n joints.

    Args:
        q0: (N, n) joint angles at t = 0.
        qdot0: (N, n) joint rates at t = 0 (the push).
        timestep: seconds between samples.
    """

    def __init__(self, q0: np.ndarray, qdot0: np.ndarray, timestep: float) -> None:
        self.dt = float(timestep)
        self.prev_q = np.array(q0, dtype=float)
        self.prev_v = np.array(qdot0, dtype=float)
        shape = self.prev_q.shape
        self.q_crossings = np.zeros(shape, dtype=np.int64)
        self.v_crossings = np.zeros(shape, dtype=np.int64)
        self.last_event = np.zeros(shape)
        self.amplitude = np.zeros(shape)

    def update(self, q: np.ndarray, qdot: np.ndarray, first_step: int, valid: np.ndarray) -> None:
        """Take samples of steps first_step .. first_step + K - 1.

        Args:
            q: (N, K, n) joint angles after each of K steps.
            qdot: (N, K, n) joint rates.
            first_step: step number (1-based) of the chunk's first sample.
            valid: (N, K) whether each sample counts (False after a fall).
        """
        k = q.shape[1]
        if k == 0:
            return
        prev_q = np.concatenate([self.prev_q[:, None, :], q[:, :-1, :]], axis=1)
        prev_v = np.concatenate([self.prev_v[:, None, :], qdot[:, :-1, :]], axis=1)
        mask = valid[:, :, None]
        # Sample j of the chunk is step first_step + j; its predecessor sits
        # one timestep earlier.
        t_prev = (np.arange(first_step - 1, first_step - 1 + k, dtype=float) * self.dt)[None, :, None]
        self._events(prev_q, q, mask, t_prev, self.q_crossings)
        self._events(prev_v, qdot, mask, t_prev, self.v_crossings)
        self.amplitude = np.maximum(self.amplitude, np.max(np.where(mask, np.abs(q), 0.0), axis=1))
        # Carry the last valid sample of each experiment into the next chunk.
        has = valid.any(axis=1)
        last = np.where(has, valid.shape[1] - 1 - np.argmax(valid[:, ::-1], axis=1), 0)
        rows = np.arange(q.shape[0])
        self.prev_q = np.where(has[:, None], q[rows, last], self.prev_q)
        self.prev_v = np.where(has[:, None], qdot[rows, last], self.prev_v)

    def _events(self, before: np.ndarray, after: np.ndarray, mask: np.ndarray, t_prev: np.ndarray, count: np.ndarray) -> None:
        crossed = (before * after < 0.0) & mask
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(crossed, t_prev + self.dt * (before / (before - after)), 0.0)
        count += crossed.sum(axis=1)
        self.last_event = np.maximum(self.last_event, t.max(axis=1))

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
        events = self.q_crossings + self.v_crossings
        with np.errstate(invalid="ignore", divide="ignore"):
            freq = np.where(events > 0, np.pi * events / (2.0 * self.last_event), 0.0)
        return self.q_crossings / 2.0, freq, self.q_crossings < 2, self.amplitude.copy()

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
exactly "every sign change". The engines set h per experiment from the
noise and from the push (`motion_bands`): the larger of

- the noise band: `ExperimentConfig.hysteresis` times the reading noise
  standard deviation (zero without noise); for qdot, of the reading noise
  and the process noise together (what one step of noisy torques changes
  the rate by, `process`), and
- the motion floor: `MEASURABLE` (1e-3) of the amplitude scale the push
  sets. A push p (rad/s) gives a joint oscillating at omega an amplitude of
  about |p| / omega, and omega cannot exceed the clock's Nyquist rate
  pi / dt, so no oscillation the push excites is smaller than
  |p|inf dt / pi (2.7e-5 rad for the default push and clock). The floor is
  1e-3 of that for q (5.3e-8 rad by default) and 1e-3 |p|inf for qdot
  (1e-5 rad/s).

A joint that never leaves the band has not moved measurably: it counts no
events and its frequency is 0. Without the floor, at exactly f = 1.0 the 2-
and 3-DOF arms' outer joints (which stay at rest up to round-off while joint 1
drifts) read as a ~4e-12 rad wobble at 4 to 29 rad/s, which scored the
optimum worse than f = 1.01.

`Meter` accumulates over chunks of samples so a batch of many long
experiments never has to hold whole trajectories; one experiment is one
chunk. Both paths run the same array code, so they agree to the bit.
"""

from __future__ import annotations

import math

import numpy as np

#: The motion floor, as a fraction of the amplitude scale the push sets (see the module docstring).
MEASURABLE = 1e-3
#: Run the whole trigger on every channel, skipping the clean-channel shortcut (for the test that
#: the shortcut changes no bit).
_FULL_TRIGGER = False


def resolved_push(timestep: float) -> float:
    """The smallest |push|inf (rad/s) whose motion floating point resolves at this clock.

    The smallest oscillation a push p excites is |p|inf dt / pi (see the
    module docstring); below the smallest normal double (2.2e-308) it is a
    subnormal number, which carries fewer significant digits the smaller it
    gets (a push of 1e-312 rad/s measured frequencies 4e-12 off the linear
    ones, 1e-318 3.6e-6 off; down to 2.2e-308 they held to 1e-15).
    """
    return float(np.finfo(float).tiny * np.pi / timestep)


def nyquist(timestep: float) -> float:
    """pi / dt (rad/s): the fastest oscillation samples dt apart can show. A frequency read above it (noise
    crossings bunched between two samples just before a fall) is capped there."""
    return math.pi / timestep


def check_horizon_resolves(reach: float, horizon: float, timestep: float) -> None:
    """A ValueError when the largest frequency a factor can give (`reach`, rad/s: the one factor at 2 that moves it
    most) stays below a quarter period over the `horizon` (s), pi / (2 horizon): no cliff is resolved, every factor
    reads as the optimum. Names the steps of `timestep` that would resolve it."""
    floor = math.pi / (2.0 * horizon)
    if not reach >= floor:
        steps = math.pi / (2.0 * reach * timestep) if reach > 0 else math.inf
        longer = (
            f"an experiment of at least {math.ceil(steps)} steps of {timestep:.3g} s resolves it"
            if steps < 1e9  # beyond, the steps are a number of hundreds of digits, not advice (reach 0: infinite)
            else "no experiment of a practical length resolves it (gravity puts no measurable stiffness on it)"
        )
        raise ValueError(
            f"no body's gravity stiffness moves the frequency by the {floor:.3g} rad/s an experiment of "
            f"{horizon:.3g} s resolves (the largest moves it {reach:.3g} rad/s at factor 2): nothing "
            f"to identify; {longer}"
        )


def check_resolved(push: np.ndarray, timestep: float, *, what: str = "push") -> np.ndarray:
    """`push` ((n,) rad/s) unchanged, or a ValueError where it is nonzero but below `resolved_push`."""
    scale, floor = float(np.max(np.abs(push), initial=0.0)), resolved_push(timestep)
    if 0.0 < scale < floor:
        raise ValueError(
            f"{what} {np.asarray(push).tolist()}: it moves the arm less than floating point resolves, its smallest "
            f"oscillation |push|inf dt / pi = {scale * timestep / np.pi:.3g} rad is below the smallest normal "
            f"double {np.finfo(float).tiny:.3g}; give |push|inf >= {floor:.3g} rad/s (or 0 for no push)"
        )
    return push


def motion_bands(
    push: np.ndarray,
    timestep: float,
    *,
    angle_noise: float,
    rate_noise: float,
    hysteresis: float,
    process: float | np.ndarray = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The crossing bands of N experiments: the noise band or the motion floor, whichever is larger.

    The rate's noise band holds the reading noise and the process noise
    together, `hysteresis` times hypot(rate_noise, process): a rate that
    noisy torques move by `process` per step chatters across zero however
    exact its readings are (docs/method.md section 4). With `process` 0 the
    bands are the reading noise's alone, to the bit.

    Args:
        push: (n, N) initial joint velocities (rad/s), the true ones (not the readings).
        timestep: seconds per step.
        angle_noise, rate_noise: reading-noise standard deviations (rad, rad/s).
        hysteresis: the noise band in noise standard deviations.
        process: (1, N) or a scalar: the standard deviation of one step's rate change from process noise
            (rad/s), 0 without (`osc_env.chain.dynamics.Lumped.rate_jitter` gives the chain's).

    Returns:
        band_q, band_v: (1, N) half-widths for q (rad) and qdot (rad/s).
    """
    scale = np.max(np.abs(np.asarray(push, dtype=float)), axis=0, keepdims=True)  # (1, N) |p|inf
    band_q = np.maximum(hysteresis * angle_noise, MEASURABLE * scale * timestep / np.pi)
    band_v = np.maximum(hysteresis * np.hypot(rate_noise, process), MEASURABLE * scale)
    return band_q, band_v


def rate_band(
    push: np.ndarray, timestep: float, *, rate_noise: float, process: np.ndarray, hysteresis: float
) -> np.ndarray:
    """The crossing band of a `RateMeter` (the arm's) for N experiments: the noise band or the motion floor.

    The floor is the chain's for qdot, `MEASURABLE` |p|inf. The noise band
    is `hysteresis` standard deviations of what moves a rate reading from
    one step to the next besides the oscillation: the reading noise
    `rate_noise`, and the process noise `process` (n, N), the standard
    deviation of the rate change one step of noisy torque causes (torque
    noise, and angle noise through the compensation: the arm really moves).
    The chain's `Meter` has the same band on its rate channel, one per
    experiment (`motion_bands`' `process`); its angle channel integrates the
    process noise twice and keeps the reading noise's.

    Args:
        push: (n, N) initial joint velocities (rad/s), the true ones.
        timestep: seconds per step.
        rate_noise: the rate readings' noise standard deviation (rad/s).
        process: (n, N) per-step rate change from process noise (rad/s), 0 without.
        hysteresis: the noise band in noise standard deviations.

    Returns:
        (n, N) half-widths (rad/s).
    """
    scale = np.max(np.abs(np.asarray(push, dtype=float)), axis=0, keepdims=True)  # (1, N) |p|inf
    noise = hysteresis * np.sqrt(rate_noise**2 + np.asarray(process, dtype=float) ** 2)
    return np.maximum(noise, MEASURABLE * scale)


class _Crossings:
    """Schmitt-trigger zero crossings of one signal, for (n, N) channels (joint, simulation)."""

    def __init__(self, start: np.ndarray, band: float | np.ndarray, *, first: bool = False) -> None:
        self.prev = np.array(start, dtype=float)
        # With `first`, also the time of the first event (0 until one is seen), for a frequency from
        # the first event to the last (`RateMeter`).
        self.first = first
        # A scalar or an array that broadcasts against (n, N); all zero: every sign change counts.
        self.band = np.asarray(band, dtype=float)
        self.strict = not np.any(self.band)
        # Confirmed side (+1 / -1), 0 until the signal first leaves the band.
        self.side = np.where(np.abs(self.prev) > self.band, np.sign(self.prev), 0.0)
        self.last_raw = np.zeros(self.prev.shape)  # time of the last raw zero crossing
        self.count = np.zeros(self.prev.shape, dtype=np.int64)
        self.last_event = np.zeros(self.prev.shape)
        self.first_event = np.zeros(self.prev.shape)

    def update(self, x: np.ndarray, mask: np.ndarray, t_prev: np.ndarray, dt: float) -> None:
        """x: (K, n, N) samples; mask: (K, 1, N) valid; t_prev: (K, 1, 1) time of each predecessor."""
        # A sign change between each sample and its predecessor, read from the signs: the product of
        # two samples below 1e-154 underflows to zero and would hide the crossing.
        pos, neg = x > 0.0, x < 0.0
        raw = np.empty(x.shape, dtype=bool)
        raw[0] = ((self.prev > 0.0) & neg[0]) | ((self.prev < 0.0) & pos[0])
        raw[1:] = (pos[:-1] & neg[1:]) | (neg[:-1] & pos[1:])
        raw &= mask
        crossings, seen, t = self._last_crossing(x, raw, t_prev, dt)
        if self.strict:
            if self.first:
                self._first_raw(x, raw, t_prev, dt, seen & (self.count == 0))
            self.count += crossings
            self.last_event = np.where(seen, np.maximum(self.last_event, t), self.last_event)
            return
        # A channel whose every valid sample, and the one carried in, lies outside the band is
        # "clean": its confirmed side is its sign throughout, so each raw crossing is an event and
        # the trigger reduces to the strict count, bit for bit. Only the other channels (round-off,
        # noise, a slow crossing that lingers inside the band) run the whole trigger.
        outside = np.abs(x) > self.band
        # (A channel carried in at exactly 0 with no side yet, as every q at t = 0, starts clean too:
        # its first exit only sets the side.)
        start_clean = (np.abs(self.prev) > self.band) | ((self.prev == 0.0) & (self.side == 0.0))
        inside_valid = outside if mask.all() else outside | ~mask  # an invalid sample never spoils a channel
        clean = inside_valid.all(axis=0) & start_clean & (not _FULL_TRIGGER)
        hit = clean & seen
        if self.first:
            self._first_raw(x, raw, t_prev, dt, hit & (self.count == 0))
        self.count += np.where(clean, crossings, 0)
        self.last_event = np.where(hit, np.maximum(self.last_event, t), self.last_event)
        self.last_raw = np.where(hit, np.maximum(self.last_raw, t), self.last_raw)
        has = mask.any(axis=0)  # (1, N): any valid sample in this chunk
        last = x.shape[0] - 1 - np.argmax(mask[::-1], axis=0)  # (1, N) index of the last valid sample
        x_last = np.take_along_axis(x, np.broadcast_to(last, x.shape[1:])[None], axis=0)[0]
        self.side = np.where(clean & has, np.sign(x_last), self.side)
        if not clean.all():
            sel = ~clean
            full_mask = np.broadcast_to(mask, x.shape)
            self._trigger(x[:, sel], outside[:, sel] & full_mask[:, sel], raw[:, sel], t_prev[:, :, 0], dt, sel)

    def _trigger(
        self, x: np.ndarray, exits: np.ndarray, raw: np.ndarray, t_prev: np.ndarray, dt: float, sel: np.ndarray
    ) -> None:
        """The whole Schmitt trigger on the C channels `sel` selects: x, exits, raw (K, C); t_prev (K, 1)."""
        before = np.concatenate([self.prev[sel][None], x[:-1]], axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            t_raw = np.where(raw, t_prev + dt * (before / (before - x)), 0.0)
        # Crossing times grow with time, so a running maximum carries the
        # last raw crossing forward.
        t_last = np.maximum(np.maximum.accumulate(t_raw, axis=0), self.last_raw[sel])
        # The side confirmed at each sample is the sign at the last exit from
        # the band: encode (sample index, sign) in one integer and carry the
        # largest forward.
        steps = np.arange(x.shape[0])[:, None]
        code = np.maximum.accumulate(np.where(exits, 2 * steps + (x > 0.0), -1), axis=0)
        side0 = self.side[sel]
        side = np.where(code >= 0, np.where(code % 2 == 1, 1.0, -1.0), side0)
        side_before = np.concatenate([side0[None], side[:-1]], axis=0)
        event = exits & (side_before != 0.0) & (side != side_before)
        if self.first:
            fresh = (self.count[sel] == 0) & event.any(axis=0)
            t_first = np.take_along_axis(t_last, np.argmax(event, axis=0)[None], axis=0)[0]
            self.first_event[sel] = np.where(fresh, t_first, self.first_event[sel])
        self.count[sel] += event.sum(axis=0)
        self.last_event[sel] = np.maximum(self.last_event[sel], np.where(event, t_last, 0.0).max(axis=0))
        self.side[sel] = side[-1]
        self.last_raw[sel] = t_last[-1]

    def _last_crossing(
        self, x: np.ndarray, raw: np.ndarray, t_prev: np.ndarray, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per channel (n, N): the number of raw crossings, whether there was one, and the
        interpolated time of the last (only the last needs its time)."""
        k = x.shape[0]
        seen = np.asarray(raw.any(axis=0))
        last = k - 1 - np.argmax(raw[::-1], axis=0)  # (n, N) index of the last crossing
        after = np.take_along_axis(x, last[None], axis=0)[0]
        before = np.where(last == 0, self.prev, np.take_along_axis(x, np.maximum(last - 1, 0)[None], axis=0)[0])
        with np.errstate(invalid="ignore", divide="ignore"):
            t = t_prev[:, 0, 0][last] + dt * (before / (before - after))
        return raw.sum(axis=0), seen, t

    def _first_raw(self, x: np.ndarray, raw: np.ndarray, t_prev: np.ndarray, dt: float, fresh: np.ndarray) -> None:
        """Record, where `fresh` (n, N), the interpolated time of the chunk's first raw crossing as the first event."""
        first = np.argmax(raw, axis=0)  # (n, N) index of the first crossing
        after = np.take_along_axis(x, first[None], axis=0)[0]
        before = np.where(first == 0, self.prev, np.take_along_axis(x, np.maximum(first - 1, 0)[None], axis=0)[0])
        with np.errstate(invalid="ignore", divide="ignore"):
            t = t_prev[:, 0, 0][first] + dt * (before / (before - after))
        self.first_event = np.where(fresh, t, self.first_event)

    def carry(self, x_last: np.ndarray, has: np.ndarray) -> None:
        self.prev = np.where(has[None, :], x_last, self.prev)


def _chunk_times(first_step: int, k: int, dt: float) -> np.ndarray:
    """(K, 1, 1) the time of each sample's predecessor: sample j of the chunk is step first_step + j."""
    return (np.arange(first_step - 1, first_step - 1 + k, dtype=float) * dt)[:, None, None]


def _last_valid(valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Of a (K, N) validity mask: whether each experiment has a valid sample, and the index of its last one."""
    has: np.ndarray = np.asarray(valid.any(axis=0))
    return has, np.where(has, valid.shape[0] - 1 - np.argmax(valid[::-1], axis=0), 0)


class Meter:
    """Running per-joint measurement of N experiments with n joints.

    Arrays are time-major, (step, joint, simulation), the layout the batched
    engine fills, so every operation runs over contiguous memory.

    Args:
        q0: (n, N) joint-angle readings at t = 0.
        qdot0: (n, N) joint-rate readings at t = 0 (the push).
        timestep: seconds between samples.
        band_q: Schmitt band half-width for q (rad), a scalar or an array that
            broadcasts against (n, N) (e.g. (1, N), one per experiment); 0
            counts every sign change.
        band_v: the same for qdot (rad/s).
    """

    def __init__(
        self,
        q0: np.ndarray,
        qdot0: np.ndarray,
        timestep: float,
        *,
        band_q: float | np.ndarray = 0.0,
        band_v: float | np.ndarray = 0.0,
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
        t_prev = _chunk_times(first_step, k, self.dt)
        self.q.update(q, mask, t_prev, self.dt)
        self.v.update(qdot, mask, t_prev, self.dt)
        self.amplitude = np.maximum(self.amplitude, np.where(mask, np.abs(q), 0.0).max(axis=0))
        # Carry the last valid sample of each experiment into the next chunk.
        has, last = _last_valid(valid)
        sims = np.arange(q.shape[2])
        self.q.carry(q[last, :, sims].T, has)
        self.v.carry(qdot[last, :, sims].T, has)

    def results(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Per-joint measurement, each (N, n).

        Returns:
            periods: half the number of sign changes of q (the paper's count).
            frequency: pi J / (2 t_J) in rad/s from J quarter-period events,
                0.0 when no event was seen, at most `nyquist(timestep)`.
            below_one_period: fewer than two sign changes of q were seen, so the
                frequency rests on less than one period.
            amplitude: peak |q| (rad).
        """
        events = self.q.count + self.v.count
        last = np.maximum(self.q.last_event, self.v.last_event)
        with np.errstate(invalid="ignore", divide="ignore"):
            freq = np.where(events > 0, np.pi * events / (2.0 * last), 0.0)
        freq = np.minimum(freq, nyquist(self.dt))
        return (self.q.count / 2.0).T, freq.T, (self.q.count < 2).T, self.amplitude.T.copy()


class RateMeter:
    """Running per-joint measurement of N experiments from their rate readings alone (the arm's meter).

    An arm's oscillation need not be centred on q*: unequal factors leave a
    constant torque at q* (its bodies' own gravity torques there only sum to
    zero), so q oscillates about a shifted centre that the readings cannot
    know in advance, and t = 0 need not be a quarter-period event. The rate
    oscillates about zero whatever the centre, so its Schmitt-trigger zero
    crossings (the chain's `Meter` trigger) are the events, one every half
    period, and the frequency is read between the first and the last:
    omega = pi (J - 1) / (t_J - t_1) from J >= 2 events, which needs no
    time origin. The rate's step differences, a quarter period apart, would
    double the events, but a difference takes the reading noise sqrt(2)
    times and the torque noise whole, against a signal omega dt times the
    rate's: at 1e-4 rad of angle noise they chattered to 15 rad/s on a
    0.89 rad/s oscillation.

    Args:
        v0: (n, N) rate readings at t = 0 (the push).
        timestep: seconds between samples.
        band: Schmitt band half-width (rad/s), broadcasting against (n, N) (`rate_band`).
    """

    def __init__(self, v0: np.ndarray, timestep: float, *, band: float | np.ndarray) -> None:
        self.dt = float(timestep)
        self.v = _Crossings(v0, band, first=True)

    def update(self, v: np.ndarray, first_step: int, valid: np.ndarray) -> None:
        """Take rate readings v (K, n, N) of steps first_step .. first_step + K - 1, `valid` (K, N) as `Meter`'s."""
        k = v.shape[0]
        if k == 0:
            return
        self.v.update(v, valid[:, None, :], _chunk_times(first_step, k, self.dt), self.dt)
        has, last = _last_valid(valid)
        self.v.carry(v[last, :, np.arange(v.shape[2])].T, has)

    def results(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per-joint measurement, each (N, n).

        Returns:
            periods: half the number of sign changes of the rate.
            frequency: pi (J - 1) / (t_J - t_1) in rad/s from J >= 2 events, else 0.0; at most
                `nyquist(timestep)`.
            below_one_period: fewer than two sign changes were seen.
        """
        events, span = self.v.count, self.v.last_event - self.v.first_event
        with np.errstate(invalid="ignore", divide="ignore"):
            freq = np.where((events > 1) & (span > 0), np.pi * (events - 1) / span, 0.0)
        freq = np.minimum(freq, nyquist(self.dt))
        return (events / 2.0).T, freq.T, (events < 2).T

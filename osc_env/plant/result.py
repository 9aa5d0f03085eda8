"""What one experiment measured (`ExperimentResult`), the one result type of every plant and engine.

The chain's engines (the single MjData loop, the MuJoCo batch, the compiled
engine) and the arm's (`osc_env.arm.experiment`) all build their results with
`make_results`; per-joint arrays are (n,) for n joints, factors (dim,) for the
plant's factor space (2n - 1 for a chain, one per moving body for an arm).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

import mujoco
import numpy as np


@contextmanager
def quiet_mujoco() -> Iterator[list[str]]:
    """Collect MuJoCo's warnings instead of printing them (and writing MUJOCO_LOG.TXT).

    Yields the list the warnings are appended to; the previous handler is
    restored on exit. The engines classify a warned simulation as fallen.
    """
    caught: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(caught.append)
    try:
        yield caught
    finally:
        mujoco.set_mju_user_warning(previous)


@dataclass(frozen=True)
class ExperimentResult:
    """What one experiment measured. Per-joint arrays are (n,).

    Attributes:
        factors: (dim,) the mass factors used (2n - 1 for a chain, one per
            moving body for an arm).
        push: (n,) the initial joint velocities (rad/s).
        periods: half the number of sign changes of each joint angle (on an
            arm: of each joint rate, see `osc_env.arm.experiment`), the
            paper's count of oscillation periods within the horizon.
        frequency: per-joint frequency (rad/s) from quarter-period events,
            finer than whole periods (on an arm: from the first to the last
            zero crossing of the rate, `osc_env.plant.measure.RateMeter`);
            0.0 if no event was seen (an arm: fewer than two).
        below_one_period: True where fewer than one full period was seen, so
            `frequency` rests on a fraction of a period.
        amplitude: per-joint peak |q - q*| (rad; q* = 0 for a chain).
        fell: whether the plant fell (the chain: an absolute link angle left
            the fall window; the arm: its fall rule) or the state went
            non-finite.
        fall_step: the step (1-based) at which it fell, or None.
        fall_reason: why it fell, or None when it stood: the chain's
            "window" or "nonfinite" (`osc_env.chain.batch.FALL_REASONS`, the
            same in its three engines), the arm's "energy", "limit" (a joint
            stop) or "nonfinite" (`osc_env.arm.steps`).
        steps_run: steps simulated (`fall_step` if it fell, else all steps);
            the measurement uses the samples before the fall.
        qpos: (T + 1, n) joint-angle readings of q - q* from t = 0 up to the
            last step before a fall (T = steps_run, or fall_step - 1), with
            sensor noise when it is on, if recorded.
        qvel: (T + 1, n) joint-rate readings, if recorded.
    """

    factors: np.ndarray
    push: np.ndarray
    periods: np.ndarray
    frequency: np.ndarray
    below_one_period: np.ndarray
    amplitude: np.ndarray
    fell: bool
    fall_step: int | None
    steps_run: int
    qpos: np.ndarray | None = field(default=None, repr=False)
    qvel: np.ndarray | None = field(default=None, repr=False)
    fall_reason: str | None = None

    def same_measurement(self, other: ExperimentResult) -> bool:
        """Bitwise equality of everything measured (trajectories aside)."""
        arrays = ("factors", "push", "periods", "frequency", "below_one_period", "amplitude")
        return all(np.array_equal(getattr(self, a), getattr(other, a)) for a in arrays) and (
            self.fell,
            self.fall_step,
            self.steps_run,
            self.fall_reason,
        ) == (other.fell, other.fall_step, other.steps_run, other.fall_reason)


def make_result(
    measured: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    i: int,
    f: np.ndarray,
    p: np.ndarray,
    fall_step: int | None,
    steps: int,
    qpos: np.ndarray | None,
    qvel: np.ndarray | None,
    fall_reason: str | None = None,
) -> ExperimentResult:
    """Experiment i's record from `Meter.results()` of its batch."""
    periods, freq, below, amp = measured
    return ExperimentResult(
        factors=f.copy(),
        push=p.copy(),
        periods=periods[i],
        frequency=freq[i],
        below_one_period=below[i],
        amplitude=amp[i],
        fell=fall_step is not None,
        fall_step=fall_step,
        steps_run=steps if fall_step is None else fall_step,
        qpos=qpos,
        qvel=qvel,
        fall_reason=fall_reason if fall_step is not None else None,
    )


def make_results(
    measured: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    factors: np.ndarray,
    pushes: np.ndarray,
    fall_step: np.ndarray,
    steps: int,
    traj_q: np.ndarray | None,
    traj_v: np.ndarray | None,
    *,
    reasons: list[str | None] | None = None,
) -> list[ExperimentResult]:
    """The N records of a batch: `measured` from its meter, `fall_step` (N,) with 0 for "stood".

    `traj_q` and `traj_v` are (N, steps + 1, n) readings, or None when not
    recorded; each record keeps its rows up to the fall. `reasons` (N,) says
    why each fell, where the engine knows.
    """
    out = []
    for i in range(len(factors)):
        fs = int(fall_step[i]) or None
        last = steps if fs is None else fs - 1
        tq = None if traj_q is None else traj_q[i, : last + 1].copy()
        tv = None if traj_v is None else traj_v[i, : last + 1].copy()
        why = None if reasons is None else reasons[i]
        out.append(make_result(measured, i, factors[i], pushes[i], fs, steps, tq, tv, why))
    return out

"""The compiled chain kernel's paired steps (issue 29): two standing simulations stepped in one body.

The generated kernel (`osc_env.chain.kernel._unrolled_source`) steps
simulations two at a time while both stand and one at a time otherwise, so
within a block a pair splits when one of it falls. Either way each result
must be what the simulation gives alone, and what the generic kernel gives,
to the bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from osc_env.chain import kernel
from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams


def _mixed_batch(n: int, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Factors and pushes where neighbours differ: every other simulation falls early, at its own step."""
    f = np.ones((count, 2 * n - 1))
    f[:, :n] = np.where(np.arange(count)[:, None] % 2 == 0, 1.05, np.linspace(0.5, 0.9, count)[:, None])
    pushes = np.zeros((count, n))
    pushes[:, 0] = 0.01 + 0.002 * np.arange(count)
    return f, pushes


@pytest.mark.parametrize("n", [1, 2, 3])
def test_paired_steps_equal_single_runs_and_the_generic_kernel(n: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """An odd batch (pairs and a last single one) with damping, delay and all three noises: each result equals
    the same experiment run alone (one simulation: never paired) and the generic kernel's, record included."""
    cfg = ExperimentConfig(
        steps=300, damping=0.02, delay=1, angle_noise=5e-5, rate_noise=5e-5, torque_noise=1e-3, engine="compiled"
    )
    exp = Experiment(ChainParams.make(n), cfg)
    count = 9
    f, pushes = _mixed_batch(n, count)
    seeds = np.arange(count)
    batch = exp.run_batch(f, pushes=pushes, seeds=seeds, record=True)
    steps = {r.fall_step for r in batch if r.fell}
    assert 0 < sum(r.fell for r in batch) < count and len(steps) > 1  # pairs split at different steps
    for i in (0, 1, 4, 8):
        alone = exp.run_batch(f[i : i + 1], pushes=pushes[i : i + 1], seeds=seeds[i : i + 1], record=True)[0]
        assert batch[i].same_measurement(alone), i
        assert np.array_equal(batch[i].qpos, alone.qpos) and np.array_equal(batch[i].qvel, alone.qvel), i
    monkeypatch.setattr(kernel, "block_kernel", lambda n: kernel._generic_block)
    generic = exp.run_batch(f, pushes=pushes, seeds=seeds, record=True)
    for a, b in zip(batch, generic, strict=True):
        assert a.same_measurement(b) and np.array_equal(a.qpos, b.qpos) and np.array_equal(a.qvel, b.qvel)

"""`PlantExperiment.check_batch` on a valid batch checks the whole array at once (issue 29).

Checking each row alone (`check_factors`: a factor space built and an error
message written per row) cost 43 ms of a compiled batch of 1024 chain
experiments, a tenth of the run under load; the messages for a bad row are
the ones `check_factors` gives.
"""

from __future__ import annotations

import numpy as np
import pytest

from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams
from osc_env.plant.protocol import PlantExperiment


def test_a_valid_batch_is_checked_without_a_per_row_check(monkeypatch: pytest.MonkeyPatch) -> None:
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=20, engine="compiled"))
    rows = []
    real = PlantExperiment.check_factors
    monkeypatch.setattr(PlantExperiment, "check_factors", lambda self, f: rows.append(1) or real(self, f))
    f = np.full((64, 3), 1.1)
    f_all, _, _ = exp.check_batch(f, None, None, None, False)
    assert rows == [] and f_all.dtype == np.float64 and np.array_equal(f_all, f)
    f_all[0, 0] = 2.0  # the checked array is the batch's own, not the caller's
    assert f[0, 0] == 1.1
    f_list, _, _ = exp.check_batch(f.tolist(), None, None, None, False)
    assert np.array_equal(f_list, f)


@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_bad_row_is_named_as_check_factors_names_it(bad: float) -> None:
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=20, engine="compiled"))
    f = np.full((8, 3), 1.1)
    f[5, 1] = bad
    with pytest.raises(ValueError, match=r"^factors must be finite, got \[1\.1, (nan|inf), 1\.1\]$"):
        exp.run_batch(f)
    with pytest.raises(ValueError, match=r"^factors must have shape \(N, 3\) with N >= 1, got shape \(3,\)$"):
        exp.run_batch(f[0])

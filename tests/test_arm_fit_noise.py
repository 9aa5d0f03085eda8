"""The arm fit's pieces for noisy rows, against answers computed another way (docs/method.md section 12)."""

from __future__ import annotations

import numpy as np
import pytest

from search.objective import Objective
from search.response.arm_fit import Pool, _instrumented, _iv, _refine
from search.response.arm_rows import RowBuilder, kinematics_of, n_unknowns


def _projection_gram(z: np.ndarray, x: np.ndarray) -> np.ndarray:
    """X^T P_Z X by least squares on the stacked rows (the textbook two-stage least squares)."""
    coef = np.linalg.lstsq(z, x, rcond=None)[0]
    fitted = z @ coef
    return np.asarray(fitted.T @ fitted)


def test_instrumented_rows_are_the_projection_on_the_instruments() -> None:
    """|A x|^2 = x^T X^T P_Z X x, A from the R factor of [Z X] stacked in parts; a column Z lacks changes nothing."""
    rng = np.random.default_rng(0)
    p = 21
    z = rng.normal(size=(400, p)) @ np.diag(np.logspace(0, -6, p))  # scales 1e-6 apart: nothing may be squared away
    x = z @ rng.normal(size=(p, p)) + 1e-3 * rng.normal(size=(400, p))
    z[:, 3] = 0.0  # an instrument column the data never has
    parts = [np.linalg.qr(np.hstack([z[i : i + 100], x[i : i + 100]]), mode="r") for i in range(0, 400, 100)]
    a = _instrumented(parts, p)
    want = _projection_gram(z, x)
    assert np.allclose(a.T @ a, want, rtol=0, atol=1e-10 * np.abs(want).max())


def test_pool_pairs_each_row_with_the_row_lag_steps_earlier() -> None:
    """The pooled pairs are [row k - lag, row k] of the same experiment, every block dealt to one group."""
    rng = np.random.default_rng(1)
    rows = rng.normal(size=(120, 1, 21))
    pool = Pool(21, groups=3, block=10)
    pool.add(rows, lag=7)
    flat = rows.reshape(-1, 21)
    want = _projection_gram(flat[:-7], flat[7:])
    a = _instrumented(pool.paired, 21)
    assert np.allclose(a.T @ a, want, rtol=0, atol=1e-9 * np.abs(want).max())
    assert sum(len(m) > 0 for m in pool.paired) == 3


def test_kernel_floor_under_sensor_noise() -> None:
    """`min_span` lengthens a short band-limit kernel; a record too short for it keeps half its rows; 0 leaves it."""
    pytest.importorskip("pinocchio")
    exp = Objective("OscId-ur5e").experiment
    kin = kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos)
    t = np.arange(3001) * kin.timestep
    fast = 0.3 * np.sin(np.outer(t, np.linspace(20.0, 40.0, 6)))  # a fast record: a kernel of a few steps
    plain, floored = RowBuilder(kin), RowBuilder(kin, min_span=0.5)
    floor = int(round(0.5 / kin.timestep))
    assert len(plain._kernel(fast)) < floor
    assert len(floored._kernel(fast)) in (floor, floor + 1)
    assert floored.lag(fast) == len(floored._kernel(fast)) + 1
    short = fast[: floor + 1]
    assert len(floored._kernel(short)) <= (len(short) - 1) // 2 + 1
    assert len(floored._kernel(short)) > len(plain._kernel(short))


def test_instrumented_refinement_keeps_the_start_of_least_misfit() -> None:
    """`_iv` returns the refinement, over its starts, whose misfit is least (each start refined on its own)."""
    rng = np.random.default_rng(2)
    n = 2
    p = n_unknowns(n)
    z = rng.normal(size=(600, p))
    x = z @ rng.normal(size=(p, p)) + 0.1 * rng.normal(size=(600, p))
    parts = [np.linalg.qr(np.hstack([z, x]), mode="r")]
    box = (np.full(n, 0.5), np.full(n, 2.0))
    ident = np.ones(n, dtype=bool)
    starts = [np.array([0.6, 1.9]), np.array([1.8, 0.7]), np.array([1.2, 1.2])]
    theta = _iv(parts, n, starts, ident, box)
    a = _instrumented(parts, p)
    tol = 1e-11 * float(np.max(np.linalg.norm(a, axis=0)))
    fits = [_refine(a, n, tol, s, ident, box) for s in starts]
    assert np.array_equal(theta, fits[int(np.argmin([m for _, m in fits]))][0])


def test_pool_refuses_rows_of_the_wrong_width() -> None:
    with pytest.raises(ValueError, match=r"rows must have shape \(T, n, 21\)"):
        Pool(21).add(np.zeros((5, 1, 20)), lag=2)

"""Issue 28 (hardening, fourth round): fall verdicts, horizons and strategies, one test per item at least."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

import osc_env  # noqa: F401  (registers the ids)
from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.load import load_mjcf
from osc_env.arm.model import ArmModel


def _shipped(name: str) -> ArmModel:
    p = load_arm_params(name)
    return ArmModel(load_mjcf(make_arm_model(p)), pose=p.get("upright_pose"), start=p.get("upright_start"))


def test_item6_gravity_blind_memory_does_not_grow_with_samples_squared() -> None:
    """Item 6: the UR5e's gravity-blind basis at 1500 samples in a few MiB (a full SVD's U alone is 650 MiB), and the
    same directions as the economy SVD of the whole stack."""
    arm = _shipped("ur5e")
    tracemalloc.start()
    try:
        blind = arm.gravity_blind(samples=1500)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20, f"peak {peak / 2**20:.0f} MiB"
    rng = np.random.default_rng(0)
    limited = arm.model.jnt_limited[: arm.n].astype(bool)
    lo = np.where(limited, arm.model.jnt_range[: arm.n, 0], -np.pi)
    hi = np.where(limited, arm.model.jnt_range[: arm.n, 1], np.pi)
    qs = [arm.pose.qpos, *rng.uniform(lo, hi, size=(1500, arm.n))]
    t = np.hstack([arm.body_gravity_torques(q) for q in qs])
    _, sv, vt = np.linalg.svd(t.T, full_matrices=False)
    expected = vt[sv <= 1e-9 * sv[0]]
    assert blind.shape == expected.shape == (2, arm.n)
    np.testing.assert_allclose(blind.T @ blind, expected.T @ expected, atol=1e-9)  # the same span


@pytest.mark.parametrize("method", ["linear_growth", "linear_frequencies", "linear_modes", "stiffness"])
def test_item11_huge_factors_are_one_line_errors(method: str) -> None:
    """Item 11: `linear_growth(np.full(6, 1e308))` was a LinAlgError deep in eigh; now a ValueError naming them."""
    arm = _shipped("ur5e")
    with pytest.raises(ValueError, match=r"^factors \[1e\+308, .* give a gravity stiffness beyond the float range"):
        getattr(arm, method)(np.full(6, 1e308))
    with pytest.raises(ValueError, match=r"^factors must have shape \(6,\), got shape \(5,\)$"):
        getattr(arm, method)(np.ones(5))
    assert np.all(np.isfinite(arm.linear_growth(np.full(6, 1e6))))  # large but representable: an answer

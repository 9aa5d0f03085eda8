"""The experiment against the linear theory of docs/method.md section 5, and its rules."""

import math

import mujoco
import numpy as np
import pytest
from conftest import mujoco_batch

from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams

MODAL_CASES = [
    (1, [1.10]),
    (1, [1.5]),
    (1, [2.0]),
    (2, [1.10, 1.10, 1.0]),
    (2, [1.3, 1.05, 1.7]),
    (3, [1.10, 1.10, 1.10, 1.0, 1.0]),
    (3, [1.2, 1.05, 1.4, 0.7, 1.3]),
]


@pytest.fixture(scope="module")
def experiments() -> dict[int, Experiment]:
    return {n: Experiment(ChainParams.make(n)) for n in (1, 2, 3)}


@pytest.mark.parametrize("n, factors", MODAL_CASES)
def test_modal_push_oscillates_at_the_mode_frequency(experiments: dict, n: int, factors: list) -> None:
    exp = experiments[n]
    omega2, shapes = exp.lumped.linear_modes(factors)
    for mode in range(n):
        result = exp.run(factors, push=0.01 * shapes[:, mode])
        assert not result.fell
        omega = math.sqrt(omega2[mode])
        assert not result.below_one_period.any()
        np.testing.assert_allclose(result.frequency, omega, rtol=0.02, err_msg=f"mode {mode}")


@pytest.mark.parametrize("n", [1, 2, 3])
def test_any_gravity_factor_below_one_falls(experiments: dict, n: int) -> None:
    exp = experiments[n]
    for a in range(n):
        f = np.full(2 * n - 1, 1.05)
        f[n:] = 1.0
        f[a] = 0.98
        result = exp.run(f)
        assert result.fell, f
        assert result.fall_step is not None and 1 <= result.fall_step < exp.config.steps
        assert result.steps_run == result.fall_step
        assert np.all(np.isfinite(result.frequency))


def test_no_fall_just_above_one(experiments: dict) -> None:
    for n in (1, 2, 3):
        f = np.ones(2 * n - 1)
        f[:n] = 1.002
        result = experiments[n].run(f)
        assert not result.fell and result.fall_step is None and result.steps_run == 5000


@pytest.mark.parametrize("n", [1, 2, 3])
def test_periods_drop_monotonically_towards_one(experiments: dict, n: int) -> None:
    levels = [2.0, 1.6, 1.3, 1.15, 1.08, 1.04, 1.02, 1.01, 1.005, 1.001]
    periods = []
    for level in levels:
        f = np.ones(2 * n - 1)
        f[:n] = level
        result = experiments[n].run(f)
        assert not result.fell
        periods.append(result.periods[0])
    assert all(a >= b for a, b in zip(periods, periods[1:], strict=False)), periods
    assert periods[0] > periods[-1]


def test_one_dof_matches_method_figures(experiments: dict) -> None:
    """docs/method.md: f = 1.10 gives 16.1 periods in 5000 steps of 1/60 s."""
    result = experiments[1].run([1.10])
    assert result.periods[0] == 16.0
    assert result.frequency[0] == pytest.approx(1.213, abs=2e-3)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_euler_injects_no_energy(experiments: dict, n: int) -> None:
    """At f = 1.05 the peak amplitude stays within 5% of its start over 5000 steps."""
    exp = experiments[n]
    f = np.ones(2 * n - 1)
    f[:n] = 1.05
    _, shapes = exp.lumped.linear_modes(f)
    result = exp.run(f, push=0.01 * shapes[:, 0], record=True)
    q = result.qpos[:, int(np.argmax(np.abs(shapes[:, 0])))]
    period = 2 * np.pi / math.sqrt(exp.lumped.linear_modes(f)[0][0])
    window = int(round(period / exp.config.timestep))
    first = np.abs(q[:window]).max()
    last = np.abs(q[-window:]).max()
    assert abs(last / first - 1) < 0.05, (first, last)


def test_rk4_with_held_torque_injects_energy() -> None:
    """docs/method.md section 8: the trap the default integrator avoids."""
    rk4 = Experiment(ChainParams.make(1), ExperimentConfig(integrator="rk4"))
    result = rk4.run([1.10], record=True)
    amp = np.abs(result.qpos[:, 0])
    assert result.fell or amp[-300:].max() > 1.05 * amp[:300].max()


def test_neutral_factor_drifts_inside_window(experiments: dict) -> None:
    """At f = 1 exactly the arm drifts (0.83 rad after 83 s) without falling."""
    result = experiments[1].run([1.0], record=True)
    assert not result.fell
    assert result.qpos[-1, 0] == pytest.approx(0.01 * 5000 / 60, rel=1e-3)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_batch_equals_single_to_the_bit(experiments: dict, n: int) -> None:
    exp = experiments[n]
    rng = np.random.default_rng(n)
    factors = rng.uniform(0.9, 1.6, (12, 2 * n - 1))
    factors[0, :n] = 0.7  # falls early
    pushes = rng.normal(0, 0.02, (12, n))
    batch = exp.run_batch(factors, pushes=pushes, record=True)
    assert any(r.fell for r in batch) and not all(r.fell for r in batch)
    for f, p, b in zip(factors, pushes, batch, strict=True):
        single = exp.run(f, push=p, record=True)
        assert b.same_measurement(single)
        assert np.array_equal(b.qpos, single.qpos) and np.array_equal(b.qvel, single.qvel)


def test_batch_all_fall_and_short_horizons(experiments: dict) -> None:
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=300))
    factors = np.array([[0.5, 0.5, 1.0], [0.6, 0.9, 1.0]])
    batch = mujoco_batch(exp, factors)  # the batched engine even for two
    assert all(r.fell for r in batch)
    for f, b in zip(factors, batch, strict=True):
        assert b.same_measurement(exp.run(f))
        assert np.all(np.isfinite(b.frequency)) and np.all(np.isfinite(b.amplitude))


def test_tip_impulse_push_is_the_momentum_of_the_impulse() -> None:
    """M qdot = J_tip^T p: the joint velocities an impulse p at the tip produces."""
    exp = Experiment(ChainParams.make(2, lengths=[1.0, 0.7]))
    p = np.array([0.01, 0.0])
    qdot = exp.tip_impulse_push(p)
    data = mujoco.MjData(exp.model)
    mujoco.mj_forward(exp.model, data)
    full = np.zeros((2, 2))
    mujoco.mj_fullM(exp.model, data, full)
    # Upright, the tip sits at height l1 + l2 and d(tip x)/dq_k = height above joint k.
    jac_x = np.array([1.7, 0.7])
    np.testing.assert_allclose(full @ qdot, jac_x * p[0], atol=1e-15)
    assert jac_x @ qdot > 0  # the tip moves along the impulse
    assert not exp.run([1.2, 1.2, 1.0], push=qdot).fell


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"timestep": 0.0}, "timestep must be a finite number > 0 s"),
        ({"steps": 0}, r"steps must be an integer in \[1, 1000000\]"),
        ({"steps": 10.5}, "steps must be an integer"),
        ({"integrator": "verlet"}, "unknown integrator 'verlet'"),
        ({"fall_window": 4.0}, r"fall_window must be in \(0, pi\]"),
    ],
)
def test_bad_config(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ExperimentConfig(**kwargs)


def test_small_batches_run_one_by_one_with_the_same_bits(experiments: dict) -> None:
    exp = experiments[2]
    factors = np.array([[1.2, 1.1, 1.0], [0.9, 1.3, 1.0]])
    for engine, sequential in zip(mujoco_batch(exp, factors), exp.run_batch(factors), strict=True):
        assert engine.same_measurement(sequential)


def test_bad_factors_and_push(experiments: dict) -> None:
    exp = experiments[2]
    with pytest.raises(ValueError, match=r"factors must have shape \(3,\)"):
        exp.run([1.1, 1.1])
    with pytest.raises(ValueError, match="factors must be finite"):
        exp.run([1.1, np.nan, 1.0])
    with pytest.raises(ValueError, match=r"push must have shape \(2,\)"):
        exp.run([1.1, 1.1, 1.0], push=[0.01])
    with pytest.raises(ValueError, match="push must be finite"):
        exp.run([1.1, 1.1, 1.0], push=[0.01, np.inf])
    with pytest.raises(ValueError, match=r"factors must have shape \(N, 3\)"):
        exp.run_batch(np.ones(3))

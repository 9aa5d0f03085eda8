"""Realism options against independent answers: damped linear theory, friction, limits, noise, delay."""

import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import mujoco_batch

from osc_env.chain.experiment import Experiment, ExperimentConfig, quiet_mujoco
from osc_env.chain.robot import ChainParams


def one_dof(**options) -> Experiment:
    return Experiment(ChainParams.make(1), ExperimentConfig(**options))


@pytest.mark.parametrize("damping", [0.01, 0.05])
def test_viscous_damping_gives_the_damped_frequency(damping: float) -> None:
    """J qdd + b qd + k q = 0 oscillates at sqrt(k / J - (b / 2J)^2) and decays as exp(-b t / 2J)."""
    exp = one_dof(damping=damping)
    f = 1.3
    j = exp.lumped.diag[0]
    k = exp.lumped.g * (f - 1) * exp.lumped.phi[0]
    omega_d = math.sqrt(k / j - (damping / (2 * j)) ** 2)
    result = exp.run([f], record=True)
    assert not result.fell
    assert result.frequency[0] == pytest.approx(omega_d, rel=0.02)
    # Decay over the first and the last period against exp(-b t / 2J).
    period = int(round(2 * math.pi / omega_d / exp.config.timestep))
    q = np.abs(result.qpos[:, 0])
    t_span = (len(q) - period) * exp.config.timestep
    expected = math.exp(-damping / (2 * j) * t_span)
    assert q[-period:].max() / q[:period].max() == pytest.approx(expected, rel=0.05)


def test_coulomb_friction_holds_an_arm_that_would_fall() -> None:
    """Just below 1.0 the frictionless arm falls; static friction larger than the
    destabilising torque g phi (1 - f) theta keeps it standing."""
    f = [0.995]
    assert one_dof().run(f).fell
    held = one_dof(frictionloss=0.01).run(f, record=True)
    assert not held.fell
    # It moved a little and stuck: the push's energy went into friction.
    assert held.amplitude[0] < 0.01


def test_torque_limit_clamps_the_compensation() -> None:
    f = [1.5, 1.5, 1.0]
    exp_free = Experiment(ChainParams.make(2))
    assert not exp_free.run(f).fell
    limited = Experiment(ChainParams.make(2), ExperimentConfig(torque_limit=1e-3))
    result = limited.run(f, record=True)
    assert result.fell  # the motors cannot hold the gravity torque once the arm tips
    roomy = Experiment(ChainParams.make(2), ExperimentConfig(torque_limit=50.0))
    assert roomy.run(f).same_measurement(exp_free.run(f))


def test_delay_changes_the_run_and_batch_still_equals_single() -> None:
    base = one_dof(steps=2000)
    delayed = one_dof(steps=2000, delay=2)
    assert not base.run([1.2]).same_measurement(delayed.run([1.2]))
    factors = np.array([[1.2], [1.05], [0.97]])
    for f, b in zip(factors, mujoco_batch(delayed, factors), strict=True):
        assert b.same_measurement(delayed.run(f))


def test_sensor_noise_is_seeded_and_batch_equals_single() -> None:
    exp = Experiment(ChainParams.make(3), ExperimentConfig(steps=1500, angle_noise=1e-4, rate_noise=1e-4))
    f = np.array([1.2, 1.1, 1.3, 1.0, 1.0])
    a, b, c = exp.run(f, seed=1, record=True), exp.run(f, seed=1, record=True), exp.run(f, seed=2, record=True)
    assert a.same_measurement(b) and np.array_equal(a.qpos, b.qpos)
    assert not np.array_equal(a.qpos, c.qpos)
    batch = mujoco_batch(exp, np.tile(f, (3, 1)), seeds=[1, 2, 3], record=True)
    assert batch[0].same_measurement(a) and np.array_equal(batch[1].qpos, c.qpos)
    with pytest.raises(ValueError, match="give a seed for the noise"):
        exp.run(f)


def test_randomised_robots_are_seeded_and_the_optimum_stays_one() -> None:
    env = gym.make("OscId-2dof", randomize=0.2, steps=3000)
    robots = []
    for seed in (0, 0, 1):
        _, info = env.reset(seed=seed)
        robots.append(info["true_params"])
    assert robots[0] == robots[1] and robots[0] != robots[2]
    nominal = ChainParams.make(2)
    assert not np.allclose(robots[2]["masses"], nominal.masses)
    for seed in range(3):
        env.reset(seed=seed)
        *_, standing = env.step(np.array([1.01, 1.01, 1.0]))
        env.reset(seed=seed)
        *_, falling = env.step(np.array([0.99, 1.01, 1.0]))
        assert not standing["fell"] and falling["fell"]
        assert standing["true_params"] == env.unwrapped.params.as_dict()


def test_mujoco_instability_is_a_fall_not_noise_or_nan(capfd) -> None:
    """A push beyond MuJoCo's limits makes it warn; that is caught, never printed, never NaN."""
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=300), push=[1e11, 0.0])
    data = mujoco.MjData(exp.model)
    data.qvel[:] = exp.push
    with quiet_mujoco() as caught:
        mujoco.mj_step(exp.model, data)
    assert caught and "unstable" in caught[0]  # MuJoCo itself calls this unstable
    factors = np.array([[1.2, 1.2, 1.0], [1.1, 1.3, 1.0]])
    single = exp.run(factors[0])
    batch = mujoco_batch(exp, factors)
    assert single.fell and single.fall_step == 1 and batch[0].same_measurement(single)
    assert all(r.fell and np.all(np.isfinite(r.frequency)) and np.all(np.isfinite(r.amplitude)) for r in batch)
    out, err = capfd.readouterr()
    assert "WARNING" not in out + err


def test_hysteresis_makes_noisy_frequencies_honest() -> None:
    """With 1e-4 rad and rad/s of reading noise, the 3-sigma band keeps the 1-DOF
    frequency within 5% of the linear theory, where counting every sign change
    overestimates it several times near f = 1."""
    f = np.array([[1.1], [1.01], [1.001]])
    theory = [Experiment(ChainParams.make(1)).lumped.linear_frequencies(x)[0] for x in f]
    banded = one_dof(angle_noise=1e-4, rate_noise=1e-4).run_batch(f, seeds=[0, 1, 2])
    raw = one_dof(angle_noise=1e-4, rate_noise=1e-4, hysteresis=0.0).run_batch(f, seeds=[0, 1, 2])
    for b, w in zip(banded, theory, strict=True):
        assert b.frequency[0] == pytest.approx(w, rel=0.05)
    assert raw[2].frequency[0] > 2 * theory[2]


def test_torque_noise_is_seeded_separately_and_batch_equals_single() -> None:
    cfg = ExperimentConfig(steps=1500, torque_noise=1e-3)
    exp = Experiment(ChainParams.make(2), cfg)
    f = np.array([1.2, 1.1, 1.0])
    clean = Experiment(ChainParams.make(2), ExperimentConfig(steps=1500)).run(f, record=True)
    a, b = exp.run(f, seed=4, record=True), exp.run(f, seed=5, record=True)
    assert not np.array_equal(a.qpos, clean.qpos) and not np.array_equal(a.qpos, b.qpos)
    batch = mujoco_batch(exp, np.tile(f, (2, 1)), seeds=[4, 5], record=True)
    assert batch[0].same_measurement(a) and np.array_equal(batch[1].qpos, b.qpos)
    # Sensor and actuator noise together: still the same bits.
    both = Experiment(ChainParams.make(2), ExperimentConfig(steps=800, angle_noise=1e-4, torque_noise=1e-3, delay=1))
    pair = mujoco_batch(both, np.tile(f, (2, 1)), seeds=[7, 8])
    assert pair[1].same_measurement(both.run(f, seed=8))

"""Skipping the MuJoCo pipeline stages these chains never use changes no bit (`plant.protocol.unused_stages`)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams, load_model
from osc_env.plant.protocol import unused_stages

CONFIGS = {
    "default": {},
    "damping": {"damping": 0.05},
    "frictionloss": {"frictionloss": 0.02},
    "torque_limit": {"torque_limit": 3.0},
    "noise_delay": {"angle_noise": 1e-4, "rate_noise": 1e-4, "torque_noise": 1e-3, "delay": 2},
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_mj_step_is_bit_identical_without_unused_stages(name: str) -> None:
    cfg = ExperimentConfig(**CONFIGS[name])
    params = ChainParams.make(3, masses=[1.0, 0.7, 1.3], coms=[0.4, 0.6, 0.3])
    plain = load_model(params, **cfg.model_options())
    fast = load_model(params, **cfg.model_options())
    fast.opt.disableflags |= unused_stages(
        damping=cfg.damping,
        frictionloss=cfg.frictionloss,
        clamp=cfg.torque_limit is not None,
        limits=False,
        constraints=False,
    )
    assert fast.opt.disableflags != plain.opt.disableflags
    rng = np.random.default_rng(5)
    d_plain, d_fast = mujoco.MjData(plain), mujoco.MjData(fast)
    for d in (d_plain, d_fast):
        d.qpos[:] = [0.3, -0.2, 0.1]
        d.qvel[:] = [0.5, -1.0, 0.7]
    for _ in range(300):
        u = rng.normal(scale=4.0, size=3)
        d_plain.ctrl[:] = u
        d_fast.ctrl[:] = u
        mujoco.mj_step(plain, d_plain)
        mujoco.mj_step(fast, d_fast)
        assert np.array_equal(d_plain.qpos, d_fast.qpos) and np.array_equal(d_plain.qvel, d_fast.qvel)


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_engine_results_are_bit_identical_without_unused_stages(name: str) -> None:
    cfg = ExperimentConfig(steps=400, **CONFIGS[name])
    fast = Experiment(ChainParams.make(3), cfg)
    plain = Experiment(ChainParams.make(3), cfg)
    plain.model.opt.disableflags = load_model(ChainParams.make(3), **cfg.model_options()).opt.disableflags
    assert fast.model.opt.disableflags != plain.model.opt.disableflags
    f = np.ones((6, 5))
    f[:, :3] = np.linspace(0.97, 1.4, 6)[:, None]
    seeds = np.arange(6) if cfg.noisy else None
    for a, b in zip(
        fast.run_batch(f, seeds=seeds, record=True), plain.run_batch(f, seeds=seeds, record=True), strict=True
    ):
        assert a.same_measurement(b)
        assert np.array_equal(a.qpos, b.qpos) and np.array_equal(a.qvel, b.qvel)
    seed = 0 if cfg.noisy else None
    assert fast.run(f[2], seed=seed).same_measurement(plain.run(f[2], seed=seed))

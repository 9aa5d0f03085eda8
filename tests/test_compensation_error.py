"""The arms' headline metric, the gravity-compensation error, against MuJoCo's own gravity of scaled models."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import scaled_model

import osc_env
from osc_env.core.scoring import max_compensation_error

osc_env.register_envs()


def _mujoco_error(exp, factors, truth):  # noqa: ANN001, ANN202
    """max |gravity(answer) - gravity(truth)| / max |gravity(truth)| over the workspace, from MuJoCo's qfrc_bias at
    rest of model copies with the bodies scaled."""
    ids = exp.arm.body_ids
    models = [scaled_model(exp.model, ids, f) for f in (factors, truth)]
    datas = [mujoco.MjData(m) for m in models]
    diff, top = 0.0, 0.0
    for q in exp.arm.workspace():
        bias = []
        for m, d in zip(models, datas, strict=True):
            d.qpos[:], d.qvel[:] = q, 0.0
            mujoco.mj_forward(m, d)
            bias.append(d.qfrc_bias.copy())
        diff, top = max(diff, np.max(np.abs(bias[0] - bias[1]))), max(top, np.max(np.abs(bias[1])))
    return diff / top


@pytest.mark.parametrize("env_id", ["OscId-ur5e", "OscId-iiwa14"])
def test_the_compensation_error_is_mujocos_gravity_error_over_the_workspace(env_id):
    env = gym.make(env_id)
    env.reset(seed=0)
    exp = env.unwrapped.experiment
    rng = np.random.default_rng(3)
    for _ in range(3):
        f = rng.uniform(0.8, 1.2, exp.n)
        _, _, _, _, info = env.step(f)
        want = _mujoco_error(exp, f, np.ones(exp.n))
        assert info["max_compensation_error"] == pytest.approx(want, rel=1e-9)


def test_an_optimum_away_from_one_is_scored_against_it():
    exp = gym.make("OscId-iiwa14").unwrapped.experiment
    truth = np.linspace(0.7, 1.6, exp.n)
    f = truth * 1.01
    got = max_compensation_error(f, exp.workspace_torques, optimum=truth)
    assert got == pytest.approx(_mujoco_error(exp, f, truth), rel=1e-9)
    assert got == pytest.approx(0.01, rel=1e-9)  # a uniform 1% error is 1% of every torque
    assert max_compensation_error(truth, exp.workspace_torques, optimum=truth) == 0.0


def test_directions_gravity_does_not_see_cost_nothing():
    env = gym.make("OscId-ur5e")
    env.reset(seed=0)
    blind = env.unwrapped.gravity_blind  # the shoulder alone and the UR5e's d
    _, _, _, _, info = env.step(1.0 + 0.3 * blind.sum(axis=0) / np.sqrt(2))
    assert info["max_compensation_error"] < 1e-12
    assert info["max_gravity_error"] > 0.1  # the per-factor error does see it


def test_bad_inputs_are_one_line_errors():
    t = np.eye(3)
    with pytest.raises(ValueError, match=r"factors must have shape \(3,\)"):
        max_compensation_error(np.ones(2), t)
    with pytest.raises(ValueError, match="gravity torques are all zero"):
        max_compensation_error(np.ones(3), np.zeros((3, 4)))

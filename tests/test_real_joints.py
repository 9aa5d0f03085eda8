"""Real joints in the arm's plant: the model's own damping, friction and armature, per-joint overrides, substeps
and the per-experiment push (issue 26's plant options), each against MuJoCo run by hand or a one-line error."""

from __future__ import annotations

import copy
import re

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import scaled_model

import osc_env
from osc_env.arm.experiment import ArmExperiment
from osc_env.chain.experiment import Experiment
from osc_env.chain.robot import ChainParams
from osc_env.plant.config import ExperimentConfig
from search.objective import Objective

osc_env.register_envs()

#: A 3-link arm whose joints carry their own damping, friction loss and armature, as a third-party file would.
JOINTED = """
<mujoco>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="l1" pos="0 0 0">
      <joint name="j1" type="hinge" axis="0 1 0" damping="0.3" frictionloss="0.02" armature="0.01"/>
      <geom type="capsule" fromto="0 0 0 0 0 0.5" size="0.04" mass="2"/>
      <body name="l2" pos="0 0 0.5">
        <joint name="j2" type="hinge" axis="0 1 0" damping="0.2" frictionloss="0.01" armature="0.02"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.4" size="0.03" mass="1.5"/>
        <body name="l3" pos="0 0 0.4">
          <joint name="j3" type="hinge" axis="1 0 0" damping="0.1" frictionloss="0.005" armature="0.03"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.03" mass="1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""


def test_the_arm_keeps_its_models_own_joints_and_reports_them():
    env = gym.make("OscId-arm", model=JOINTED)
    _, info = env.reset(seed=0)
    joints = info["joints"]
    np.testing.assert_array_equal(joints["damping"], [0.3, 0.2, 0.1])
    np.testing.assert_array_equal(joints["frictionloss"], [0.02, 0.01, 0.005])
    np.testing.assert_array_equal(joints["armature"], [0.01, 0.02, 0.03])
    m = env.unwrapped.experiment.model
    np.testing.assert_array_equal(m.dof_damping, [0.3, 0.2, 0.1])  # what MuJoCo steps, not only what is reported
    _, _, _, _, step_info = env.step(np.full(3, 1.05))
    np.testing.assert_array_equal(step_info["joints"]["frictionloss"], [0.02, 0.01, 0.005])


def test_options_override_the_models_joints_for_all_or_per_joint():
    env = gym.make("OscId-arm", model=JOINTED, damping=0.0, frictionloss=[0.0, 0.1, 0.2], armature=[0.5, 0.6, 0.7])
    _, info = env.reset(seed=0)
    np.testing.assert_array_equal(info["joints"]["damping"], [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(info["joints"]["frictionloss"], [0.0, 0.1, 0.2])
    np.testing.assert_array_equal(info["joints"]["armature"], [0.5, 0.6, 0.7])
    np.testing.assert_array_equal(env.unwrapped.experiment.model.dof_armature, [0.5, 0.6, 0.7])


def test_the_shipped_arms_still_run_undamped_by_default():
    _, info = gym.make("OscId-ur5e").reset(seed=0)
    assert not info["joints"]["damping"].any() and not info["joints"]["frictionloss"].any()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"damping": [0.1, 0.2]}, r"damping must be one number or 3 \(one per joint\), got 2 numbers"),
        ({"frictionloss": [0.1, -1.0, 0.0]}, r"frictionloss\[1\] must be a finite number >= 0 N m, got -1.0"),
        ({"damping": []}, "damping must be one finite number >= 0 N m s/rad or one per joint, got an empty sequence"),
        ({"damping": "0.1"}, "damping must be a finite number >= 0 N m s/rad, got '0.1'"),
        ({"armature": [0.1, float("nan"), 0.1]}, r"armature\[1\] must be a finite number >= 0 kg m\^2, got nan"),
        ({"substeps": 0}, "substeps must be"),
        ({"substeps": 2.5}, "substeps must be"),
        ({"push": [0.0, 30.0, 0.0]}, "above the bound 1.57 rad/s .*give a smaller push"),
    ],
)
def test_bad_joint_options_are_one_line_errors(kwargs, message):
    with pytest.raises(ValueError, match=message) as err:
        gym.make("OscId-arm", model=JOINTED, **kwargs)
    assert "\n" not in str(err.value)


def test_the_planar_chain_refuses_per_joint_values_and_substeps():
    params = ChainParams.make(2)
    with pytest.raises(ValueError, match="damping per joint is for the arm envs"):
        Experiment(params, ExperimentConfig(damping=(0.1, 0.2)))
    with pytest.raises(ValueError, match="substeps is for the arm envs"):
        Experiment(params, ExperimentConfig(substeps=4))
    assert Experiment(params, ExperimentConfig(damping=None)).model.dof_damping.tolist() == [0.0, 0.0]


def _by_hand(exp: ArmExperiment, factors: np.ndarray, push: np.ndarray, steps: int, substeps: int) -> np.ndarray:
    """The experiment's true angles, (steps + 1, n), by a plain loop of mj_step: the compensation is the bias of
    MuJoCo's own model with the bodies scaled (`scaled_model`), computed once per control step and held over
    `substeps` steps of timestep / substeps."""
    plant = copy.deepcopy(exp.model)
    plant.opt.timestep = exp.config.timestep / substeps
    estimate = scaled_model(exp.model, exp.arm.body_ids, factors)
    d, e = mujoco.MjData(plant), mujoco.MjData(estimate)
    d.qpos[:] = exp.arm.pose.qpos
    d.qvel[:] = push
    out = [d.qpos.copy()]
    for _ in range(steps):
        e.qpos[:], e.qvel[:] = d.qpos, d.qvel
        mujoco.mj_forward(estimate, e)
        d.qfrc_applied[:] = e.qfrc_bias
        for _ in range(substeps):
            mujoco.mj_step(plant, d)
        out.append(d.qpos.copy())
    return np.array(out)


@pytest.mark.parametrize("substeps", [1, 4])
def test_substeps_step_the_plant_as_a_plain_mujoco_loop_with_the_compensation_held(substeps):
    steps = 300
    cfg = ExperimentConfig(steps=steps, substeps=substeps, damping=(0.3, 0.0, 0.1))
    exp = ArmExperiment(JOINTED, cfg)
    assert exp.model.opt.timestep == cfg.timestep  # the control period the searchers read stays the config's
    factors = np.array([1.2, 0.9, 1.1])
    push = np.array([0.0, 0.05, 0.02])
    r = exp.run(factors, push=push, record=True)
    assert not r.fell
    want = _by_hand(exp, factors, push, steps, substeps) - exp.arm.pose.qpos
    np.testing.assert_allclose(r.qpos, want, rtol=0, atol=1e-12)


def test_substeps_change_the_plant_not_only_the_bookkeeping():
    cfg = dict(steps=300, damping=0.0)
    factors = np.array([1.2, 0.9, 1.1])
    one = ArmExperiment(JOINTED, ExperimentConfig(**cfg)).run(factors, record=True)
    four = ArmExperiment(JOINTED, ExperimentConfig(substeps=4, **cfg)).run(factors, record=True)
    assert one.qpos.shape == four.qpos.shape  # readings at the control period in both
    assert np.max(np.abs(one.qpos - four.qpos)) > 1e-6


def test_a_push_per_experiment_reaches_the_plant_and_is_bounded():
    obj = Objective("OscId-arm", env_kwargs={"model": JOINTED, "frictionloss": 0.0, "damping": 0.0})
    exp = obj.experiment
    x = np.full((2, 3), 1.1)
    pushes = np.array([[0.0, 0.03, 0.0], [0.0, 0.0, 0.04]])
    out = obj.evaluate_batch(x, record=True, push=pushes)
    assert out.records is not None
    for rec, p in zip(out.records, pushes, strict=True):
        np.testing.assert_array_equal(rec.qvel[0], p)  # the first reading is the push (noiseless)
    direct = exp.run_batch(x, pushes=pushes)
    np.testing.assert_array_equal(out.values, [obj.value(r) for r in direct])
    assert obj.experiments == 2
    assert exp.max_push == pytest.approx(np.pi / 2)  # fall_window / 1 s
    with pytest.raises(ValueError, match=r"joint rate of 1.6 rad/s, above the bound 1.57 rad/s"):
        obj.evaluate_batch(x[:1], push=np.array([0.0, -1.6, 0.0]))
    assert obj.experiments == 2  # a refused batch runs and counts nothing


def test_a_stronger_push_escapes_static_friction_that_freezes_the_default_one():
    """UR5e with 0.01 N m of Coulomb friction: the default push (0.01 rad/s) never leaves static friction, so
    every joint reads 0 rad/s; a push within the bound makes the loaded joints oscillate."""
    obj = Objective("OscId-ur5e", env_kwargs={"frictionloss": 0.01, "steps": 1200})
    x = np.full((1, 6), 1.05)
    frozen = obj.run_batch(x)[0]
    assert not frozen.fell and not np.any(frozen.frequency)
    push = np.zeros(6)
    push[1] = 0.2
    moving = obj.run_batch(x, push=push)[0]
    assert not moving.fell
    assert np.count_nonzero(moving.frequency) >= 2


def test_response_fit_raises_the_push_only_when_its_readings_show_the_motion_held():
    """On the UR5e with 0.05 N m of friction the default push dies at once: response-fit's next push is 4x, up to
    the plant's bound, and its rows take friction in; without friction the push stays the plant's default."""
    pytest.importorskip("pinocchio")
    from search.registry import make_strategy
    from search.strategies.response_fit_arm import held

    pushes = {}
    for loss in (0.05, 0.0):
        obj = Objective("OscId-ur5e", env_kwargs={"frictionloss": loss, "steps": 600})
        n = obj.space.dim
        s = make_strategy("response-fit", space=obj.space, low=np.full(n, 0.8), high=np.full(n, 1.4), budget=3)
        seen: list = []

        def note(st, seen=seen):  # noqa: ANN001, ANN202
            seen.append(None if st.push() is None else st.push().copy())

        s.optimize(obj, callback=note)
        pushes[loss] = (seen, s._builder.friction)
    frictional, took = pushes[0.05]
    assert took
    default = Objective("OscId-ur5e").experiment.push
    grown = [p for p in frictional if p is not None]
    # the first record that showed the default push held (the 30-step probe may still slide through its second
    # half at the 10% it allows) grows it 4x
    np.testing.assert_allclose(grown[0], 4 * default)
    sizes = [float(np.max(np.abs(p))) for p in grown]
    assert sizes == sorted(sizes) and sizes[-1] <= Objective("OscId-ur5e").experiment.max_push
    assert pushes[0.0] == ([None, None, None], False)
    t = np.arange(600) / 60.0
    assert not held(0.01 * np.cos(t)[:, None] * np.ones((1, 3)))  # an oscillation that keeps its amplitude
    assert held(np.vstack([[0.01, 0.0], np.zeros((599, 2))]))  # a push that died at once


def test_the_fits_run_on_one_blas_thread_and_restore_the_limits():
    """Issue 29 item 3: inside a fit BLAS runs one thread (the simulation's threads keep the cores); after it the
    process's limits are as before."""
    from threadpoolctl import threadpool_info

    from search.response.threads import one_blas_thread

    before = [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]
    assert before  # numpy's BLAS is loaded
    with one_blas_thread():
        assert all(i["num_threads"] == 1 for i in threadpool_info() if i["user_api"] == "blas")
    assert [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"] == before


def test_a_huge_torque_noise_is_a_finite_band_not_an_overflow():
    """A torque noise of 1e300 N m made the meter's band raise OverflowError (its square left the float range);
    the jitter is computed in units of the larger noise: finite, and the same as before for ordinary values."""
    arm = ArmExperiment(JOINTED).arm
    f = np.ones((2, 3))
    huge = arm.rate_jitter(f, angle_noise=0.0, torque_noise=1e300, timestep=1 / 60)
    small = arm.rate_jitter(f, angle_noise=0.0, torque_noise=1.0, timestep=1 / 60)
    assert np.all(np.isfinite(huge))
    np.testing.assert_allclose(huge, 1e300 * small, rtol=1e-12)
    mi = np.linalg.inv(arm.mass_matrix())
    np.testing.assert_allclose(small[0], np.sqrt(np.diag(mi @ mi.T)) / 60, rtol=1e-12)
    assert not arm.rate_jitter(f, angle_noise=0.0, torque_noise=0.0, timestep=1 / 60).any()


def test_an_armature_option_is_the_model_compiled_with_that_armature():
    """armature= on a loaded model gives the plant MuJoCo would compile from the file with that armature: the same
    mass matrix and derived constants (`mj_setConst`), for `model=` and for a shipped `arm=` alike."""
    want = mujoco.MjModel.from_xml_string(re.sub(r'armature="[0-9.]+"', 'armature="0.4"', JOINTED))
    got = gym.make("OscId-arm", model=JOINTED, armature=0.4).unwrapped.experiment.model
    np.testing.assert_array_equal(got.dof_armature, want.dof_armature)
    np.testing.assert_allclose(got.dof_invweight0, want.dof_invweight0, rtol=1e-12)
    shipped = gym.make("OscId-ur5e", armature=0.3).unwrapped.experiment.model
    assert np.all(shipped.dof_armature == 0.3)
    with pytest.raises(ValueError, match="armature must be a finite number >= 0 kg m"):
        gym.make("OscId-ur5e", armature=-1.0)

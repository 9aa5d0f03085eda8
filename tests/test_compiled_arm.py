"""The compiled arm engine (`osc_env.arm.compiled`) against MuJoCo: its dynamics, and whole experiments.

The dynamics are checked against MuJoCo's own `qfrc_bias` and `mj_fullM` at
random states (and the estimate's bias against the `qfrc_bias` of MuJoCo's
model with the bodies scaled), the experiments against the MuJoCo engine
(`osc_env.arm.experiment._run`) on the shipped arms and on a third-party-like
MJCF (a welded pedestal, turned frames and inertias, a joint `ref`, a
jointless hand that is fused, a gripper held with `lock`), noise, delay,
damping and torque limit included: the same falls, their steps and reasons,
the same periods, and readings and frequencies equal to round-off grown over
the horizon.
"""

from __future__ import annotations

import copy

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import scaled_model

from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.compiled import arm_arrays, bias_and_mass, check_compiled_arm
from osc_env.arm.experiment import ArmExperiment
from osc_env.arm.kernels import estimate_bias
from osc_env.plant.config import ExperimentConfig

#: A third-party-like arm: a pedestal welded to the world, turned body frames and principal axes, a joint
#: with a `ref`, joint stops, armature and damping in the file, a jointless hand and a two-finger gripper
#: (a slide and a hinge) to be held with `lock`.
THIRD_PARTY = """
<mujoco model="thirdparty">
  <compiler angle="radian" inertiafromgeom="false"/>
  <default><joint armature="0.02" damping="0.5"/></default>
  <worldbody>
    <body name="pedestal" pos="0.1 -0.05 0.2" quat="0.9659 0 0 0.2588">
      <inertial pos="0 0 0" mass="4" diaginertia="0.1 0.1 0.1"/>
      <geom type="cylinder" size="0.05 0.1"/>
      <body name="link1" pos="0 0 0.15">
        <joint name="j1" axis="0 0 1" range="-3 3"/>
        <inertial pos="0.01 0 0.05" quat="0.98 0.1 0.1 0.1" mass="3.2" diaginertia="0.02 0.018 0.012"/>
        <body name="link2" pos="0 0.08 0.1" quat="0.7071 0.7071 0 0">
          <joint name="j2" axis="0 0 1" pos="0 0 0.01" ref="0.2" range="-0.4 0.9"/>
          <inertial pos="0.02 0.2 0.01" mass="2.5" diaginertia="0.05 0.01 0.045"/>
          <body name="link3" pos="0 0.4 0" quat="0.9239 0 0 0.3827">
            <joint name="j3" axis="0.1 0 1" range="-2 0.5"/>
            <inertial pos="0 0.15 0.02" quat="0.9 0 0.3 0.1" mass="1.6" diaginertia="0.02 0.004 0.019"/>
            <body name="link4" pos="0 0.3 0" quat="0.7071 -0.7071 0 0">
              <joint name="j4" axis="0 1 0"/>
              <inertial pos="0.01 0.01 0.06" mass="0.9" diaginertia="0.003 0.003 0.002"/>
              <body name="hand" pos="0 0 0.12" quat="0.9239 0.3827 0 0">
                <inertial pos="0 0 0.03" mass="0.5" diaginertia="0.001 0.0012 0.0008"/>
                <body name="finger_a" pos="0.02 0 0.05">
                  <joint name="fa" type="slide" axis="1 0 0" range="-0.01 0.04"/>
                  <inertial pos="0 0 0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                </body>
                <body name="finger_b" pos="-0.02 0 0.05">
                  <joint name="fb" axis="0 1 0" range="-0.5 0.5"/>
                  <inertial pos="0 0 0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
LOCK = ("fa", "fb")
ARMS = ("ur5e", "iiwa14", "third_party")
#: The compiled dynamics against MuJoCo's, absolute (N m and kg m^2; the arms' torques reach about 65 N m).
DYNAMICS = 1e-12
#: Readings (rad, rad/s) and frequencies (rad/s) over the horizon: MuJoCo's round-off and this engine's,
#: grown by the arm's own dynamics.
TRAJECTORY = 1e-9


def experiment(arm: str, **options: object) -> ArmExperiment:
    """The arm with `ExperimentConfig(**options)`."""
    cfg = ExperimentConfig(**options)  # type: ignore[arg-type]
    if arm == "third_party":
        return ArmExperiment(THIRD_PARTY, cfg, lock=LOCK)
    p = load_arm_params(arm)
    return ArmExperiment(make_arm_model(p), cfg, pose=p.get("upright_pose"), start=p.get("upright_start"))


def both(arm: str, **options: object) -> tuple[ArmExperiment, ArmExperiment]:
    return experiment(arm, engine="mujoco", **options), experiment(arm, engine="compiled", **options)


def standing(n: int) -> np.ndarray:
    """Factors at which every shipped arm stands: the truth, and bodies heavier by 2 to 30 percent."""
    rng = np.random.default_rng(7)
    return np.vstack([np.ones(n), np.full(n, 1.1), 1.02 + 0.28 * rng.random((2, n))])


def compare(mine: list, ref: list, tolerance: float = TRAJECTORY) -> None:  # noqa: ANN001
    """The same falls, periods and flags; readings, frequencies and amplitudes within `tolerance`."""
    for a, b in zip(mine, ref, strict=True):
        assert (a.fell, a.fall_step, a.steps_run, a.fall_reason) == (b.fell, b.fall_step, b.steps_run, b.fall_reason)
        np.testing.assert_array_equal(a.periods, b.periods)
        np.testing.assert_array_equal(a.below_one_period, b.below_one_period)
        np.testing.assert_allclose(a.frequency, b.frequency, rtol=0, atol=tolerance)
        np.testing.assert_allclose(a.amplitude, b.amplitude, rtol=0, atol=tolerance)
        if a.qpos is not None:
            assert a.qpos.shape == b.qpos.shape
            np.testing.assert_allclose(a.qpos, b.qpos, rtol=0, atol=tolerance)
            np.testing.assert_allclose(a.qvel, b.qvel, rtol=0, atol=tolerance)


@pytest.mark.parametrize("arm", ARMS)
def test_bias_and_mass_equal_mujocos_at_random_states(arm: str) -> None:
    exp = experiment(arm, damping=0.2)
    m, n, ids = exp.model, exp.n, exp.arm.body_ids
    rng = np.random.default_rng(3)
    q, v = rng.uniform(-np.pi, np.pi, (6, n)), rng.uniform(-3.0, 3.0, (6, n))
    f = rng.uniform(0.5, 2.5, (6, n))
    bias, est, mass = bias_and_mass(arm_arrays(m, ids), q, v, f - 1.0)
    d = mujoco.MjData(m)
    for s in range(len(q)):
        d.qpos[:], d.qvel[:] = q[s], v[s]
        mujoco.mj_forward(m, d)
        full = np.zeros((n, n))
        mujoco.mj_fullM(m, d, full)
        np.testing.assert_allclose(bias[s], d.qfrc_bias, rtol=0, atol=DYNAMICS)
        np.testing.assert_allclose(mass[s], full, rtol=0, atol=DYNAMICS)
        # the estimate's bias is MuJoCo's of the model whose bodies are scaled by f (and compensate's)
        scaled = scaled_model(m, ids, f[s])
        ds = mujoco.MjData(scaled)
        ds.qpos[:], ds.qvel[:] = q[s], v[s]
        mujoco.mj_forward(scaled, ds)
        np.testing.assert_allclose(est[s], ds.qfrc_bias, rtol=0, atol=DYNAMICS)
        np.testing.assert_allclose(est[s], estimate_bias(m, d, ids, f[s]), rtol=0, atol=DYNAMICS)
    assert np.all(np.abs(bias) > 0) and np.any(np.diag(mass[0]) > 0)


@pytest.mark.parametrize("arm", ARMS)
def test_experiments_equal_the_mujoco_engines_over_the_default_horizon(arm: str) -> None:
    ref, mine = both(arm)
    f = standing(ref.n)
    a, b = mine.run_batch(f, record=True), ref.run_batch(f, record=True)
    assert not any(r.fell for r in b) and a[0].steps_run == 5000
    if arm == "third_party":  # its file's own joint damping and armature run (the config leaves them as they are)
        assert np.all(mine.model.dof_damping == 0.5) and np.all(mine.model.dof_armature == 0.02)
    assert any(np.any(r.frequency > 0) for r in b)  # something oscillated and was measured
    compare(a, b)


@pytest.mark.parametrize("arm", ARMS)
def test_falls_in_the_box_are_the_mujoco_engines(arm: str) -> None:
    """Factors drawn in the box: the same falls at the same steps for the same reasons (energy and joint stops)."""
    ref, mine = both(arm, steps=1500)
    rng = np.random.default_rng(11)
    f = np.vstack([rng.uniform(0.5, 1.0, (6, ref.n)), rng.uniform(0.5, 2.5, (6, ref.n))])
    a, b = mine.run_batch(f, record=True), ref.run_batch(f, record=True)
    reasons = {r.fall_reason for r in b}
    assert None in reasons and ("limit" if arm == "third_party" else "energy") in reasons
    for x, y in zip(a, b, strict=True):
        assert (x.fall_step, x.fall_reason) == (y.fall_step, y.fall_reason)
    compare(a, b)


@pytest.mark.parametrize(
    "options",
    [
        {"angle_noise": 1e-4, "rate_noise": 1e-4, "torque_noise": 1e-3},
        {"angle_noise": 1e-5, "delay": 2, "damping": 0.05, "torque_limit": 20.0},
    ],
    ids=["noise", "delay-damping-limit"],
)
@pytest.mark.parametrize("arm", ["ur5e", "third_party"])
def test_noise_delay_damping_and_limit_as_the_mujoco_engine(arm: str, options: dict) -> None:
    ref, mine = both(arm, steps=2000, **options)
    f = standing(ref.n)
    seeds = [5, 6, 7, 8]
    a, b = mine.run_batch(f, seeds=seeds, record=True), ref.run_batch(f, seeds=seeds, record=True)
    compare(a, b)


def test_a_blow_up_is_the_same_nonfinite_fall() -> None:
    """Torques of 1e12 N m give an acceleration MuJoCo warns about: "nonfinite" at step 1."""
    ref, mine = both("ur5e", steps=50, torque_noise=1e12)
    f = standing(ref.n)
    a, b = mine.run_batch(f, seeds=[1, 2, 3, 4]), ref.run_batch(f, seeds=[1, 2, 3, 4])
    falls = [(x.fall_step, x.fall_reason) for x in a]
    assert falls == [(y.fall_step, y.fall_reason) for y in b] == [(1, "nonfinite")] * 4


def test_batch_equals_single_runs_and_thread_counts_to_the_bit() -> None:
    mine = experiment("iiwa14", steps=600, angle_noise=1e-4)
    f = standing(mine.n)
    seeds = [1, 2, 3, 4]
    one = mine.run_batch(f, seeds=seeds, nthread=1)
    two = mine.run_batch(f, seeds=seeds, nthread=2)
    singles = [mine.run(row, seed=s) for row, s in zip(f, seeds, strict=True)]
    for x, y, z in zip(one, two, singles, strict=True):
        assert x.same_measurement(y) and x.same_measurement(z)


def test_substeps_are_mujoco_steps_of_the_shorter_timestep_with_the_torque_held() -> None:
    """k substeps per control step against a plain loop of MuJoCo steps on a model copy with timestep dt / k, and
    against the MuJoCo engine's substeps."""
    k, steps = 3, 400
    mine = experiment("ur5e", steps=steps, substeps=k, engine="compiled")
    f = np.array([1.0, 1.2, 1.1, 1.3, 1.05, 1.15])
    got = mine.run(f, record=True)
    m = copy.deepcopy(mine.model)
    m.opt.timestep = mine.config.timestep / k
    d = mujoco.MjData(m)
    d.qpos[:], d.qvel[:] = mine.arm.pose.qpos, mine.push
    mujoco.mj_forward(m, d)
    ids = mine.arm.body_ids
    want = [np.array(d.qpos)]
    for _ in range(steps):
        d.qfrc_applied[:] = estimate_bias(m, d, ids, f)
        for _ in range(k):
            mujoco.mj_step(m, d)
        mujoco.mj_forward(m, d)
        want.append(np.array(d.qpos))
    np.testing.assert_allclose(got.qpos, np.array(want) - mine.arm.pose.qpos, rtol=0, atol=TRAJECTORY)
    compare([got], [experiment("ur5e", steps=steps, substeps=k).run(f, record=True)])
    # and they are not the plain step's
    plain = experiment("ur5e", steps=steps, engine="compiled").run(f, record=True)
    assert np.max(np.abs(plain.qpos - got.qpos)) > 1e3 * TRAJECTORY


def test_the_arm_env_runs_on_the_compiled_engine() -> None:
    envs = [gym.make("OscId-ur5e", engine=e, steps=800) for e in ("mujoco", "compiled")]
    obs = []
    for env in envs:
        env.reset(seed=0)
        action = np.full(env.action_space.shape, 1.1, dtype=env.action_space.dtype)
        obs.append(env.step(action)[0])
        env.close()
    np.testing.assert_allclose(obs[1], obs[0], rtol=0, atol=1e-9)


def test_what_it_cannot_reproduce_is_refused_in_one_line() -> None:
    exp = experiment("ur5e")
    pose, base = exp.arm.pose.qpos, exp.model
    cases = []
    m = copy.deepcopy(base)
    m.dof_frictionloss[2] = 0.1
    cases.append((m, "frictionloss"))
    m = copy.deepcopy(base)
    m.opt.integrator = int(mujoco.mjtIntegrator.mjINT_RK4)
    cases.append((m, "integrators"))
    m = copy.deepcopy(base)
    m.body_gravcomp[exp.arm.body_ids[1]] = 1.0
    cases.append((m, "gravity compensation"))
    m = copy.deepcopy(base)
    m.opt.density = 1.2
    cases.append((m, "fluid"))
    for model, what in cases:
        with pytest.raises(ValueError, match=what) as info:
            check_compiled_arm(model, pose=pose, limits_active=False)
        assert "use engine='mujoco'" in str(info.value) and "\n" not in str(info.value)
    third = experiment("third_party")
    m = copy.deepcopy(third.model)
    m.jnt_margin[1] = third.arm.pose.qpos[1] - m.jnt_range[1, 0] + 1e-3  # the pose inside j2's margin
    with pytest.raises(ValueError, match="'j2' at .* margin.*limit constraint"):
        check_compiled_arm(m, pose=third.arm.pose.qpos, limits_active=True)
    check_compiled_arm(third.model, pose=third.arm.pose.qpos, limits_active=True)  # as loaded: accepted
    slide = mujoco.MjModel.from_xml_string(
        '<mujoco><worldbody><body><joint type="slide"/><geom size=".1"/></body></worldbody></mujoco>'
    )
    with pytest.raises(ValueError, match="hinge joints only"):
        check_compiled_arm(slide, pose=np.zeros(1), limits_active=False)
    for options in ({"integrator": "rk4"}, {"integrator": "implicit"}, {"frictionloss": 0.1}):
        with pytest.raises(ValueError, match="use engine='mujoco'"):
            ExperimentConfig(engine="compiled", **options)  # type: ignore[arg-type]


def test_the_chunking_changes_no_bit(monkeypatch: pytest.MonkeyPatch) -> None:
    """Small batches run in longer chunks than the MuJoCo engine's 256 steps: the same results to the bit."""
    from osc_env.arm import compiled
    from osc_env.plant.protocol import CHUNK

    mine = experiment("ur5e", steps=1500, angle_noise=1e-4, rate_noise=1e-4, torque_noise=1e-3, engine="compiled")
    f = np.vstack([standing(mine.n), np.full((1, mine.n), 0.7)])
    seeds = [1, 2, 3, 4, 5]
    long = mine.run_batch(f, seeds=seeds, record=True)
    monkeypatch.setattr(compiled, "SPAN", CHUNK)  # 256-step chunks, the MuJoCo engine's
    short = mine.run_batch(f, seeds=seeds, record=True)
    assert long[-1].fell and not long[0].fell
    for x, y in zip(long, short, strict=True):
        assert x.same_measurement(y) and np.array_equal(x.qpos, y.qpos) and np.array_equal(x.qvel, y.qvel)


def test_the_push_drift_rule_at_a_narrow_window_is_the_mujoco_engines() -> None:
    """At fall_window 0.5 the push's own drift at f = 1 leaves the fall rule within the horizon (`drift_exit`):
    from there a flagged state stands if it is inside with that drift taken off (`drift_clears`), in both engines."""
    from osc_env.arm.steps import drift_exit

    ref, mine = both("ur5e", fall_window=0.5)
    exit_step = drift_exit(
        ref.fall_rule, ref.model, ref.arm.body_ids, ref.arm.pose.qpos, ref.push, ref.config.timestep, 5000
    )
    assert exit_step <= 5000  # the drift does leave the rule: the clearing path runs
    f = np.vstack([np.ones(ref.n), np.full(ref.n, 1.001), np.full(ref.n, 0.999)])
    a, b = mine.run_batch(f, record=True), ref.run_batch(f, record=True)
    assert not b[0].fell and b[2].fell
    compare(a, b)
    again = mine.run_batch(f, record=True)  # the drift's exit step found once per push, kept: the same bits
    assert all(x.same_measurement(y) and np.array_equal(x.qpos, y.qpos) for x, y in zip(a, again, strict=True))

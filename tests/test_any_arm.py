"""Any arm as its authors ship it (docs/method.md section 10): a small third-party-style MJCF written here.

The model has a jointless base on the world, a mesh (OBJ) in a subfolder, a
jointless hand with a site and a camera, a two-finger gripper coupled by an
equality constraint, actuators of several kinds, a sensor and a keyframe.
Checked against independent answers: MuJoCo's own bias of the unfused file,
Pinocchio's RNEA built from the same file, and the linear theory.
"""

from __future__ import annotations

import math
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from osc_env.arm.experiment import ArmExperiment
from osc_env.arm.load import MAX_JOINTS, load_mjcf
from osc_env.arm.model import ArmModel, resolution
from osc_env.arm.pose import wrap
from osc_env.plant.config import ExperimentConfig

FINGERS = ["finger_l", "finger_r"]
CUBE = [(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1), (-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]
FACES = [(1, 2, 3), (1, 3, 4), (5, 7, 6), (5, 8, 7), (1, 5, 6), (1, 6, 2), (2, 6, 7), (2, 7, 3), (3, 7, 8)]
FACES += [(3, 8, 4), (4, 8, 5), (4, 5, 1)]


def arm_xml(
    *,
    link2_quat: str = "1 0 0 0",
    j2_range: str = "-2 2",
    j3_range: str = "-2.5 2.5",
    tip_mass: float | None = None,
    extra: str = "",
    link3: str = "",
) -> str:
    """The test arm: 3 hinges (a vertical one, then two pitch joints), a jointless hand and a 2-finger gripper."""
    tip = ""
    if tip_mass is not None:
        tip = (
            '<body name="tip" pos="0 0 0.1"><joint name="j4" axis="1 0 0"/>'
            f'<inertial pos="0 0 0.1" mass="{tip_mass!r}" diaginertia="1e-9 1e-9 1e-9"/></body>'
        )
    return f"""<mujoco model="testarm">
  <compiler angle="radian" meshdir="meshes" autolimits="true"/>
  <option timestep="0.002"/>
  <asset><mesh name="hand" file="hand.obj"/></asset>
  <default><joint damping="0.5" armature="0.05"/></default>
  <worldbody>
    <body name="base" pos="0 0 0.1">
      <inertial pos="0 0 0" mass="2" diaginertia="0.01 0.01 0.01"/>
      <geom type="cylinder" size="0.06 0.05" rgba="0.2 0.2 0.2 1"/>
      <body name="link1" pos="0 0 0.1">
        <joint name="j1" axis="0 0 1" range="-3 3"/>
        <inertial pos="0.01 0 0.1" mass="1.5" diaginertia="0.02 0.02 0.005"/>
        <geom type="capsule" fromto="0 0 0 0 0 0.2" size="0.04" rgba="0.9 0.3 0.1 1"/>
        <body name="link2" pos="0 0 0.2" quat="{link2_quat}">
          <joint name="j2" axis="0 1 0" range="{j2_range}"/>
          <inertial pos="0 0.01 0.15" mass="1.2" diaginertia="0.015 0.015 0.004"/>
          <geom type="capsule" fromto="0 0 0 0 0 0.3" size="0.035" rgba="0.9 0.3 0.1 1"/>
          <body name="link3" pos="0 0 0.3" quat="0.9238795 0 0 0.3826834">
            <joint name="j3" axis="0 1 0" range="{j3_range}" {link3}/>
            <inertial pos="0.005 0 0.12" quat="0.96 0.1 0.2 0.15" mass="0.8" diaginertia="0.008 0.007 0.002"/>
            <geom type="capsule" fromto="0 0 0 0 0 0.25" size="0.03" rgba="0.9 0.3 0.1 1"/>
            <body name="hand" pos="0 0 0.25">
              <inertial pos="0 0.002 0.03" mass="0.4" diaginertia="0.001 0.0012 0.0008"/>
              <geom type="mesh" mesh="hand" rgba="0.9 0.3 0.1 1"/>
              <camera name="wrist" pos="0 0.05 0" xyaxes="1 0 0 0 0 1"/>
              <site name="tcp" pos="0 0 0.08"/>
              <body name="left" pos="0.02 0 0.06">
                <joint name="finger_l" axis="0 1 0" range="0 0.5"/>
                <inertial pos="0 0 0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                <geom type="box" size="0.005 0.01 0.02"/>
              </body>
              <body name="right" pos="-0.02 0 0.06">
                <joint name="finger_r" axis="0 1 0" range="-0.5 0"/>
                <inertial pos="0 0 0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
                <geom type="box" size="0.005 0.01 0.02"/>
              </body>
              {tip}
            </body>
          </body>
        </body>
      </body>
    </body>
    <camera name="overview" pos="2 -2 1.5" xyaxes="1 1 0 -0.3 0.3 1"/>
  </worldbody>
  <equality><joint joint1="finger_l" joint2="finger_r" polycoef="0 -1 0 0 0"/></equality>
  <actuator>
    <position joint="j1" kp="100"/><velocity joint="j2" kv="10"/><motor joint="j3"/>
    <position joint="finger_l" kp="10"/>
  </actuator>
  <sensor><framepos objtype="site" objname="tcp"/></sensor>
  <keyframe><key name="home" qpos="0.3 0.2 -0.4 0.1 -0.1{" 0" if tip_mass is not None else ""}"/></keyframe>
  {extra}
</mujoco>
"""


def write_arm(folder: Path, **kwargs: object) -> Path:
    """The test arm's file, with its mesh in meshes/ beside it."""
    (folder / "meshes").mkdir(parents=True, exist_ok=True)
    s = 0.03
    obj = "".join(f"v {s * a} {s * b} {2 * s * c}\n" for a, b, c in CUBE) + "".join(
        f"f {a} {b} {c}\n" for a, b, c in FACES
    )
    (folder / "meshes" / "hand.obj").write_text(obj)
    path = folder / "arm.xml"
    path.write_text(arm_xml(**kwargs))  # type: ignore[arg-type]
    return path


@pytest.fixture(scope="module")
def arm_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_arm(tmp_path_factory.mktemp("arm"))


def test_a_path_loads_with_its_mesh_fused_and_the_gripper_locked(arm_path: Path) -> None:
    m = load_mjcf(arm_path, lock=FINGERS)
    names = [m.body(b).name for b in range(m.nbody)]
    assert names == ["world", "link1", "link2", "link3"]  # base into the world; hand and fingers into link3
    assert m.njnt == 3 and m.nu == 0 and m.nsensor == 0 and m.nmesh == 1 and m.ncam == 2
    assert math.isclose(m.body_mass[3], 0.8 + 0.4 + 0.05 + 0.05, rel_tol=1e-12)
    np.testing.assert_array_equal(m.key_qpos, [[0.3, 0.2, -0.4]])  # the keyframe, for the chain's joints


def test_text_needs_its_assets_folder_or_says_to_pass_the_path(arm_path: Path) -> None:
    text = arm_path.read_text()
    with pytest.raises(ValueError, match=r"hand\.obj.*given as text: pass the MJCF file's path.*assets="):
        load_mjcf(text, lock=FINGERS)
    a, b = load_mjcf(text, lock=FINGERS, assets=arm_path.parent), load_mjcf(arm_path, lock=FINGERS)
    assert np.array_equal(a.body_mass, b.body_mass) and np.array_equal(a.mesh_vert, b.mesh_vert)


def test_an_unlocked_branch_names_lock_and_the_joints(arm_path: Path) -> None:
    with pytest.raises(ValueError, match=r"branches below body 'link3'.*lock=\['finger_l', 'finger_r'\]"):
        load_mjcf(arm_path)


def _states(n_chain: int, count: int = 5) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(7)
    return [(rng.uniform(-1.5, 1.5, n_chain), rng.uniform(-2, 2, n_chain)) for _ in range(count)]


def test_the_fused_model_has_the_shipped_files_bias_and_inertia(arm_path: Path) -> None:
    """The locked fingers at their reference, at rest: the original file's qfrc_bias and mass matrix, chain part."""
    fused = load_mjcf(arm_path, lock=FINGERS)
    orig = mujoco.MjModel.from_xml_path(str(arm_path))
    df, do = mujoco.MjData(fused), mujoco.MjData(orig)
    for q, v in _states(3):
        df.qpos[:], df.qvel[:] = q, v
        do.qpos[:] = np.concatenate([q, [0.0, 0.0]])
        do.qvel[:] = np.concatenate([v, [0.0, 0.0]])
        mujoco.mj_forward(fused, df)
        mujoco.mj_forward(orig, do)
        np.testing.assert_allclose(df.qfrc_bias, do.qfrc_bias[:3], rtol=1e-12, atol=1e-12)
        Mf, Mo = np.zeros((3, 3)), np.zeros((5, 5))
        mujoco.mj_fullM(fused, df, Mf)
        mujoco.mj_fullM(orig, do, Mo)
        np.testing.assert_allclose(Mf, Mo[:3, :3], rtol=1e-12, atol=1e-14)


def test_the_bias_matches_pinocchios_rnea_built_from_the_same_file(arm_path: Path) -> None:
    pin = pytest.importorskip("pinocchio")
    pm = pin.buildModelFromMJCF(str(arm_path))
    pd = pm.createData()
    assert list(pm.names)[1:] == ["j1", "j2", "j3", *FINGERS]
    fused = load_mjcf(arm_path, lock=FINGERS)
    d = mujoco.MjData(fused)
    for q, v in _states(3):
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(fused, d)
        tau = pin.rnea(pm, pd, np.concatenate([q, [0, 0]]), np.concatenate([v, [0, 0]]), np.zeros(5))
        np.testing.assert_allclose(d.qfrc_bias, tau[:3], rtol=1e-9, atol=1e-9 * np.max(np.abs(tau)))


@pytest.mark.parametrize(
    "extra, link3, match",
    [
        ("", 'stiffness="3"', r"joint 'j3' has stiffness 3"),
        ('<equality><weld body1="link2"/></equality>', "", r"equality constraint 1 \(unnamed\) \(weld to the world\)"),
        (
            '<tendon><fixed name="couple"><joint joint="j2" coef="1"/><joint joint="j3" coef="1"/></fixed></tendon>',
            "",
            "tendon 'couple' acts on the chain",
        ),
        ('<option density="1.2"/>', "", r"fluid forces \(option density=1.2"),
        ('<option wind="0 1 0"/>', "", r"fluid forces.*wind=\[0.0, 1.0, 0.0\]"),
    ],
)
def test_what_the_experiment_cannot_honour_is_refused_by_name(
    tmp_path: Path, extra: str, link3: str, match: str
) -> None:
    path = write_arm(tmp_path, extra=extra, link3=link3)
    with pytest.raises(ValueError, match=match):
        load_mjcf(path, lock=FINGERS)


def test_gravcomp_an_unnamed_slide_and_a_long_chain_are_refused(tmp_path: Path) -> None:
    path = write_arm(tmp_path)
    with pytest.raises(ValueError, match=r"body 'link2' has gravcomp=1"):
        load_mjcf(path.read_text().replace('<body name="link2"', '<body gravcomp="1" name="link2"'), lock=FINGERS,
                  assets=tmp_path)  # fmt: skip
    slide = '<mujoco><worldbody><body><joint type="slide"/><geom size="0.1"/></body></worldbody></mujoco>'
    with pytest.raises(ValueError, match=r"joint 0 \(unnamed\) is a slide joint, not a hinge"):
        load_mjcf(slide)
    links = "".join('<body pos="0 0 0.1"><joint axis="0 1 0"/><geom size="0.01"/>' for _ in range(MAX_JOINTS + 1))
    with pytest.raises(ValueError, match=f"{MAX_JOINTS + 1} joints; at most {MAX_JOINTS}"):
        load_mjcf(f"<mujoco><worldbody>{links}{'</body>' * (MAX_JOINTS + 1)}</worldbody></mujoco>")


def test_mujocos_compile_errors_reach_the_user_whole() -> None:
    bad = '<mujoco><worldbody><body><joint axis="0 0 0"/><geom size="1"/></body></worldbody></mujoco>'
    with pytest.raises(ValueError, match=r"axis too small in joint\nElement name '', id 0, line 1"):
        load_mjcf(bad)


def test_poses_not_finite_or_beyond_two_turns_are_refused(arm_path: Path) -> None:
    m = load_mjcf(arm_path, lock=FINGERS)
    for bad, match in (([0, 0, np.nan], "finite"), ([0, 0, 1e15], "within 2 turns"), ([0, 0], "3 finite")):
        with pytest.raises(ValueError, match=match):
            ArmModel(m, pose=bad)


def test_angles_wrap_into_the_range_or_a_half_turn_either_side() -> None:
    lo, hi = np.array([-1.0, 4.0, -np.inf]), np.array([1.0, 7.0, np.inf])
    limited = np.array([True, True, False])
    q = wrap(np.array([2 * np.pi + 0.5, 5.0 - 2 * np.pi, -205.774]), lo, hi, limited)
    np.testing.assert_allclose(q, [0.5, 5.0, -205.774 + 66 * np.pi], atol=1e-12)
    assert -np.pi < q[2] <= np.pi


def test_a_hanging_zero_pose_is_stretched_up_and_the_pose_is_solved_to_1e_12(tmp_path: Path) -> None:
    """link2 turned upside down: q = 0 hangs the arm, the keyframe and zeros fail, the stretched-up start stands."""
    path = write_arm(tmp_path, link2_quat="0 0 1 0", j2_range="-4 4")
    arm = ArmModel(load_mjcf(path, lock=FINGERS))
    assert "stretched up" in arm.pose.source, arm.pose.source
    assert arm.pose.residual <= 1e-12 * arm.gravity_scale()
    assert arm.stands_up(arm.pose.qpos) and abs(abs(arm.pose.qpos[1]) - np.pi) < 0.2  # link2 flipped back up


def test_when_no_start_stands_the_error_lists_what_was_tried(tmp_path: Path) -> None:
    """The same arm with j2 limited to [-2, 2]: upright needs j2 near pi, outside the range."""
    path = write_arm(tmp_path, link2_quat="0 0 1 0")
    with pytest.raises(ValueError, match=r"no upright equilibrium found \(tried start: .*hangs; keyframe: .*hangs; "
                       r"zeros: .*hangs; stretched up: .* outside its range.*joint_limits='disable'"):  # fmt: skip
        ArmModel(load_mjcf(path, lock=FINGERS), start=[0, 0.1, 0])


def test_a_micro_gram_body_is_not_identifiable_on_the_experiments_resolution(tmp_path: Path) -> None:
    m = load_mjcf(write_arm(tmp_path, tip_mass=1e-6), lock=FINGERS)
    arm = ArmModel(m)
    assert arm.factor_names == ["link1", "link2", "link3", "tip"]
    norms = np.linalg.norm(arm.G.reshape(4, -1), axis=1)
    assert norms[3] > 1e-6 * norms.max()  # round-off would have called it seen
    assert arm.reach[3] < resolution(5000 / 60) <= arm.reach[1:3].min()
    assert arm.identifiable.tolist() == [False, True, True, False]


@pytest.mark.slow  # 7 s; the env test below keeps stand at 1.0 / fall at 0.99 in the default run
def test_the_test_arm_stands_at_1_falls_at_0_99_and_grows_at_1_01(arm_path: Path) -> None:
    exp = ArmExperiment(load_mjcf(arm_path, lock=FINGERS), ExperimentConfig(steps=3000))
    one, up, down = exp.run_batch(np.array([[1.0] * 3, [1.01] * 3, [0.99] * 3]))
    assert not one.fell and not up.fell and down.fell
    assert np.all(one.frequency == 0) and np.all(one.periods == 0)
    growth = exp.arm.linear_growth(np.full(3, 1.01))
    lam = exp.arm.linear_modes(np.full(3, 1.01))[0]
    np.testing.assert_allclose(growth, np.sqrt(np.maximum(-lam, 0)))
    # K(0.99) = -K(1.01): below 1 every spring turns over into a growing mode of the same rate
    np.testing.assert_allclose(np.sort(exp.arm.linear_growth(np.full(3, 0.99))), np.sort(np.sqrt(np.maximum(lam, 0))))


def test_parameter_files_name_a_missing_field_and_their_names_are_escaped() -> None:
    import copy

    from osc_env.arm.build import load_arm_params, make_arm_model

    params = copy.deepcopy(load_arm_params("ur5e"))
    del params["bodies"][3]["pos"]
    with pytest.raises(ValueError, match=r"^arm parameters: body 3 \('wrist_1_link'\) has no field 'pos'"):
        make_arm_model(params)
    params = copy.deepcopy(load_arm_params("ur5e"))
    params["bodies"][3]["parent"] = "nowhere"
    with pytest.raises(ValueError, match="parent 'nowhere', which is neither 'base' nor a body"):
        make_arm_model(params)
    params = copy.deepcopy(load_arm_params("ur5e"))
    odd = 'fore<arm> "link" & co'
    params["bodies"][2]["name"] = params["bodies"][3]["parent"] = odd
    params["bodies"][2]["joint"]["name"] = "elbow's <joint>"
    m = load_mjcf(make_arm_model(params))
    assert m.body(3).name == odd and m.joint(2).name == "elbow's <joint>"


def _env(path: Path, **kwargs: object) -> gym.Env:
    return gym.make("OscId-arm", model=str(path), lock=FINGERS, **kwargs)


def test_the_env_stands_at_1_with_the_best_reward_and_falls_at_0_99_on_energy(arm_path: Path) -> None:
    env = _env(arm_path, steps=3000)
    env.reset(seed=0)
    r1, i1 = env.step(np.ones(3))[1::3]
    r101, i101 = env.step(np.full(3, 1.01))[1::3]
    r099, i099 = env.step(np.full(3, 0.99))[1::3]
    assert not i1["fell"] and i1["fall_reason"] is None and r1 >= r101 and not i101["fell"]
    assert i099["fell"] and i099["fall_reason"] == "energy" and r099 < r101
    u = env.unwrapped
    np.testing.assert_array_equal(i101["linear_growth"], u.linear_growth(np.full(3, 1.01)))
    np.testing.assert_array_equal(u.linear_growth(np.ones(3)), np.zeros(3))  # f = 1: K = 0, nothing grows


def test_a_body_below_1_leaning_on_a_joint_stop_has_fallen_on_the_limit(tmp_path: Path) -> None:
    """j2 and j3 limited to +-0.2 rad: link3 at 0.97 tips onto the stops, which hold it; before the stop rule it
    read as standing, at 59 rad/s with 468 periods. Without limits the same arm falls on the energy rule, later."""
    path = write_arm(tmp_path, j2_range="-0.2 0.2", j3_range="-0.2 0.2")
    action = np.array([1.0, 1.0, 0.97])
    limited = _env(path, steps=3000)
    limited.reset(seed=0)
    info = limited.step(action)[4]
    free = _env(path, steps=3000, joint_limits="disable")
    free.reset(seed=0)
    info_free = free.step(action)[4]
    assert info["fell"] and info["fall_reason"] == "limit", info
    assert info_free["fell"] and info_free["fall_reason"] == "energy" and info_free["fall_step"] > info["fall_step"]


def test_a_frame_shows_the_arm_from_our_camera_or_the_models_by_name(arm_path: Path) -> None:
    env = _env(arm_path, steps=50, render_mode="rgb_array", width=120, height=120)
    env.reset(seed=0)
    frame = env.render().astype(int)
    r, g, b = frame[..., 0], frame[..., 1], frame[..., 2]
    orange = (r > 60) & (r > 1.6 * g) & (r > 2 * b)  # the links' colour, 0.9 0.3 0.1, lit
    assert orange.mean() > 0.01, orange.mean()
    wrist = _env(arm_path, steps=50, render_mode="rgb_array", width=120, height=120, camera="overview")
    wrist.reset(seed=0)
    assert wrist.render().std() > 0
    with pytest.raises(ValueError, match=r"no camera 'side'; its cameras are \['overview', 'wrist'\]"):
        _env(arm_path, render_mode="rgb_array", camera="side")


def test_an_experiment_too_short_to_resolve_any_body_says_how_long_it_must_be(arm_path: Path) -> None:
    with pytest.raises(ValueError, match=r"nothing to identify; an experiment of at least \d+ steps"):
        ArmExperiment(load_mjcf(arm_path, lock=FINGERS), ExperimentConfig(steps=3))

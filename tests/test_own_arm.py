"""Your own arm (issue 27): the pose rule, the default push and the messages a user of their own file meets.

The arms are written here as URDF the way their makers publish them: a UR3-like arm (Universal Robots' published
kinematics and inertias) and an SO-100-like one (its published URDF numbers, the base's rpy 1.57079 included), and
small MJCFs for the messages. Independent answers: the linear theory's growth (`ArmModel.linear_growth`) and
MuJoCo's own saving of the URDF as MJCF.
"""

from __future__ import annotations

import ast
import math
import re
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from osc_env.arm.experiment import ArmExperiment
from osc_env.arm.load import load_mjcf
from osc_env.arm.model import ArmModel
from osc_env.arm.pose import settle
from osc_env.plant.config import DEFAULT_PUSH
from osc_env.plant.measure import check_horizon_resolves

TAU = 6.28318530718

#: (joint, origin xyz, origin rpy, axis, lower, upper, link mass, link COM, link principal inertia)
UR3 = [
    ("shoulder_pan_joint", "0 0 0.1519", "0 0 0", "0 0 1", -TAU, TAU, 2.0, "0 0 0", (0.0080931634294, 0.005625)),
    ("shoulder_lift_joint", "0 0.1198 0", "0 1.57079632679 0", "0 1 0", -TAU, TAU, 3.42, "0 0 0.121825",
     (0.0217284832211, 0.00961875)),
    ("elbow_joint", "0 -0.0925 0.24365", "0 0 0", "0 1 0", -math.pi, math.pi, 1.26, "0 0 0.106625",
     (0.00654680644378, 0.00354375)),
    ("wrist_1_joint", "0 0 0.21325", "0 1.57079632679 0", "0 1 0", -TAU, TAU, 0.8, "0 0 0",
     (0.002084999166, 0.00225)),
    ("wrist_2_joint", "0 0.08505 0", "0 0 0", "0 0 1", -TAU, TAU, 0.8, "0 0 0", (0.002084999166, 0.00225)),
    ("wrist_3_joint", "0 0 0.08535", "0 0 0", "0 1 0", -TAU, TAU, 0.35, "0 0 0",
     (0.000912187135125, 0.000984375)),
]  # fmt: skip
SO100 = [
    ("shoulder_pan", "0 -0.0452 0.0165", "1.57079 0 0", "0 1 0", -2, 2, 0.119226, "-9.07886e-05 0.0590972 0.031089",
     (5.94278e-05, 5.89975e-05, 3.13712e-05)),
    ("shoulder_lift", "0 0.1025 0.0306", "-1.8 0 0", "1 0 0", 0, 3.5, 0.162409, "-1.72052e-05 0.0701802 0.00310545",
     (0.000213312, 0.000167164, 7.01522e-05)),
    ("elbow_flex", "0 0.11257 0.028", "1.57079 0 0", "1 0 0", -3.14158, 0, 0.147968,
     "-0.00339604 0.00137796 0.0768007", (0.000138803, 0.000107748, 4.84242e-05)),
    ("wrist_flex", "0 0.0052 0.1349", "-1 0 0", "1 0 0", -2.5, 1.2, 0.0661321, "-0.00852653 -0.0352279 -2.34622e-05",
     (3.45403e-05, 2.39041e-05, 1.94704e-05)),
    ("wrist_roll", "0 -0.0601 0", "0 1.57079 0", "0 1 0", -3.14158, 3.14158, 0.0929859,
     "0.00552377 -0.0280167 0.000483583", (5.03136e-05, 4.64098e-05, 2.72961e-05)),
    ("gripper", "-0.0202 -0.0244 0", "0 3.14158 0", "0 0 1", -0.2, 2.0, 0.0202444,
     "-0.00161745 -0.0303473 0.000449646", (1.11265e-05, 8.99651e-06, 2.99548e-06)),
]  # fmt: skip


def chain_urdf(rows: list[tuple], base_mass: float = 2.0) -> str:
    """A URDF of a serial chain on a fixed base, one row per joint and the link it moves."""
    parts = [
        '<robot name="arm"><link name="world"/>',
        f'<link name="base_link">{_inertial(base_mass, "0 0 0", (0.01,))}</link>',
    ]
    parts.append('<joint name="world_joint" type="fixed"><parent link="world"/><child link="base_link"/></joint>')
    parent = "base_link"
    for name, xyz, rpy, axis, lower, upper, mass, com, moments in rows:
        child = name.replace("_joint", "") + "_link"
        parts.append(f'<link name="{child}">{_inertial(mass, com, moments)}</link>')
        parts.append(
            f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{xyz}" rpy="{rpy}"/><axis xyz="{axis}"/>'
            f'<limit lower="{lower}" upper="{upper}" effort="10" velocity="1"/></joint>'
        )
        parent = child
    return "".join(parts) + "</robot>"


def _inertial(mass: float, com: str, moments: tuple) -> str:
    """A URDF <inertial>; moments (I,) for all three, (Ixx = Iyy, Izz), or (Ixx, Iyy, Izz)."""
    if len(moments) == 1:
        moments = moments * 3
    elif len(moments) == 2:
        moments = (moments[0], *moments)
    xx, yy, zz = moments
    return (
        f'<inertial><mass value="{mass}"/><origin xyz="{com}" rpy="0 0 0"/>'
        f'<inertia ixx="{xx}" iyy="{yy}" izz="{zz}" ixy="0" ixz="0" iyz="0"/></inertial>'
    )


def growth_101(arm: ArmModel, q: np.ndarray) -> float:
    """The fastest growth (1/s) of the linear loop at every factor 1.01 about the equilibrium q (from scratch)."""
    M = arm.mass_matrix(q)
    H = arm.gravity_jacobians(q).sum(axis=0)
    lam = np.linalg.eigvals(np.linalg.solve(M, 0.01 * H))  # M qddot = 0.01 H (q - q*)
    return float(np.sqrt(max(float(np.max(lam.real)), 0.0)))


def test_a_ur_like_arm_as_urdf_and_saved_as_mjcf_stands_in_the_same_pose(tmp_path: Path) -> None:
    urdf = tmp_path / "ur3.urdf"
    urdf.write_text(chain_urdf(UR3))
    mjcf = tmp_path / "ur3.xml"
    mjcf.write_text(mujoco.MjSpec.from_file(str(urdf)).to_xml())  # MuJoCo's own MJCF of the URDF
    a, b = ArmModel(load_mjcf(urdf)), ArmModel(load_mjcf(mjcf))
    np.testing.assert_allclose(a.pose.qpos, b.pose.qpos, atol=1e-9)
    # Round-off decides which equilibria the starts reach: from the URDF two upright ones (wrist_1 at -pi/2 and
    # +pi/2), from the MJCF one. The rule keeps the one that stands at all 1.01 (linear theory); the other grows,
    # and is reported.
    alternatives = [*a.pose.alternatives, *b.pose.alternatives]
    assert "slowest-growing" in a.pose.rule and alternatives
    for arm in (a, b):
        assert growth_101(arm, arm.pose.qpos) <= 1e-6 < min(growth_101(arm, q) for q in alternatives)
    np.testing.assert_allclose(a.pose.qpos, [0, -math.pi / 2, 0, -math.pi / 2, 0, 0], atol=1e-9)  # neutral ones at 0
    for model in (urdf, mjcf):
        env = gym.make("OscId-arm", model=str(model))
        env.reset(seed=0)
        info = env.step(np.full(6, 1.01))[4]
        assert not info["fell"], (model.suffix, info["fall_reason"])


def test_an_so100_like_arm_oscillates_at_101_with_the_default_push(tmp_path: Path) -> None:
    path = tmp_path / "so100.urdf"
    path.write_text(chain_urdf(SO100, base_mass=1.0))
    exp = ArmExperiment(str(path))
    H = np.abs(np.diagonal(exp.arm.G.sum(axis=0)))
    # shoulder_pan's axis is off vertical by the rpy's round-off: gravity loads it, at a round-off's worth.
    assert exp.arm.loaded[0] and H[0] < 1e-4 * H.max()
    assert np.count_nonzero(exp.push) == 1 and abs(exp.push[int(np.argmax(H))]) == DEFAULT_PUSH
    assert exp.arm.joint_names[int(np.flatnonzero(exp.push)[0])] == "shoulder_lift"
    env = gym.make("OscId-arm", model=str(path))
    for f in (1.01, 1.05):
        env.reset(seed=0)
        info = env.step(np.full(6, f))[4]
        assert not info["fell"] and info["frequency"][1] > 0.1, (f, info["frequency"])
    # The explicit push stays.
    pushed = ArmExperiment(str(path), push=[0.02, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(pushed.push, [0.02, 0, 0, 0, 0, 0])


def test_neutral_joints_settle_at_the_reference_and_loaded_ones_stay() -> None:
    arm = ArmModel(load_mjcf(PLANAR))
    lo, hi = np.full(4, -np.inf), np.full(4, np.inf)
    scale = arm.gravity_scale()
    # The vertical yaw joint is neutral: every angle of it balances; the solvers may leave it anywhere.
    q = np.array([1.0, 0.0, 0.0, 0.0])
    assert np.max(np.abs(arm.gravity_torque(q))) <= 1e-12 * scale
    np.testing.assert_array_equal(settle(arm, q, np.zeros(4), lo, hi, scale), np.zeros(4))
    # A reference that is no equilibrium for a loaded joint moves nothing but the neutral one.
    np.testing.assert_array_equal(settle(arm, q, np.array([0.5, 0.3, 0.0, 0.0]), lo, hi, scale), [0.5, 0, 0, 0])
    np.testing.assert_allclose(arm.pose.qpos, np.zeros(4), atol=1e-12)


def test_the_default_push_goes_to_the_joint_that_holds_the_most_weight() -> None:
    exp = ArmExperiment(PLANAR)
    # Gravity stiffness of each joint alone, from the geometry: m g (height of the COMs above the joint).
    g = 9.81
    expected = np.array([0.0, g * (0.2 + 0.6 + 0.01 * 0.81), g * (0.2 + 0.01 * 0.41), g * 0.01 * 0.01])
    np.testing.assert_allclose(np.abs(np.diagonal(exp.arm.G.sum(axis=0))), expected, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(exp.push, [0, DEFAULT_PUSH, 0, 0])


#: A planar 3-link arm on a vertical base joint: the shoulder (joint 2) carries every link above it.
PLANAR = """<mujoco><worldbody><body name="l1"><joint name="yaw" axis="0 0 1"/>
      <inertial pos="0 0 0.05" mass="1" diaginertia="0.01 0.01 0.01"/>
      <body name="l2" pos="0 0 0.1"><joint name="shoulder" axis="0 1 0"/>
        <inertial pos="0 0 0.2" mass="1" diaginertia="0.01 0.01 0.01"/>
        <body name="l3" pos="0 0 0.4"><joint name="elbow" axis="0 1 0"/>
          <inertial pos="0 0 0.2" mass="1" diaginertia="0.01 0.01 0.01"/>
          <body name="l4" pos="0 0 0.4"><joint name="wrist" axis="0 1 0"/>
            <inertial pos="0 0 0.01" mass="0.01" diaginertia="1e-7 1e-7 1e-7"/>
    </body></body></body></body></worldbody></mujoco>"""


VERTICAL = """<mujoco><worldbody><body name="a" pos="0 0 0.1"><joint name="yaw1" axis="0 0 1"/>
  <inertial pos="0.2 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
  <body name="b" pos="0.4 0 0"><joint name="yaw2" axis="0 0 1"/>
    <inertial pos="0.2 0 0" mass="1" diaginertia="0.01 0.01 0.01"/>
</body></body></worldbody></mujoco>"""


def test_a_model_gravity_never_loads_is_told_so_not_that_it_hangs() -> None:
    with pytest.raises(ValueError) as err:
        gym.make("OscId-arm", model=VERTICAL)
    text = str(err.value)
    assert "hangs" not in text and "\n" not in text
    assert re.search(r"gravity loads none of the arm's joints \['yaw1', 'yaw2'\].*every joint axis is vertical", text)


def test_the_resolution_message_names_no_301_digit_number() -> None:
    # Given as a pose, the gravity-unloaded model is told the same, not that its pose hangs.
    with pytest.raises(ValueError, match=r"gravity loads none of the arm's joints") as err:
        gym.make("OscId-arm", model=VERTICAL, pose=[0.0, 0.0])
    assert "hanging" not in str(err.value)
    # A reach of 0 (no stiffness at all) was max(reach, 1e-300): a 301-digit count of steps.
    with pytest.raises(ValueError) as err:
        check_horizon_resolves(0.0, 5000 / 60, 1 / 60)
    text = str(err.value)
    assert "nothing to identify" in text and "no experiment of a practical length resolves it" in text
    assert not re.search(r"\d{10}", text), text
    # A small but real reach still gets the steps that resolve it.
    with pytest.raises(ValueError, match=r"an experiment of at least 3141593 steps of 0.0167 s resolves it"):
        check_horizon_resolves(3e-5, 5000 / 60, 1 / 60)


GRIPPER = """<mujoco><compiler angle="radian"/><worldbody>
<body name="l1" pos="0 0 0.1"><joint name="shoulder" axis="0 1 0" range="-2 2"/>
  <inertial pos="0 0 0.2" mass="1" diaginertia="0.01 0.01 0.01"/>
  <body name="l2" pos="0 0 0.4"><joint name="elbow" axis="0 1 0" range="-2 2"/>
    <inertial pos="0 0 0.2" mass="1" diaginertia="0.01 0.01 0.01"/>
    <body name="jaw" pos="0 0 0.4"><joint name="gripper" axis="1 0 0" range="0.2 1.5"/>
      <inertial pos="0 -0.02 0.02" mass="0.05" diaginertia="1e-5 1e-5 1e-5"/>
</body></body></body></worldbody></mujoco>"""


def test_a_gripper_joint_outside_its_range_is_told_to_lock() -> None:
    with pytest.raises(ValueError) as err:
        gym.make("OscId-arm", model=GRIPPER)
    text = str(err.value)
    assert "\n" not in text
    found = re.search(r"lock=(\[[^\]]*\])", text)
    assert found is not None and ast.literal_eval(found.group(1)) == ["gripper"], text
    env = gym.make("OscId-arm", model=GRIPPER, lock=["gripper"])  # pasted: it loads and stands
    assert env.unwrapped.n_links == 2
    # With the pose given, the range check says the same.
    with pytest.raises(ValueError, match=r"joint 'gripper' at -0.785398 rad, outside its range.*lock=\['gripper'\]"):
        gym.make("OscId-arm", model=GRIPPER, pose=[0.0, 0.0, -math.pi / 4])


def test_a_long_arm_that_cannot_stand_is_refused_in_one_line() -> None:
    # Eight pitch joints hanging down, each range too small to bring the arm up: every start hangs.
    links, close = "", ""
    for k in range(8):
        links += (
            f'<body name="l{k}" pos="0 0 -0.1"><joint name="j{k}" axis="0 1 0" range="-0.1 0.1"/>'
            '<inertial pos="0 0 -0.05" mass="1" diaginertia="0.001 0.001 0.001"/>'
        )
        close += "</body>"
    xml = f'<mujoco><compiler angle="radian"/><worldbody>{links}{close}</worldbody></mujoco>'
    with pytest.raises(ValueError) as err:
        gym.make("OscId-arm", model=xml)
    text = str(err.value)
    assert "no upright equilibrium found" in text and "where the arm hangs" in text
    assert "\n" not in text

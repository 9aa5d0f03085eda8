"""Arm files as published (issue 27): URDF with package:// meshes, meshes MuJoCo cannot decode, inertias it refuses,
MJCF text with includes, symlinked models, include fragments, and scenes with many side joints.

Every file is written here, small, in the layouts published packages use (a ROS package folder holding urdf/ and
meshes/); the loader is `osc_env.arm.load`.
"""

from __future__ import annotations

import ast
import re
import struct
import warnings
from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from osc_env.arm.load import load_mjcf

#: A tetrahedron's corners (m), scaled per mesh so that tests can tell which file was read.
TETRA = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)


def write_stl(path: Path, size: float) -> Path:
    """A binary STL tetrahedron of edge `size` (MuJoCo reads binary STL)."""
    v = TETRA * size
    faces = [(0, 2, 1), (0, 1, 3), (0, 3, 2), (1, 2, 3)]
    data = b"\0" * 80 + struct.pack("<I", len(faces))
    for a, b, c in faces:
        data += struct.pack("<12fH", 0, 0, 0, *v[a], *v[b], *v[c], 0)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(data)
    return path


def inertia(mass: float, xx: float, yy: float, zz: float, xy: float = 0.0, z: float = 0.15) -> str:
    """A URDF <inertial>'s contents: mass, COM height and inertia about the COM."""
    moments = f'ixx="{xx}" iyy="{yy}" izz="{zz}" ixy="{xy}" ixz="0" iyz="0"'
    return f'<mass value="{mass}"/><origin xyz="0 0 {z}"/><inertia {moments}/>'


def link(name: str, mesh: str | None, inertial: str | None = "default") -> str:
    if inertial == "default":
        inertial = inertia(1.0, 0.01, 0.01, 0.002)
    geom = f'<collision><origin xyz="0 0 0"/><geometry><mesh filename="{mesh}"/></geometry></collision>' if mesh else ""
    body = f"<inertial>{inertial}</inertial>" if inertial is not None else ""
    return f'<link name="{name}">{body}{geom}</link>'


def joint(name: str, parent: str, child: str, axis: str = "0 1 0", z: float = 0.3) -> str:
    return (
        f'<joint name="{name}" type="revolute"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="0 0 {z}" rpy="0 0 0"/><axis xyz="{axis}"/>'
        '<limit lower="-3" upper="3" effort="10" velocity="1"/></joint>'
    )


def urdf(meshes: list[str | None], inertials: list[str | None] | None = None) -> str:
    """A 3-link pitch-pitch-pitch URDF on a fixed base, one collision mesh per link (None: no mesh)."""
    inertials = inertials or ["default"] * 3
    parts = ['<robot name="testarm">', '<link name="world"/>', link("base", None, None)]
    parts.append('<joint name="fix" type="fixed"><parent link="world"/><child link="base"/></joint>')
    parent = "base"
    for k, (mesh, inertial) in enumerate(zip(meshes, inertials, strict=True), start=1):
        parts += [link(f"link{k}", mesh, inertial), joint(f"j{k}", parent, f"link{k}", z=0.1 if k == 1 else 0.3)]
        parent = f"link{k}"
    return "".join(parts) + "</robot>"


def package(root: Path, name: str = "my_arm", size: float = 0.1, meshes: int = 3) -> Path:
    """A ROS package folder: root/name/urdf/arm.urdf and root/name/meshes/link{k}.stl, URIs package://name/..."""
    for k in range(1, meshes + 1):
        write_stl(root / name / "meshes" / f"link{k}.stl", size)
    path = root / name / "urdf" / "arm.urdf"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(urdf([f"package://{name}/meshes/link{k}.stl" for k in range(1, 4)]))
    return path


def mesh_size(m: mujoco.MjModel) -> float:
    """The first mesh's edge as compiled: its longest vertex distance over sqrt 2 (MuJoCo moves and turns a mesh
    to its principal frame; distances stay)."""
    v = m.mesh_vert[m.mesh_vertadr[0] : m.mesh_vertadr[0] + m.mesh_vertnum[0]]
    return float(np.max(np.linalg.norm(v[:, None] - v[None], axis=2))) / np.sqrt(2)


def test_a_urdf_with_package_uris_loads_as_shipped_from_its_package_folder(tmp_path: Path) -> None:
    path = package(tmp_path / "ws" / "src")
    env = gym.make("OscId-arm", model=str(path))
    assert env.unwrapped.n_links == 3
    m = load_mjcf(path)
    assert m.nmesh == 3 and mesh_size(m) == pytest.approx(0.1, rel=1e-6)
    assert sorted(p.name for p in (tmp_path / "ws" / "src" / "my_arm").rglob("*")) == sorted(
        ["urdf", "meshes", "arm.urdf", "link1.stl", "link2.stl", "link3.stl"]
    )  # nothing written next to the user's file


def test_package_dirs_then_ros_package_path_then_the_folders_above(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = package(tmp_path / "own", size=0.1)
    package(tmp_path / "ros", size=0.2)
    package(tmp_path / "given", size=0.3)
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    assert mesh_size(load_mjcf(path)) == pytest.approx(0.1, rel=1e-6)
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "nothing") + ":" + str(tmp_path / "ros"))
    assert mesh_size(load_mjcf(path)) == pytest.approx(0.2, rel=1e-6)
    assert mesh_size(load_mjcf(path, package_dirs=[tmp_path / "given"])) == pytest.approx(0.3, rel=1e-6)
    # A folder that is the package itself counts too.
    assert mesh_size(load_mjcf(path, package_dirs=[tmp_path / "given" / "my_arm"])) == pytest.approx(0.3, rel=1e-6)
    mesh = tmp_path / "given" / "my_arm" / "meshes" / "link1.stl"
    path.write_text(path.read_text().replace("package://my_arm/meshes/link1.stl", f"file://{mesh}"))
    assert mesh_size(load_mjcf(path)) == pytest.approx(0.3, rel=1e-6)  # a file:// URI is its path
    env = gym.make("OscId-arm", model=str(path), package_dirs=[str(tmp_path / "given")])
    assert mesh_size(env.unwrapped.experiment.model) == pytest.approx(0.3, rel=1e-6)


def test_an_unresolved_package_uri_is_one_line_naming_it_and_the_three_places(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path))
    path = tmp_path / "robots" / "arm.urdf"
    path.parent.mkdir()
    path.write_text(urdf(["package://other_pkg/meshes/link1.stl", None, None]))
    with pytest.raises(ValueError) as err:
        load_mjcf(path, package_dirs=[tmp_path / "robots"])
    text = str(err.value)
    assert "\n" not in text
    assert "package://other_pkg/meshes/link1.stl not found" in text
    assert "package_dirs" in text and str(tmp_path / "robots") in text
    assert "ROS_PACKAGE_PATH" in text and "no folder named 'other_pkg' above" in text
    with pytest.raises(ValueError, match=r"package_dirs must be folders.*'nowhere'"):
        load_mjcf(path, package_dirs=["nowhere"])
    with pytest.raises(ValueError, match="package_dirs need the model's path"):
        load_mjcf(mujoco.MjModel.from_xml_string("<mujoco/>"), package_dirs=[tmp_path])


def test_a_dae_collision_mesh_is_left_out_with_a_warning_when_the_link_has_an_inertial(tmp_path: Path) -> None:
    root = tmp_path / "src"
    path = package(root)
    (root / "my_arm" / "meshes" / "link2.dae").write_text("<COLLADA/>")
    path.write_text(urdf(["package://my_arm/meshes/link1.stl", "package://my_arm/meshes/link2.dae", None]))
    with pytest.warns(UserWarning, match=r"left out 1 geom.*body 'link2' \(link2\.dae\)"):
        m = load_mjcf(path)
    assert m.nmesh == 1 and m.nv == 3
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        env = gym.make("OscId-arm", model=str(path))
    assert env.unwrapped.n_links == 3
    # The same link without an <inertial>: its inertia would come from the mesh MuJoCo cannot read.
    meshes = ["package://my_arm/meshes/link1.stl", "package://my_arm/meshes/link2.dae", None]
    path.write_text(urdf(meshes, ["default", None, "default"]))
    with pytest.raises(
        ValueError, match=r"body 'link2' takes its inertia from mesh .*link2\.dae.*give the link an <inert"
    ):
        load_mjcf(path)


def test_an_inertia_that_is_not_positive_definite_is_one_line_naming_the_body_and_its_principal_values(
    tmp_path: Path,
) -> None:
    flat = inertia(0.03, 0, 0.00012, 0.00012)
    path = tmp_path / "finger.urdf"
    path.write_text(urdf([None, None, None], ["default", flat, "default"]))
    with pytest.raises(ValueError) as err:
        load_mjcf(path)
    text = str(err.value)
    assert "\n" not in text
    assert re.search(
        r"body 'link2' has an inertia that is not positive definite: principal values 0, 0\.00012, 0\.0", text
    )
    # Off-diagonal terms that make a principal value negative: the values are the eigenvalues.
    skew = inertia(1.0, 0.01, 0.01, 0.01, xy=0.02)
    path.write_text(urdf([None, None, None], ["default", "default", skew]))
    with pytest.raises(
        ValueError, match=r"body 'link3' has an inertia that is not positive .*values -0\.01, 0\.01, 0\.03"
    ):
        load_mjcf(path)


ARM_PART = """<mujocoinclude>
  <body name="link1" pos="0 0 0.1"><joint name="j1" axis="0 1 0"/>
    <inertial pos="0 0 0.15" mass="1" diaginertia="0.01 0.01 0.002"/>
    <include file="parts/tip.xml"/>
  </body>
</mujocoinclude>"""
TIP_PART = """<mujocoinclude>
  <body name="link2" pos="0 0 0.3"><joint name="j2" axis="0 1 0"/>
    <inertial pos="0 0 0.15" mass="1" diaginertia="0.01 0.01 0.002"/>
  </body>
</mujocoinclude>"""
MAIN = '<mujoco model="inc"><worldbody><include file="parts/arm.xml"/></worldbody></mujoco>'


def model_folder(root: Path) -> Path:
    """root/model.xml including parts/arm.xml, which includes parts/tip.xml (paths relative to the main file)."""
    (root / "parts").mkdir(parents=True)
    (root / "parts" / "arm.xml").write_text(ARM_PART)
    (root / "parts" / "tip.xml").write_text(TIP_PART)
    (root / "model.xml").write_text(MAIN)
    return root / "model.xml"


def test_mjcf_text_with_relative_includes_loads_with_assets(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    main = model_folder(tmp_path / "arm")
    monkeypatch.chdir(tmp_path)  # not the model's folder: includes must not depend on the current directory
    m = load_mjcf(main.read_text(), assets=main.parent)
    assert m.nv == 2
    env = gym.make("OscId-arm", model=main.read_text(), assets=str(main.parent))
    assert env.unwrapped.factor_names == ["link1", "link2"]
    with pytest.raises(ValueError, match=r"include file 'parts/arm.xml' is not in assets="):
        load_mjcf(main.read_text(), assets=tmp_path)
    with pytest.raises(ValueError, match=r"(?s)Error opening file 'parts/arm.xml'.*pass assets=<the folder"):
        load_mjcf(main.read_text())


def test_a_symlinked_model_with_relative_includes_loads(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    main = model_folder(tmp_path / "arm")
    link_path = tmp_path / "elsewhere" / "my_model.xml"
    link_path.parent.mkdir()
    link_path.symlink_to(main)
    monkeypatch.chdir(tmp_path / "elsewhere")
    assert load_mjcf(link_path).nv == 2
    assert gym.make("OscId-arm", model=str(link_path)).unwrapped.n_links == 2


def test_a_mujocoinclude_file_says_to_load_the_file_that_includes_it(tmp_path: Path) -> None:
    main = model_folder(tmp_path / "arm")
    with pytest.raises(ValueError) as err:
        load_mjcf(main.parent / "parts" / "arm.xml")
    text = str(err.value)
    assert "\n" not in text and "Unrecognized" not in text
    assert re.search(
        r"is a <mujocoinclude> fragment.*load the MJCF file that includes it \(\.\./model\.xml includes", text
    )
    with pytest.raises(ValueError, match=r"the text is a <mujocoinclude> fragment"):
        load_mjcf(ARM_PART)


SCENE = """<mujoco model="scene"><worldbody>
  <body name="table" pos="1 0 0"><geom type="box" size="0.3 0.3 0.02"/></body>
  <body name="cube" pos="1 0 0.1"><freejoint name="cube_free"/><geom type="box" size="0.02 0.02 0.02"/></body>
  <body name="ball" pos="1 0.2 0.1"><freejoint/><geom size="0.02"/></body>
  <body name="door" pos="2 0 0"><joint name="door_hinge" axis="0 0 1"/><geom type="box" size="0.3 0.02 0.5"/></body>
  <body name="slider" pos="0 2 0"><joint name="rail" type="slide" axis="1 0 0"/><geom size="0.05"/></body>
  <body name="link1" pos="0 0 0.1"><joint name="j1" axis="0 0 1"/><geom size=".04" pos="0 0 .1"/>
    <body name="link2" pos="0 0 0.2"><joint name="j2" axis="0 1 0"/><geom size=".03" pos="0 0 .15"/>
      <body name="link3" pos="0 0 .3"><joint name="j3" axis="0 1 0"/><geom size=".03" pos="0 0 .15"/>
        <body name="hand" pos="0 0 0.3"><geom size="0.03"/>
          <body name="fa"><joint name="fa1" axis="1 0 0"/><geom size="0.01" pos="0 0.02 0.02"/>
            <body name="fa_tip"><joint name="fa2" axis="1 0 0"/><geom size="0.01" pos="0 0.02 0.05"/></body></body>
          <body name="fb"><joint name="fb1" axis="1 0 0"/><geom size="0.01" pos="0 -0.02 0.02"/>
            <body name="fb_tip"><joint name="fb2" axis="1 0 0"/><geom size="0.01" pos="0 -0.02 0.05"/></body></body>
        </body>
      </body>
    </body>
  </body>
</worldbody></mujoco>"""


def test_a_scene_with_many_side_joints_names_them_all_at_once_with_the_lock_to_paste() -> None:
    with pytest.raises(ValueError) as err:
        load_mjcf(SCENE, lock=["rail"])
    text = str(err.value)
    assert "\n" not in text
    found = re.search(r"lock=(\[[^\]]*\])", text)
    assert found is not None, text
    lock = ast.literal_eval(found.group(1))
    ball = mujoco.mj_name2id(mujoco.MjModel.from_xml_string(SCENE), mujoco.mjtObj.mjOBJ_BODY, "ball")
    unnamed = int(mujoco.MjModel.from_xml_string(SCENE).body_jntadr[ball])  # an unnamed joint goes by its id
    assert set(lock) == {"rail", "cube_free", unnamed, "door_hinge", "fa1", "fa2", "fb1", "fb2"}
    assert (
        "joints ['cube_free', 'joint 1 (unnamed)'] are free joints" in text
        and "(the chain is then ['j1', 'j2', 'j3'])" in text
    )
    m = load_mjcf(SCENE, lock=lock)  # pasted as it is, the scene loads: one refusal, not one per joint
    assert [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j) for j in range(m.njnt)] == ["j1", "j2", "j3"]


def test_a_lock_id_must_be_an_unnamed_joints() -> None:
    with pytest.raises(ValueError, match=r"lock takes a joint id only for an unnamed joint \(0 <= id < 11\), got 0"):
        load_mjcf(SCENE, lock=[0])
    with pytest.raises(ValueError, match=r"lock must name joints .*got 1\.5"):
        load_mjcf(SCENE, lock=[1.5])

"""Serial arms from published parameters: the MJCF builder and the loader of any MJCF (docs/method.md section 10)."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from importlib import resources
from pathlib import Path
from typing import Any
from xml.sax.saxutils import quoteattr

import numpy as np

from osc_env.arm.load import load_mjcf
from osc_env.chain.robot import GRAVITY, INTEGRATORS

__all__ = ["SHIPPED_ARMS", "load_arm_params", "load_mjcf", "make_arm_model"]

#: Arms shipped in `osc_env/arm/data/` (published parameters, see each file's "source").
SHIPPED_ARMS = ("ur5e", "iiwa14")


def load_arm_params(name: str | Path) -> dict[str, Any]:
    """The parameters of a shipped arm by name (`SHIPPED_ARMS`) or a JSON file of the same layout.

    Layout (units m, kg, kg m^2, rad; quaternions w x y z): `name`, optional
    `base` (a body welded to the world: `name`, `quat`, `mass`, `com`,
    `diag`), `bodies` (the chain from the base outward: `name`, `parent`,
    `pos`, `quat`, `joint` {`name`, `axis`, optional `range`}, `mass`, `com`,
    `diag`, optional `inertia_quat`), optional `joint_defaults` {`armature`},
    optional `upright_pose` (exact equilibrium) or `upright_start` (a start
    for the Newton search).
    """
    if isinstance(name, str) and name in SHIPPED_ARMS:
        text = resources.files("osc_env.arm").joinpath("data").joinpath(f"{name}.json").read_text()
    else:
        path = Path(name)
        if not path.is_file():
            raise ValueError(f"unknown arm {name!r}: give one of {list(SHIPPED_ARMS)} or a JSON file path")
        text = path.read_text()
    try:
        params = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ValueError(f"arm parameters {name!r} are not valid JSON: {exc}") from exc
    if not isinstance(params, dict) or not isinstance(params.get("bodies"), list) or not params["bodies"]:
        raise ValueError(f"arm parameters {name!r} need a non-empty 'bodies' list")
    return params


#: The fields every body of a parameter file needs (`com` defaults to the origin, `quat` to identity).
BODY_FIELDS = ("name", "pos", "joint", "mass", "diag")


def _check_fields(params: dict[str, Any]) -> None:
    """One line naming the first missing field of a parameter file, instead of a KeyError deep in the builder."""
    for k, b in enumerate(params.get("bodies") or []):
        where = f"body {k}" + (f" ({b['name']!r})" if isinstance(b, dict) and "name" in b else "")
        if not isinstance(b, dict):
            raise ValueError(f"arm parameters: {where} must be an object with fields {list(BODY_FIELDS)}, got {b!r}")
        missing = [f for f in BODY_FIELDS if f not in b]
        if missing:
            raise ValueError(f"arm parameters: {where} has no field {missing[0]!r} (needs {list(BODY_FIELDS)})")
        joint = b["joint"]
        if not isinstance(joint, dict) or "name" not in joint or "axis" not in joint:
            raise ValueError(f"arm parameters: {where}'s joint needs the fields 'name' and 'axis', got {joint!r}")
        if not isinstance(joint["name"], str) or not joint["name"]:
            raise ValueError(f"arm parameters: {where}'s joint name must be a non-empty string, got {joint['name']!r}")
    base = params.get("base")
    if base is not None:
        missing = [f for f in ("name", "mass", "diag") if not isinstance(base, dict) or f not in base]
        if missing:
            raise ValueError(f"arm parameters: the base has no field {missing[0]!r} (needs name, mass, diag)")


def _vec(values: Sequence[float] | np.ndarray, n: int, what: str) -> str:
    arr = np.asarray(values, dtype=float)
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {n} finite numbers, got {values!r}")
    return " ".join(repr(float(x)) for x in arr)


def _inertial(b: dict[str, Any], what: str) -> str:
    mass = float(b.get("mass", 0.0))
    if not (math.isfinite(mass) and mass > 0):
        raise ValueError(f"{what}: mass must be a positive number of kg, got {b.get('mass')!r}")
    diag = np.asarray(b.get("diag"), dtype=float)
    if diag.shape != (3,) or not np.all(diag > 0):
        raise ValueError(f"{what}: diag must be 3 positive inertias (kg m^2), got {b.get('diag')!r}")
    quat = f' quat="{_vec(b["inertia_quat"], 4, what + " inertia_quat")}"' if "inertia_quat" in b else ""
    return (
        f'<inertial pos="{_vec(b.get("com", [0, 0, 0]), 3, what + " com")}"{quat} mass="{mass!r}" '
        f'diaginertia="{_vec(diag, 3, what + " diag")}"/>'
    )


def make_arm_model(
    params: dict[str, Any],
    *,
    timestep: float = 1 / 60,
    integrator: str = "euler",
    armature: float | None = None,
    damping: float = 0.0,
    frictionloss: float = 0.0,
    torque_limit: float | None = None,
) -> str:
    """MJCF text of an arm from its parameters (`load_arm_params`): the one builder.

    Bodies, joints and motors carry the names of the parameters (motor
    `<joint name>_motor`, direct torque, gear 1). Every body has an explicit
    `<inertial>`; geoms are massless capsules from each body to its child
    plus a sphere at the COM, for rendering only (`inertiafromgeom="false"`,
    contact disabled), on a floor with a light and a camera `side`.
    Armature defaults to the parameters' `joint_defaults.armature` (0 if
    absent); damping and friction default to zero (the oscillation
    experiment). Joint `range`s in the parameters become limited joints.
    MuJoCo's automatic reset on divergence is off, so a blow-up shows as a
    non-finite state.
    """
    if integrator not in INTEGRATORS:
        raise ValueError(f"unknown integrator {integrator!r}; choose one of {sorted(INTEGRATORS)}")
    if not (math.isfinite(timestep) and timestep > 0):
        raise ValueError(f"timestep must be a positive finite number, got {timestep!r}")
    if armature is None:
        armature = float(params.get("joint_defaults", {}).get("armature", 0.0))
    for what, value in (("armature", armature), ("damping", damping), ("frictionloss", frictionloss)):
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{what} must be a non-negative finite number, got {value!r}")
    if torque_limit is not None and not (math.isfinite(torque_limit) and torque_limit > 0):
        raise ValueError(f"torque_limit must be a positive finite number of N m or None, got {torque_limit!r}")
    _check_fields(params)
    bodies = params["bodies"]
    base = params.get("base")
    names = [b.get("name") for b in bodies]
    if len(set(names)) != len(names) or not all(isinstance(x, str) and x for x in names):
        raise ValueError(f"body names must be distinct non-empty strings, got {names}")
    children: dict[str, list[dict[str, Any]]] = {}
    root = base["name"] if base else "world"
    for b in bodies:
        children.setdefault(b.get("parent", root), []).append(b)
    known = {root, *names}
    for b in bodies:
        if b.get("parent", root) not in known:
            raise ValueError(f"body {b['name']!r} has parent {b.get('parent')!r}, which is neither {root!r} nor a body")
    for parent, kids in children.items():
        if len(kids) > 1:
            raise ValueError(f"body {parent!r} has several children {[k['name'] for k in kids]}: only serial chains")

    radius = 0.04 * max(1e-3, sum(float(np.linalg.norm(b["pos"])) for b in bodies) / len(bodies)) / 0.2
    radius = min(max(radius, 0.01), 0.06)
    height = sum(float(np.linalg.norm(b["pos"])) for b in bodies) + 0.1

    def body_xml(b: dict[str, Any], depth: int) -> str:
        what = f"body {b['name']!r}"
        joint = b.get("joint")
        if not isinstance(joint, dict) or "name" not in joint:
            raise ValueError(f"{what} needs a hinge 'joint' with a name and an axis")
        rng = ""
        if "range" in joint:
            lo, hi = (float(x) for x in joint["range"])
            if not lo < hi:
                raise ValueError(f"{what}: joint range must be (low, high) with low < high, got {joint['range']!r}")
            rng = f' limited="true" range="{lo!r} {hi!r}"'
        kids = children.get(b["name"], [])
        end = _vec(kids[0]["pos"], 3, f"body {kids[0]['name']!r} pos") if kids else "0 0 0"
        rgba = f"{0.25 + 0.6 * depth / max(len(bodies) - 1, 1):.3f} 0.45 0.75 1"
        seg = f'<geom type="capsule" fromto="0 0 0 {end}" size="{radius!r}" rgba="{rgba}"/>' if kids else ""
        inner = "".join(body_xml(k, depth + 1) for k in kids)
        return (
            f'<body name={quoteattr(b["name"])} pos="{_vec(b["pos"], 3, what + " pos")}" '
            f'quat="{_vec(b.get("quat", [1, 0, 0, 0]), 4, what + " quat")}">'
            f'<joint name={quoteattr(joint["name"])} type="hinge" '
            f'axis="{_vec(joint["axis"], 3, what + " axis")}"{rng}/>'
            f"{_inertial(b, what)}{seg}"
            f'<geom type="sphere" pos="{_vec(b.get("com", [0, 0, 0]), 3, what + " com")}" '
            f'size="{1.3 * radius!r}" rgba="{rgba}"/>'
            f"{inner}</body>"
        )

    first = children.get(root, [])
    if len(first) != 1:
        raise ValueError(f"the chain must start with one body attached to {root!r}, got {len(first)}")
    chain = body_xml(first[0], 0)
    if base:
        chain = (
            f'<body name={quoteattr(base["name"])} quat="{_vec(base.get("quat", [1, 0, 0, 0]), 4, "base quat")}">'
            f"{_inertial(base, 'base')}"
            f'<geom type="cylinder" size="{2.2 * radius!r} {radius!r}" pos="0 0 {radius!r}" rgba="0.3 0.3 0.3 1"/>'
            f"{chain}</body>"
        )
    joints = [b["joint"]["name"] for b in bodies]
    limit = "" if torque_limit is None else f' ctrllimited="true" ctrlrange="{-torque_limit!r} {torque_limit!r}"'
    motors = "".join(f'<motor name={quoteattr(j + "_motor")} joint={quoteattr(j)} gear="1"{limit}/>' for j in joints)
    mj_name = {"euler": "Euler", "rk4": "RK4", "implicit": "implicit", "implicitfast": "implicitfast"}
    return f"""<mujoco model={quoteattr(str(params.get("name", "arm")))}>
  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>
  <option timestep="{timestep!r}" integrator="{mj_name[integrator]}" gravity="0 0 {-GRAVITY!r}">
    <flag contact="disable" autoreset="disable"/>
  </option>
  <default><joint armature="{armature!r}" damping="{damping!r}" frictionloss="{frictionloss!r}"/>
    <geom contype="0" conaffinity="0"/></default>
  <visual><global offwidth="1024" offheight="1024"/></visual>
  <worldbody>
    <light name="top" pos="0 -1 {2 * height!r}" dir="0 0.4 -1"/>
    <camera name="side" pos="{0.8 * height!r} {-1.7 * height!r} {0.6 * height!r}" mode="targetbodycom"
            target={quoteattr(first[0]["name"])}/>
    <geom name="floor" type="plane" size="{2 * height!r} {2 * height!r} 0.01" rgba="0.85 0.85 0.8 1"/>
    {chain}
  </worldbody>
  <actuator>{motors}</actuator>
</mujoco>
"""

"""Any serial arm of hinge joints: MJCF from published parameters, per-body factors, the upright pose.

docs/method.md section 10. A moving body b gets one mass factor f_b that scales
its mass, first moment and rotational inertia together (its COM stays). The
joint-space bias (MuJoCo's `qfrc_bias`, gravity plus Coriolis/centrifugal)
is linear in those inertial parameters, body by body:

    bias(q, v; f) = bias(q, v; 1) + sum_b (f_b - 1) bias_b(q, v)

(bodies welded to the world add nothing to it). `compensate` computes each
body's term from MuJoCo's own kinematics of the state (`cinert`, `cvel`,
`cdof`, `cdof_dot`, what `mj_rne` uses) and adds them to MuJoCo's
`qfrc_bias`, compiled, for N simulations with different factors at once; at
f = 1 the result is `qfrc_bias` to the bit.

Linearised about an upright equilibrium q*, the gravity torque of body b is
G_b (q - q*), G_b the (n, n) gravity-torque Jacobian of body b alone; the
closed loop is M qddot = sum_b (f_b - 1) G_b (q - q*), so the stiffness is
K(f) = -sum_b (f_b - 1) G_b and the squared modal frequencies are the
eigenvalues of M^-1 K. A body with G_b = 0 at the pose (its COM stays at
the same height whatever the joints do to first order, e.g. a body turned
only by a vertical axis, or whose COM lies on that axis line) puts no
stiffness into the loop: its factor changes neither the frequency nor the
fall, so this experiment cannot see it (`ArmModel.identifiable`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
from numba import njit

from osc_env.robot import GRAVITY, INTEGRATORS

#: Arms shipped in `osc_env/arms/` (published parameters, see each file's "source").
SHIPPED_ARMS = ("ur5e", "iiwa14")

#: Relative size of ||G_b|| (to the largest body's) below which body b counts as unseen.
IDENTIFIABLE_RTOL = 1e-6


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
        text = resources.files("osc_env").joinpath("arms").joinpath(f"{name}.json").read_text()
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
    bodies = params["bodies"]
    base = params.get("base")
    names = [b.get("name") for b in bodies]
    if len(set(names)) != len(names) or not all(isinstance(x, str) and x for x in names):
        raise ValueError(f"body names must be distinct non-empty strings, got {names}")
    children: dict[str, list[dict[str, Any]]] = {}
    root = base["name"] if base else "world"
    for b in bodies:
        children.setdefault(b.get("parent", root), []).append(b)
    for parent, kids in children.items():
        if len(kids) > 1:
            raise ValueError(f"body {parent!r} has several children {[k['name'] for k in kids]}: only serial chains")

    def reach(b: dict[str, Any]) -> float:
        kids = children.get(b["name"], [])
        return float(np.linalg.norm(kids[0]["pos"])) if kids else 0.1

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
            f'<body name="{b["name"]}" pos="{_vec(b["pos"], 3, what + " pos")}" '
            f'quat="{_vec(b.get("quat", [1, 0, 0, 0]), 4, what + " quat")}">'
            f'<joint name="{joint["name"]}" type="hinge" axis="{_vec(joint["axis"], 3, what + " axis")}"{rng}/>'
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
            f'<body name="{base["name"]}" quat="{_vec(base.get("quat", [1, 0, 0, 0]), 4, "base quat")}">'
            f"{_inertial(base, 'base')}"
            f'<geom type="cylinder" size="{2.2 * radius!r} {radius!r}" pos="0 0 {radius!r}" rgba="0.3 0.3 0.3 1"/>'
            f"{chain}</body>"
        )
    joints = [b["joint"]["name"] for b in bodies]
    limit = "" if torque_limit is None else f' ctrllimited="true" ctrlrange="{-torque_limit!r} {torque_limit!r}"'
    motors = "".join(f'<motor name="{j}_motor" joint="{j}" gear="1"{limit}/>' for j in joints)
    mj_name = {"euler": "Euler", "rk4": "RK4", "implicit": "implicit", "implicitfast": "implicitfast"}
    return f"""<mujoco model="{params.get("name", "arm")}">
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
            target="{first[0]["name"]}"/>
    <geom name="floor" type="plane" size="{2 * height!r} {2 * height!r} 0.01" rgba="0.85 0.85 0.8 1"/>
    {chain}
  </worldbody>
  <actuator>{motors}</actuator>
</mujoco>
"""


def load_mjcf(model: str | Path | mujoco.MjModel) -> mujoco.MjModel:
    """An `MjModel` from an MJCF path, an MJCF string, or a model (returned as is)."""
    if isinstance(model, mujoco.MjModel):
        return model
    text = str(model)
    try:
        if text.lstrip().startswith("<"):
            return mujoco.MjModel.from_xml_string(text)
        if not Path(text).is_file():
            raise ValueError(f"model must be an MJCF file path or MJCF text, got {text[:80]!r}")
        return mujoco.MjModel.from_xml_path(text)
    except (ValueError, TypeError) as exc:
        if "model must be" in str(exc):
            raise
        raise ValueError(f"MuJoCo could not compile the model: {str(exc).splitlines()[0]}") from exc


@njit(cache=True)
def _mul_inert(i: np.ndarray, v: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover (compiled)
    """MuJoCo's `mju_mulInertVec`: the 10-vector inertia i times the motion 6-vector v."""
    out[0] = i[0] * v[0] + i[3] * v[1] + i[4] * v[2] - i[8] * v[4] + i[7] * v[5]
    out[1] = i[3] * v[0] + i[1] * v[1] + i[5] * v[2] + i[8] * v[3] - i[6] * v[5]
    out[2] = i[4] * v[0] + i[5] * v[1] + i[2] * v[2] - i[7] * v[3] + i[6] * v[4]
    out[3] = i[8] * v[1] - i[7] * v[2] + i[9] * v[3]
    out[4] = i[6] * v[2] - i[8] * v[0] + i[9] * v[4]
    out[5] = i[7] * v[0] - i[6] * v[1] + i[9] * v[5]


@njit(cache=True)
def compensate(
    cinert: np.ndarray,
    cvel: np.ndarray,
    cdof: np.ndarray,
    cdof_dot: np.ndarray,
    qvel: np.ndarray,
    bias: np.ndarray,
    weights: np.ndarray,
    body_ids: np.ndarray,
    gravity: np.ndarray,
    sims: np.ndarray,
    out: np.ndarray,
) -> None:  # pragma: no cover (compiled)
    """out[s] = bias[s] + sum_b weights[s, b] bias_b(s) for the simulations `sims`: the estimate model's bias.

    bias_b is body b's own term of `mj_rne` (zero joint acceleration), from
    MuJoCo's c-frame kinematics of the state: with the bias acceleration
    cacc_k = -gravity + sum_{j <= k} cdof_dot_j qvel_j, the body's wrench is
    w_k = I_k cacc_k + cvel_k x* (I_k cvel_k), and joint i feels
    cdof_i . sum_{k >= i} w_k. With bias = MuJoCo's `qfrc_bias` (the true
    model) and weights = f - 1 the result is the bias of the model with every
    body scaled by f, and exactly `qfrc_bias` at f = 1.

    Args:
        cinert: (N, nbody, 10) MuJoCo `cinert`.
        cvel: (N, nbody, 6) `cvel`.
        cdof: (N, n, 6) `cdof`.
        cdof_dot: (N, n, 6) `cdof_dot`.
        qvel: (N, n) joint velocities.
        bias: (N, n) `qfrc_bias`.
        weights: (N, n) one weight per moving body.
        body_ids: (n,) the moving bodies in chain order (body k carries dof k).
        gravity: (3,) `opt.gravity`.
        sims: (S,) the simulations to compute.
        out: (N, n) written at rows `sims`.
    """
    n = body_ids.shape[0]
    cacc = np.empty(6)
    a = np.empty(6)
    c = np.empty(6)
    w = np.empty((n, 6))
    for s in sims:
        cacc[:3] = 0.0
        cacc[3:] = -gravity
        for k in range(n):
            b = body_ids[k]
            for r in range(6):
                cacc[r] += cdof_dot[s, k, r] * qvel[s, k]
            _mul_inert(cinert[s, b], cacc, a)
            _mul_inert(cinert[s, b], cvel[s, b], c)
            v = cvel[s, b]
            wk = weights[s, k]
            # a + v x* c, the spatial force cross product
            w[k, 0] = wk * (a[0] + v[1] * c[2] - v[2] * c[1] + v[4] * c[5] - v[5] * c[4])
            w[k, 1] = wk * (a[1] + v[2] * c[0] - v[0] * c[2] + v[5] * c[3] - v[3] * c[5])
            w[k, 2] = wk * (a[2] + v[0] * c[1] - v[1] * c[0] + v[3] * c[4] - v[4] * c[3])
            w[k, 3] = wk * (a[3] + v[1] * c[5] - v[2] * c[4])
            w[k, 4] = wk * (a[4] + v[2] * c[3] - v[0] * c[5])
            w[k, 5] = wk * (a[5] + v[0] * c[4] - v[1] * c[3])
        for r in range(6):
            a[r] = 0.0
        for k in range(n - 1, -1, -1):
            t = 0.0
            for r in range(6):
                a[r] += w[k, r]
                t += cdof[s, k, r] * a[r]
            out[s, k] = bias[s, k] + t


def estimate_bias(model: mujoco.MjModel, data: mujoco.MjData, body_ids: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """The bias of the model with the moving bodies scaled by `factors`, at `data`'s state (after mj_forward), (n,).

    One simulation's `compensate`; `data` must hold the kinematics of the
    state (mj_forward or the stages up to velocity).
    """
    n = len(body_ids)
    out = np.zeros((1, n))
    compensate(
        data.cinert[None],
        data.cvel[None],
        data.cdof[None],
        data.cdof_dot[None],
        data.qvel[None, :n],
        data.qfrc_bias[None, :n],
        (np.asarray(factors, dtype=float) - 1.0)[None],
        np.asarray(body_ids, dtype=np.int64),
        np.array(model.opt.gravity),
        np.zeros(1, dtype=np.int64),
        out,
    )
    return out[0]


@dataclass(frozen=True)
class Pose:
    """An upright equilibrium: where the arm stands and how it was found."""

    qpos: np.ndarray
    residual: float  # max |gravity torque| there (N m)
    source: str  # "given", "keyframe" or "newton (k iterations)"


class ArmModel:
    """A compiled arm checked as a serial chain of hinges, with its factors, pose and gravity stiffness.

    Args:
        model: the `MjModel` (its inertial values are the truth).
        pose: the upright equilibrium (n,) if known, or None to take the
            model's first keyframe if it has one, else to search from `start`.
        start: (n,) a start pose for the Newton search (default zeros).
        joint_limits: "refuse" (default): a pose outside a limited joint's
            range raises ValueError; "disable": joint limits are switched off
            in the model (the `limit` disable flag), so the arm can stand
            wherever gravity balances it.

    Attributes:
        n: joints (= factors).
        body_ids: (n,) moving body ids in chain order; factor k is body k.
        factor_names: the moving bodies' names.
        joint_names: the joints' names.
        pose: the `Pose`.
        G: (n, n, n) gravity-torque Jacobians G_b at the pose.
        identifiable: (n,) bool, G_b != 0 (relative to the largest).
        loaded: (n,) bool, joints on which gravity acts as a spring at the
            pose (diagonal of sum_b G_b nonzero); the others are neutral: they
            drift, they do not oscillate.
        pivot: the first loaded joint (the default push goes there).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        pose: Sequence[float] | np.ndarray | None = None,
        start: Sequence[float] | np.ndarray | None = None,
        joint_limits: str = "refuse",
    ) -> None:
        self.model = model
        self.n = n = check_serial_hinge_chain(model)
        self.body_ids = np.array([model.jnt_bodyid[j] for j in range(n)])
        self.factor_names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(b)) or f"body{b}" for b in self.body_ids
        ]
        self.joint_names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint{j}" for j in range(n)]
        if joint_limits not in ("refuse", "disable"):
            raise ValueError(f"joint_limits must be 'refuse' or 'disable', got {joint_limits!r}")
        if joint_limits == "disable":
            model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_LIMIT)
        self.limits_active = joint_limits == "refuse" and bool(model.jnt_limited.any())
        self.data = mujoco.MjData(model)
        if pose is not None:
            q = self._check_q(pose, "pose")
            self.pose = Pose(q, self._residual(q), "given")
        elif model.nkey > 0:
            q = np.array(model.key_qpos[0])
            self.pose = Pose(q, self._residual(q), "keyframe")
        else:
            self.pose = self.find_pose(np.zeros(n) if start is None else self._check_q(start, "start"))
        scale = self.gravity_scale()
        if not self.pose.residual <= 1e-8 * scale:
            raise ValueError(
                f"the pose {self.pose.qpos.tolist()} ({self.pose.source}) is not an equilibrium: gravity torque "
                f"{self.pose.residual:.3g} N m (more than 1e-8 of the arm's {scale:.3g} N m scale)"
            )
        if self.limits_active:
            lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
            outside = model.jnt_limited.astype(bool) & ((self.pose.qpos < lo) | (self.pose.qpos > hi))
            if outside.any():
                j = int(np.flatnonzero(outside)[0])
                raise ValueError(
                    f"the upright pose puts joint {self.joint_names[j]!r} at {self.pose.qpos[j]:.6g} rad, outside its "
                    f"range [{lo[j]:.6g}, {hi[j]:.6g}]; pass joint_limits='disable' to run without joint limits"
                )
        self.G = self.gravity_jacobians(self.pose.qpos)
        norms = np.linalg.norm(self.G.reshape(n, -1), axis=1)
        self.identifiable = norms > IDENTIFIABLE_RTOL * norms.max()
        if not self.identifiable.any():
            raise ValueError("no body's gravity torque changes about this pose: nothing to identify")
        stiff = np.abs(np.diagonal(self.G.sum(axis=0)))
        self.loaded = stiff > IDENTIFIABLE_RTOL * stiff.max()
        self.pivot = int(np.flatnonzero(self.loaded)[0])

    def _check_q(self, q: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
        try:
            arr = np.asarray(q, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"{what} must be {self.n} joint angles (rad), got {q!r}") from exc
        if arr.shape != (self.n,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{what} must be {self.n} finite joint angles (rad), got {q!r}")
        return arr

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """MuJoCo's gravity torques (qfrc_bias at zero velocity), (n,)."""
        d = self.data
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(self.model, d)
        return np.array(d.qfrc_bias)

    def _residual(self, q: np.ndarray) -> float:
        return float(np.max(np.abs(self.gravity_torque(q))))

    def gravity_scale(self) -> float:
        """sum_b m_b g r_b: the gravity torque the arm's moving bodies can reach (N m), for tolerances."""
        d = self.data
        mujoco.mj_kinematics(self.model, d)
        g = float(np.linalg.norm(self.model.opt.gravity))
        base = d.xanchor[0]
        r = np.linalg.norm(d.xipos[self.body_ids] - base, axis=1)
        return float(np.sum(self.model.body_mass[self.body_ids] * g * np.maximum(r, 1e-3)))

    def gravity_jacobians(self, q: np.ndarray) -> np.ndarray:
        """G_b = d(gravity torque of body b alone)/dq at q, exact for a serial hinge chain, (n, n, n).

        Body b's gravity torque is tau_b = m_b g dz_b/dq (its COM height z_b),
        so G_b[i, j] = m_b g d2 z_b / dq_i dq_j with, for joints i <= j <= b
        (axis a, anchor o, COM p, world frame),
        d2 p / dq_i dq_j = a_i x (a_j x (p - o_j)).
        """
        m, d, n = self.model, self.data, self.n
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        g = -float(m.opt.gravity[2])
        axes, anchors = np.array(d.xaxis[:n]), np.array(d.xanchor[:n])
        out = np.zeros((n, n, n))
        for k, b in enumerate(self.body_ids):
            p = d.xipos[b]
            for i in range(k + 1):
                for j in range(i, k + 1):
                    h = np.cross(axes[i], np.cross(axes[j], p - anchors[j]))[2]
                    out[k, i, j] = out[k, j, i] = m.body_mass[b] * g * h
        return out

    def find_pose(self, start: np.ndarray, *, iterations: int = 50) -> Pose:
        """The upright equilibrium nearest `start`: damped Newton on MuJoCo's gravity torques.

        Each step solves (H^T H + lambda I) dq = -H^T tau with H = sum_b G_b,
        the exact gravity Hessian (singular at upright along neutral joints,
        hence the damping lambda = 1e-9 of its largest entry squared), and halves
        the step until the residual decreases; it stops at round-off (1e-15 of
        the arm's gravity scale sum_b m_b g r_b) or when the residual no longer
        falls. Raises ValueError if the
        residual does not reach 1e-12 of the arm's gravity scale, or if the
        equilibrium found is not upright (no unstable direction, or the moving
        bodies' mass centre below the first joint: the arm hangs).
        """
        q = np.array(start, dtype=float)
        scale = self.gravity_scale()
        tau = self.gravity_torque(q)
        res = float(np.max(np.abs(tau)))
        it = 0
        # Iterate until the residual reaches round-off or stops falling.
        for it in range(1, iterations + 1):  # noqa: B007
            if res <= 1e-15 * scale:
                break
            H = self.gravity_jacobians(q).sum(axis=0)
            lam = 1e-9 * float(np.max(np.abs(H))) ** 2 + 1e-300
            dq = -np.linalg.solve(H.T @ H + lam * np.eye(self.n), H.T @ tau)
            step, trial = 1.0, tau
            for _ in range(30):
                trial = self.gravity_torque(q + step * dq)
                if np.max(np.abs(trial)) < res:
                    break
                step /= 2
            else:
                break
            q, tau = q + step * dq, trial
            res = float(np.max(np.abs(tau)))
        if not res <= 1e-12 * scale:
            raise ValueError(
                f"no upright equilibrium found from {start.tolist()}: after Newton's method the gravity torque is "
                f"still {res:.3g} N m at {q.tolist()}; give the pose or a better start"
            )
        H = self.gravity_jacobians(q).sum(axis=0)
        if np.linalg.eigvalsh(H).min() >= -1e-9 * scale or not self.stands_up(q):
            raise ValueError(
                f"the equilibrium found from {start.tolist()} at {q.tolist()} is not upright (the arm hangs: no "
                "unstable direction, or its mass centre below the first joint); give a start nearer the upright pose"
            )
        return Pose(q, res, f"newton ({it} iterations)")

    def stands_up(self, q: np.ndarray) -> bool:
        """Whether the moving bodies' mass centre is above the first joint's anchor at q."""
        d = self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(self.model, d)
        masses = self.model.body_mass[self.body_ids]
        return bool(masses @ d.xipos[self.body_ids, 2] > masses.sum() * d.xanchor[0, 2])

    def mass_matrix(self, q: np.ndarray | None = None) -> np.ndarray:
        """The joint-space inertia (armature included) at q (default the pose), `mj_fullM`, (n, n)."""
        d = self.data
        d.qpos[:] = self.pose.qpos if q is None else q
        mujoco.mj_forward(self.model, d)
        M = np.zeros((self.n, self.n))
        mujoco.mj_fullM(self.model, d, M)
        return M

    def stiffness(self, factors: np.ndarray) -> np.ndarray:
        """K(f) = -sum_b (f_b - 1) G_b at the pose, (n, n)."""
        return -np.einsum("b,bij->ij", np.asarray(factors, dtype=float) - 1.0, self.G)

    def linear_modes(self, factors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Modes of M qddot = -K(f) (q - q*): squared frequencies (n,) ascending and shapes (n, n), one per column.

        Solved as K phi = omega^2 M phi through the Cholesky factor of M;
        omega^2 < 0 is an unstable mode, 0 a neutral one.
        """
        L = np.linalg.cholesky(self.mass_matrix())
        Li = np.linalg.inv(L)
        lam, u = np.linalg.eigh(Li @ self.stiffness(factors) @ Li.T)
        return lam, Li.T @ u

    def linear_frequencies(self, factors: np.ndarray) -> np.ndarray:
        """Linear-theory modal frequencies (rad/s) for the factors, ascending; 0 for unstable or neutral modes."""
        return np.sqrt(np.maximum(self.linear_modes(factors)[0], 0.0))


def check_serial_hinge_chain(model: mujoco.MjModel) -> int:
    """The number of joints n of a serial chain of hinges (joint k on body k of the chain), or a ValueError.

    Bodies welded to the world (a fixed base) are allowed; every other body
    must carry exactly one hinge and be the child of the previous one.
    """
    if model.njnt == 0:
        raise ValueError("the model has no joints: need a serial chain of hinge joints")
    bad = [j for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE]
    if bad:
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, bad[0])
        raise ValueError(f"joint {name!r} is not a hinge: only serial chains of hinge joints are supported")
    n = model.njnt
    bodies = [int(model.jnt_bodyid[j]) for j in range(n)]
    if len(set(bodies)) != n:
        raise ValueError("a body carries several joints: only one hinge per body is supported")
    for k, b in enumerate(bodies):
        parent = int(model.body_parentid[b])
        if k > 0 and parent != bodies[k - 1]:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
            raise ValueError(f"body {name!r} is not the child of the previous jointed body: not a serial chain")
        if model.body_dofadr[b] != k:
            raise ValueError("joints must be ordered from the base outward (dof k on the k-th body)")
    for b in range(1, model.nbody):
        if b not in bodies and model.body_weldid[b] != 0:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
            raise ValueError(f"body {name!r} has no joint but moves with the chain: merge it into its parent")
    g = np.asarray(model.opt.gravity)
    if not (g[0] == 0.0 and g[1] == 0.0 and g[2] < 0.0):
        raise ValueError(f"gravity must point along -z, got {g.tolist()}")
    return n

"""The compiled arm engine: N experiments of one serial hinge arm in numba, on MuJoCo's equations.

`engine="compiled"` for `osc_env.arm.experiment.ArmExperiment` (docs/method.md
section 11). The plant is built from the `MjModel`'s kinematic and inertial
arrays (`body_parentid`, `body_pos`, `body_quat`, `jnt_axis`, `jnt_pos`,
`qpos0`, `body_ipos`, `body_iquat`, `body_mass`, `body_inertia`,
`dof_armature`, `dof_damping`), so any arm that `ArmModel` accepts runs on it,
fused and locked bodies included (they are parts of their carriers' inertials
once loaded). Per step and simulation, in spatial vectors about the world
origin (MuJoCo's `cinert` layout, `osc_env.arm.kernels._mul_inert`):

1. the kinematics of the joint angles (MuJoCo's `mj_kinematics`: each body's
   frame from its parent's, `body_pos`, `body_quat`, then the hinge turned by
   q - qpos0 about `jnt_axis` through `jnt_pos`), the joint axes as motion
   vectors and each body's spatial inertia;
2. the bias by recursive Newton-Euler at zero acceleration (MuJoCo's
   `mj_rne`), each body's wrench kept apart so that the estimate's bias is
   the plant's plus sum_b (f_b - 1) times body b's term, as
   `osc_env.arm.kernels.compensate` forms it from MuJoCo's own kinematics
   (at f = 1 the estimate equals the plant's bias to the bit);
3. the joint-space inertia by composite rigid bodies, plus `dof_armature`;
4. MuJoCo's Euler step (`mj_EulerSkip`): f = (-damping qdot - bias) +
   qfrc_applied, qacc = M^-1 f, and with joint damping (and its `eulerdamp`
   flag on) qacc = (M + h diag(damping))^-1 f instead; qdot += h qacc, then
   q += h qdot. `implicitfast` is the same step for these models (its
   velocity derivative is the joint damping alone).

The experiment is the MuJoCo engine's (`osc_env.arm.experiment`), line for
line: the readings and their noise from the same seeded streams, the control
delay, the actuator noise, the torque limit, `substeps` MuJoCo steps of
dt / substeps per control step with the torque held, the fall rule and its
reasons (`osc_env.arm.steps.bookkeep`, the same compiled function; the energy
rule of `FallRule` as `tipped` applies it, on this engine's own heights, and
the push's drift taken off from `drift_exit`'s step on, as `drift_clears`),
MuJoCo's
warnings (a NaN or a value beyond 1e10 in qpos or qvel before a step, or in
the explicit qacc) as a "nonfinite" fall, and the measurement
(`osc_env.plant.measure.RateMeter`, fed chunk by chunk). The results agree
with the MuJoCo engine's up to the round-off of the dynamics
(tests/test_compiled_arm.py).

What it cannot hold is refused in one line (`check_compiled_arm`): Coulomb
friction (`dof_frictionloss`, MuJoCo's constraint solver), the rk4 and
implicit integrators, a joint that is not a hinge, polynomial damping,
actuator damping, gravity compensation, fluid forces, tendons, plugins and
flexes, and a pose inside a joint stop's margin.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from typing import TYPE_CHECKING, Any, NamedTuple

import mujoco
import numba
import numpy as np
from numba import njit

from osc_env.arm.steps import FALL_REASONS, STILL, bookkeep, start_measurement, step_buffers, stops
from osc_env.plant.config import check_compiled
from osc_env.plant.protocol import CHUNK, NoiseStreams, batch_threads, sensor_streams, torque_streams
from osc_env.plant.result import ExperimentResult, make_results

if TYPE_CHECKING:
    from osc_env.arm.experiment import ArmExperiment

__all__ = ["ArmArrays", "arm_arrays", "bias_and_mass", "check_compiled_arm", "run_compiled"]

#: MuJoCo's `mjMAXVAL`: a state or acceleration beyond it (or NaN) is a warning, `mju_isBad`.
MAX_VALUE = 1e10
#: Simulations a thread advances together, step by step (their kinematics fit the L1 cache).
BLOCK = 16
#: Samples (steps x simulations) per chunk of readings and draws, at least `CHUNK` steps a chunk.
SPAN = 2**17


class ArmArrays(NamedTuple):
    """The arm as the kernels read it: n moving bodies in chain order (body k carries joint k).

    Attributes:
        base: (4, 3) the frame the first moving body hangs from, in the world (rows 0-2: its rotation
            matrix; row 3: its origin).
        body_pos: (n, 3) each body's origin in its parent's frame (`body_pos`).
        body_mat: (n, 3, 3) each body's rotation in its parent's frame (`body_quat` as a matrix).
        jnt_pos: (n, 3) the hinge's anchor in the body's frame.
        jnt_axis: (n, 3) the hinge's axis in the body's frame.
        turn: (n, 3, 3, 3) body_mat times 1, K and K^2, K the axis's cross-product matrix (the hinge's
            rotation by a is body_mat (1 + sin(a) K + (1 - cos(a)) K^2)).
        frame: (n, 2, 3) body_mat times jnt_pos and times jnt_axis: the anchor and the axis in the parent's
            frame.
        qpos0: (n,) the joint angles at which the body frames are as given.
        ipos: (n, 3) the centre of mass in the body's frame.
        imat: (n, 3, 3) the principal axes of inertia in the body's frame (`body_iquat`).
        inertia: (n, 3) the principal moments of inertia about the centre of mass.
        mass: (n,) the masses.
        armature: (n,) `dof_armature`.
        damping: (n,) the joint damping the step applies (0 where MuJoCo's damper is disabled).
        gravity: (3,) `opt.gravity` (0 where gravity is disabled).
        implicit: 1 when damping enters the step implicitly (`mj_EulerSkip`), else 0.
        geom: (n, 53) body_pos, turn, frame, jnt_pos, qpos0, ipos, the rotational inertia about the centre
            of mass in the body's frame (imat diag(inertia) imat^T, 9) and mass side by side, row by row: what
            the kinematics reads, in one array.
    """

    base: np.ndarray
    body_pos: np.ndarray
    body_mat: np.ndarray
    jnt_pos: np.ndarray
    jnt_axis: np.ndarray
    turn: np.ndarray
    frame: np.ndarray
    qpos0: np.ndarray
    ipos: np.ndarray
    imat: np.ndarray
    inertia: np.ndarray
    mass: np.ndarray
    armature: np.ndarray
    damping: np.ndarray
    gravity: np.ndarray
    implicit: int
    geom: np.ndarray


def _quat_mat(quat: np.ndarray) -> np.ndarray:
    """The rotation matrix of a (4,) quaternion w x y z (normalised first, as MuJoCo's `mju_quat2Mat` assumes)."""
    out = np.zeros(9)
    mujoco.mju_quat2Mat(out, np.asarray(quat, dtype=float) / np.linalg.norm(quat))
    return out.reshape(3, 3)


def check_compiled_arm(model: mujoco.MjModel, *, pose: np.ndarray, limits_active: bool) -> None:
    """Refuse, in one ValueError ending in "use engine='mujoco'", what the compiled arm engine does not reproduce.

    Args:
        model: the experiment's `MjModel` (its options set as the experiment runs it).
        pose: (n,) the upright pose the experiment starts from.
        limits_active: whether joint stops are on (a pose inside a stop's margin would engage MuJoCo's limit
            constraint, which this engine does not solve).

    Raises:
        ValueError: naming the first element or option that cannot be reproduced.
    """
    tail = "; use engine='mujoco'"
    integrator = int(model.opt.integrator)
    names = {int(v): k for k, v in mujoco.mjtIntegrator.__members__.items()}
    if integrator not in (int(mujoco.mjtIntegrator.mjINT_EULER), int(mujoco.mjtIntegrator.mjINT_IMPLICITFAST)):
        raise ValueError(
            f"the compiled arm engine reproduces integrators euler and implicitfast only, got {names[integrator]}{tail}"
        )
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint {j}"
            raise ValueError(f"the compiled arm engine runs hinge joints only, and {name!r} is not one{tail}")
    friction = np.asarray(model.dof_frictionloss)
    if np.any(friction != 0):
        raise ValueError(
            "the compiled arm engine does not reproduce frictionloss (MuJoCo's constraint solver), got "
            f"dof_frictionloss {friction.tolist()}{tail}"
        )
    checks = (
        ("polynomial joint damping (dof_dampingpoly)", np.any(model.dof_dampingpoly != 0)),
        ("actuator damping", np.any(model.actuator_damping != 0) or np.any(model.actuator_dampingpoly != 0)),
        ("gravity compensation (body_gravcomp)", np.any(model.body_gravcomp != 0)),
        ("fluid forces (density, viscosity, wind)", bool(model.opt.density or model.opt.viscosity)),
        ("fluid forces (density, viscosity, wind)", np.any(model.opt.wind != 0)),
        ("tendons", model.ntendon > 0),
        ("engine plugins", model.nplugin > 0),
        ("flexes", model.nflex > 0),
    )
    for what, present in checks:
        if present:
            raise ValueError(f"the compiled arm engine does not model {what}, which this arm has{tail}")
    if limits_active:
        lo, hi = stops(model, True)
        inside = (pose < lo) | (pose > hi)  # MuJoCo's limit acts where the distance to the stop is below the margin
        if np.any(inside):
            j = int(np.flatnonzero(inside)[0])
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) or f"joint {j}"
            raise ValueError(
                f"the pose puts {name!r} at {pose[j]:.6g} rad, outside [{lo[j]:.6g}, {hi[j]:.6g}] (its range less "
                f"its margin), where MuJoCo's limit constraint acts, which the compiled arm engine does not solve{tail}"
            )


def arm_arrays(model: mujoco.MjModel, body_ids: np.ndarray) -> ArmArrays:
    """The kernels' arrays (`ArmArrays`) of a serial hinge chain whose moving bodies are `body_ids` (n,).

    The bodies above the first moving one are welded to the world; their frames are composed from
    `body_pos` and `body_quat` into `base`.
    """
    ids = [int(b) for b in body_ids]
    chain = []
    b = int(model.body_parentid[ids[0]])
    while b != 0:
        chain.append(b)
        b = int(model.body_parentid[b])
    rot, origin = np.eye(3), np.zeros(3)
    for b in reversed(chain):
        origin = origin + rot @ model.body_pos[b]
        rot = rot @ _quat_mat(model.body_quat[b])
    flags = int(model.opt.disableflags)
    off = mujoco.mjtDisableBit
    damper = not flags & int(off.mjDSBL_DAMPER)
    damping = np.array(model.dof_damping[: len(ids)], dtype=float) if damper else np.zeros(len(ids))
    euler = int(model.opt.integrator) == int(mujoco.mjtIntegrator.mjINT_EULER)
    implicit = bool(np.any(damping > 0)) and (not euler or not flags & int(off.mjDSBL_EULERDAMP))
    gravity = np.zeros(3) if flags & int(off.mjDSBL_GRAVITY) else np.array(model.opt.gravity, dtype=float)
    jnt = [int(model.body_jntadr[b]) for b in ids]
    n = len(ids)
    mats = [_quat_mat(model.body_quat[b]) for b in ids]
    axes = [np.asarray(model.jnt_axis[j], dtype=float) for j in jnt]
    cross = [np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]]) for u in axes]
    turn = [[b, b @ k, b @ k @ k] for b, k in zip(mats, cross, strict=True)]
    frame = [[b @ model.jnt_pos[j], b @ u] for b, j, u in zip(mats, jnt, axes, strict=True)]
    parts: dict[str, Any] = dict(
        base=np.ascontiguousarray(np.vstack([rot, origin[None]])),
        body_pos=np.ascontiguousarray(model.body_pos[ids], dtype=float),
        body_mat=np.ascontiguousarray(mats),
        jnt_pos=np.ascontiguousarray(model.jnt_pos[jnt], dtype=float),
        jnt_axis=np.ascontiguousarray(model.jnt_axis[jnt], dtype=float),
        turn=np.ascontiguousarray(turn, dtype=float),
        frame=np.ascontiguousarray(frame, dtype=float),
        qpos0=np.ascontiguousarray(model.qpos0[model.jnt_qposadr[jnt]], dtype=float),
        ipos=np.ascontiguousarray(model.body_ipos[ids], dtype=float),
        imat=np.ascontiguousarray([_quat_mat(model.body_iquat[b]) for b in ids]),
        inertia=np.ascontiguousarray(model.body_inertia[ids], dtype=float),
        mass=np.ascontiguousarray(model.body_mass[ids], dtype=float),
        armature=np.ascontiguousarray(model.dof_armature[: len(ids)], dtype=float),
        damping=np.ascontiguousarray(damping),
        gravity=gravity,
        implicit=int(implicit),
    )
    columns = ("body_pos", "turn", "frame", "jnt_pos", "qpos0", "ipos")
    ibody = np.einsum("kij,kj,klj->kil", parts["imat"], parts["inertia"], parts["imat"])
    geom = np.hstack([np.reshape(parts[c], (n, -1)) for c in columns] + [ibody.reshape(n, 9), parts["mass"][:, None]])
    assert geom.shape == (n, GEOM_WIDTH)
    return ArmArrays(**parts, geom=np.ascontiguousarray(geom))


# ---------------------------------------------------------------------------------------------------------------
# The dynamics, compiled. Scratch arrays are passed in so that the per-step kernels allocate nothing.

#: The rotational inertia's entries in MuJoCo's `cinert` order: xx, yy, zz, xy, xz, yz.
_ROWS = np.array([0, 1, 2, 0, 0, 1])
_COLS = np.array([0, 1, 2, 1, 2, 2])
#: Offsets in a row of `ArmArrays.geom`: body_pos (3), turn (27), frame (6), jnt_pos (3), qpos0 (1), ipos (3),
#: the rotational inertia in the body's frame (9), mass (1).
_POS, _TURN, _FRAME, _JPOS, _QPOS0, _IPOS, _IBODY, _MASS = 0, 3, 30, 36, 39, 40, 43, 52
GEOM_WIDTH = 53


#: `steps.bookkeep` (the MuJoCo engine's bookkeeping, the same source) compiled into the kernel: called as a
#: function, its seventeen arrays cost reference counting on every simulation's step.
_bookkeep = njit(cache=True, nogil=True, inline="always")(bookkeep.py_func)

#: Rows of the dynamics' (5, 10) scratch `vecs` in `_rne`: the body's velocity and acceleration, the
#: cross product, and two sums of the bodies' wrenches.
_VEL, _ACC, _TMP, _FA, _FC = 0, 1, 2, 3, 4


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _inert_times(
    i0: float,
    i1: float,
    i2: float,
    i3: float,
    i4: float,
    i5: float,
    i6: float,
    i7: float,
    i8: float,
    i9: float,
    x0: float,
    x1: float,
    x2: float,
    x3: float,
    x4: float,
    x5: float,
) -> tuple[float, float, float, float, float, float]:  # pragma: no cover (compiled)
    """The 10-vector inertia i times the motion 6-vector x: `osc_env.arm.kernels._mul_inert`'s operations, on
    scalars (an array handed to a helper costs reference counting on every call)."""
    return (
        i0 * x0 + i3 * x1 + i4 * x2 - i8 * x4 + i7 * x5,
        i3 * x0 + i1 * x1 + i5 * x2 + i8 * x3 - i6 * x5,
        i4 * x0 + i5 * x1 + i2 * x2 - i7 * x3 + i6 * x4,
        i8 * x1 - i7 * x2 + i9 * x3,
        i6 * x2 - i8 * x0 + i9 * x4,
        i7 * x0 - i6 * x1 + i9 * x5,
    )  # fmt: skip


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _kinematics(
    base: np.ndarray,
    geom: np.ndarray,
    qs: np.ndarray,
    s: int,
    dofs: np.ndarray,
    cins: np.ndarray,
    heights: np.ndarray,
    b: int,
    work: np.ndarray,
) -> None:  # pragma: no cover (compiled)
    """The kinematics of joint angles qs[s] (n,) (`ArmArrays.base` and `.geom`): dofs[b] (n, 6) the joint axes as
    motion vectors about the world origin (MuJoCo's `cdof` layout: angular, then linear), cins[b] (n, 10)
    the bodies' spatial inertias about the origin (`cinert` layout), heights[b] (2, n) the z of each body's centre of
    mass (`xipos`) and of its joint's anchor (`xanchor`). work: (5, 3, 3) scratch."""
    n = qs.shape[1]
    # work[ro] the body's rotation, work[nw] the next one (they swap every body), work[2] the hinge's turn,
    # work[3] the inertia's principal part; work[4] rows 0, 1, 2: the origin p, the anchor and the centre of
    # mass. Everything is indexed in place: a view (work[0], geom[k]) costs reference counting in the loop.
    ro, nw = 0, 1
    for r in range(3):
        work[4, 0, r] = base[3, r]
        for col in range(3):
            work[ro, r, col] = base[r, col]
    for k in range(n):
        # the body's frame before its joint turns: the parent's frame moved by body_pos
        for r in range(3):
            work[4, 0, r] += (
                work[ro, r, 0] * geom[k, _POS] + work[ro, r, 1] * geom[k, _POS + 1] + work[ro, r, 2] * geom[k, _POS + 2]
            )
        for r in range(3):
            work[4, 1, r] = (
                work[ro, r, 0] * geom[k, _FRAME]
                + work[ro, r, 1] * geom[k, _FRAME + 1]
                + work[ro, r, 2] * geom[k, _FRAME + 2]
                + work[4, 0, r]
            )
            dofs[b, k, r] = (
                work[ro, r, 0] * geom[k, _FRAME + 3]
                + work[ro, r, 1] * geom[k, _FRAME + 4]
                + work[ro, r, 2] * geom[k, _FRAME + 5]
            )
        # the hinge: body_quat times a rotation by q - qpos0 about the axis in the body's frame (Rodrigues:
        # B (1 + sin K + (1 - cos) K^2), K the axis's cross-product matrix)
        angle = qs[s, k] - geom[k, _QPOS0]
        sn, vc = math.sin(angle), 1.0 - math.cos(angle)
        for r in range(3):
            for col in range(3):
                e = _TURN + 3 * r + col
                work[2, r, col] = geom[k, e] + sn * geom[k, e + 9] + vc * geom[k, e + 18]
        for r in range(3):  # the new rotation: the old one times the turn
            for col in range(3):
                work[nw, r, col] = (
                    work[ro, r, 0] * work[2, 0, col]
                    + work[ro, r, 1] * work[2, 1, col]
                    + work[ro, r, 2] * work[2, 2, col]
                )
        ro, nw = nw, ro
        # the frame turns about the anchor
        for r in range(3):
            work[4, 0, r] = work[4, 1, r] - (
                work[ro, r, 0] * geom[k, _JPOS]
                + work[ro, r, 1] * geom[k, _JPOS + 1]
                + work[ro, r, 2] * geom[k, _JPOS + 2]
            )
        heights[b, 1, k] = work[4, 1, 2]
        dofs[b, k, 3] = work[4, 1, 1] * dofs[b, k, 2] - work[4, 1, 2] * dofs[b, k, 1]
        dofs[b, k, 4] = work[4, 1, 2] * dofs[b, k, 0] - work[4, 1, 0] * dofs[b, k, 2]
        dofs[b, k, 5] = work[4, 1, 0] * dofs[b, k, 1] - work[4, 1, 1] * dofs[b, k, 0]
        # the centre of mass and the inertia about the origin: R I_body R^T + m (|c|^2 - c c^T)
        for r in range(3):
            work[4, 2, r] = (
                work[4, 0, r]
                + work[ro, r, 0] * geom[k, _IPOS]
                + work[ro, r, 1] * geom[k, _IPOS + 1]
                + work[ro, r, 2] * geom[k, _IPOS + 2]
            )
        for r in range(3):
            for col in range(3):
                e = _IBODY + col
                work[3, r, col] = (
                    work[ro, r, 0] * geom[k, e] + work[ro, r, 1] * geom[k, e + 3] + work[ro, r, 2] * geom[k, e + 6]
                )
        m = geom[k, _MASS]
        cx, cy, cz = work[4, 2, 0], work[4, 2, 1], work[4, 2, 2]
        cc = cx * cx + cy * cy + cz * cz
        for a in range(6):
            r = _ROWS[a]
            col = _COLS[a]
            v = work[3, r, 0] * work[ro, col, 0] + work[3, r, 1] * work[ro, col, 1] + work[3, r, 2] * work[ro, col, 2]
            if a < 3:
                v += m * (cc - work[4, 2, r] * work[4, 2, r])
            else:
                v -= m * work[4, 2, r] * work[4, 2, col]
            cins[b, k, a] = v
        cins[b, k, 6], cins[b, k, 7], cins[b, k, 8], cins[b, k, 9] = m * cx, m * cy, m * cz, m
        heights[b, 0, k] = cz


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _rne(
    gravity: np.ndarray,
    dofs: np.ndarray,
    cins: np.ndarray,
    b: int,
    qvels: np.ndarray,
    s: int,
    weights: np.ndarray,
    ws: int,
    bias: np.ndarray,
    estimate: np.ndarray,
    wrench: np.ndarray,
    vecs: np.ndarray,
) -> None:  # pragma: no cover (compiled)
    """MuJoCo's `mj_rne` at zero acceleration: bias (n,) = qfrc_bias; estimate (n,) = bias plus
    sum_b weights[b] (body b's term), `compensate`'s sum. wrench: (n, 6), vecs: (5, 10) scratch."""
    n = qvels.shape[1]
    ve, ac, tm, fa, fc = _VEL, _ACC, _TMP, _FA, _FC  # rows of vecs, indexed in place (see `_kinematics`)
    for r in range(3):
        vecs[ve, r] = 0.0
        vecs[ve, 3 + r] = 0.0
        vecs[ac, r] = 0.0
        vecs[ac, 3 + r] = -gravity[r]
    for k in range(n):
        qd = qvels[s, k]
        # cdof_dot = cvel x cdof (motion cross product) with the parent's velocity; then the body's velocity
        v0, v1, v2, v3, v4, v5 = vecs[ve, 0], vecs[ve, 1], vecs[ve, 2], vecs[ve, 3], vecs[ve, 4], vecs[ve, 5]
        vecs[tm, 0] = v1 * dofs[b, k, 2] - v2 * dofs[b, k, 1]
        vecs[tm, 1] = v2 * dofs[b, k, 0] - v0 * dofs[b, k, 2]
        vecs[tm, 2] = v0 * dofs[b, k, 1] - v1 * dofs[b, k, 0]
        vecs[tm, 3] = v1 * dofs[b, k, 5] - v2 * dofs[b, k, 4] + v4 * dofs[b, k, 2] - v5 * dofs[b, k, 1]
        vecs[tm, 4] = v2 * dofs[b, k, 3] - v0 * dofs[b, k, 5] + v5 * dofs[b, k, 0] - v3 * dofs[b, k, 2]
        vecs[tm, 5] = v0 * dofs[b, k, 4] - v1 * dofs[b, k, 3] + v3 * dofs[b, k, 1] - v4 * dofs[b, k, 0]
        for r in range(6):
            vecs[ac, r] += vecs[tm, r] * qd
            vecs[ve, r] += dofs[b, k, r] * qd
        i0, i1, i2, i3, i4 = cins[b, k, 0], cins[b, k, 1], cins[b, k, 2], cins[b, k, 3], cins[b, k, 4]
        i5, i6, i7, i8, i9 = cins[b, k, 5], cins[b, k, 6], cins[b, k, 7], cins[b, k, 8], cins[b, k, 9]
        a0, a1, a2, a3, a4, a5 = _inert_times(
            i0, i1, i2, i3, i4, i5, i6, i7, i8, i9,
            vecs[ac, 0], vecs[ac, 1], vecs[ac, 2], vecs[ac, 3], vecs[ac, 4], vecs[ac, 5],
        )  # fmt: skip
        v0, v1, v2, v3, v4, v5 = vecs[ve, 0], vecs[ve, 1], vecs[ve, 2], vecs[ve, 3], vecs[ve, 4], vecs[ve, 5]
        c0, c1, c2, c3, c4, c5 = _inert_times(i0, i1, i2, i3, i4, i5, i6, i7, i8, i9, v0, v1, v2, v3, v4, v5)
        # a + v x* c, the spatial force cross product
        wrench[k, 0] = a0 + v1 * c2 - v2 * c1 + v4 * c5 - v5 * c4
        wrench[k, 1] = a1 + v2 * c0 - v0 * c2 + v5 * c3 - v3 * c5
        wrench[k, 2] = a2 + v0 * c1 - v1 * c0 + v3 * c4 - v4 * c3
        wrench[k, 3] = a3 + v1 * c5 - v2 * c4
        wrench[k, 4] = a4 + v2 * c3 - v0 * c5
        wrench[k, 5] = a5 + v0 * c4 - v1 * c3
    for r in range(6):
        vecs[fa, r] = 0.0
        vecs[fc, r] = 0.0
    for k in range(n - 1, -1, -1):
        wk = weights[ws, k]
        t = 0.0
        e = 0.0
        for r in range(6):
            vecs[fa, r] += wrench[k, r]
            vecs[fc, r] += wk * wrench[k, r]
            t += dofs[b, k, r] * vecs[fa, r]
            e += dofs[b, k, r] * vecs[fc, r]
        bias[k] = t
        estimate[k] = t + e


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _mass(
    armature: np.ndarray, dofs: np.ndarray, cins: np.ndarray, b: int, out: np.ndarray, vecs: np.ndarray
) -> None:  # pragma: no cover (compiled)
    """The joint-space inertia (n, n) by composite rigid bodies, armature on the diagonal (`mj_fullM`).
    vecs: (5, 10) scratch."""
    n = dofs.shape[1]
    # vecs row 0: the composite inertia of the bodies from j out; row 1 its product with joint j's axis
    for r in range(10):
        vecs[0, r] = 0.0
    for j in range(n - 1, -1, -1):
        for r in range(10):
            vecs[0, r] += cins[b, j, r]
        f = _inert_times(
            vecs[0, 0], vecs[0, 1], vecs[0, 2], vecs[0, 3], vecs[0, 4], vecs[0, 5], vecs[0, 6], vecs[0, 7], vecs[0, 8],
            vecs[0, 9], dofs[b, j, 0], dofs[b, j, 1], dofs[b, j, 2], dofs[b, j, 3], dofs[b, j, 4], dofs[b, j, 5],
        )  # fmt: skip
        for r in range(6):
            vecs[1, r] = f[r]
        for i in range(j + 1):
            t = 0.0
            for r in range(6):
                t += dofs[b, i, r] * vecs[1, r]
            out[i, j] = t
            out[j, i] = t
        out[j, j] += armature[j]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _solve(a: np.ndarray, b: np.ndarray, low: np.ndarray, x: np.ndarray) -> None:  # pragma: no cover (compiled)
    """x = a^-1 b for a symmetric positive definite a (n, n), by its Cholesky factor (written into low)."""
    n = b.shape[0]
    for j in range(n):  # the factor's diagonal is kept as its inverse
        s = a[j, j]
        for k in range(j):
            s -= low[j, k] * low[j, k]
        inv = 1.0 / math.sqrt(s)
        low[j, j] = inv
        for i in range(j + 1, n):
            t = a[i, j]
            for k in range(j):
                t -= low[i, k] * low[j, k]
            low[i, j] = t * inv
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= low[i, k] * x[k]
        x[i] = t * low[i, i]
    for i in range(n - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, n):
            t -= low[k, i] * x[k]
        x[i] = t * low[i, i]


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _bad_row(x: np.ndarray, s: int) -> bool:  # pragma: no cover (compiled)
    """`_bad` on the row x[s] (indexed in place)."""
    for r in range(x.shape[1]):
        if not (-MAX_VALUE <= x[s, r] <= MAX_VALUE):
            return True
    return False


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _bad(x: np.ndarray) -> bool:  # pragma: no cover (compiled)
    """MuJoCo's `mju_isBad` on any entry: NaN or beyond `MAX_VALUE`."""
    for r in range(x.shape[0]):
        if not (-MAX_VALUE <= x[r] <= MAX_VALUE):
            return True
    return False


@njit(cache=True, error_model="numpy")
def _bias_mass(
    arm: ArmArrays, qpos: np.ndarray, qvel: np.ndarray, weights: np.ndarray, out: np.ndarray, mass: np.ndarray
) -> None:  # pragma: no cover (compiled)
    """For each row s: out[s, 0] the bias, out[s, 1] the estimate's (weights[s]), mass[s] the inertia."""
    n = arm.mass.shape[0]
    dof = np.empty((1, n, 6))
    cin = np.empty((1, n, 10))
    height = np.empty((1, 2, n))
    work = np.empty((5, 3, 3))
    vecs = np.empty((5, 10))
    wrench = np.empty((n, 6))
    for s in range(qpos.shape[0]):
        _kinematics(arm.base, arm.geom, qpos, s, dof, cin, height, 0, work)
        _rne(arm.gravity, dof, cin, 0, qvel, s, weights, s, out[s, 0], out[s, 1], wrench, vecs)
        _mass(arm.armature, dof, cin, 0, mass[s], vecs)


def bias_and_mass(
    arrays: ArmArrays, qpos: np.ndarray, qvel: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The compiled dynamics at S states: (bias, estimate, mass).

    Args:
        arrays: the arm (`arm_arrays`).
        qpos, qvel: (S, n) joint angles and rates.
        weights: (S, n) the estimate's weights f - 1 per body (default 0).

    Returns:
        bias (S, n) (MuJoCo's `qfrc_bias`), estimate (S, n) (the bias with every body scaled by
        1 + weights, `compensate`'s), mass (S, n, n) (`mj_fullM`).
    """
    qpos = np.ascontiguousarray(np.atleast_2d(qpos), dtype=float)
    qvel = np.ascontiguousarray(np.atleast_2d(qvel), dtype=float)
    w = np.zeros(qpos.shape) if weights is None else np.ascontiguousarray(np.atleast_2d(weights), dtype=float)
    out = np.zeros((len(qpos), 2, qpos.shape[1]))
    mass = np.zeros((len(qpos), qpos.shape[1], qpos.shape[1]))
    _bias_mass(arrays, qpos, qvel, w, out, mass)
    return out[:, 0], out[:, 1], mass


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _torque(
    tau: np.ndarray, pending: np.ndarray, i: int, slot: int, zt: np.ndarray, j: int, limit: float, out: np.ndarray
) -> None:  # pragma: no cover (compiled)
    """The applied torque out (n,) from the compensation tau (n,): simulation i's delay line `pending[i]`
    (delay, n) at `slot` (tau waits there, what waited is sent), plus its actuator noise `zt[i, j]` (n,) (zt
    empty without), clipped to +-limit as `np.clip` clips (NaN passes)."""
    n = tau.shape[0]
    if pending.shape[1] > 0:
        for c in range(n):
            out[c] = pending[i, slot, c]
            pending[i, slot, c] = tau[c]
    else:
        for c in range(n):
            out[c] = tau[c]
    if zt.shape[1] > 0:
        for c in range(n):
            out[c] = out[c] + zt[i, j, c]
    for c in range(n):
        if out[c] < -limit:
            out[c] = -limit
        elif out[c] > limit:
            out[c] = limit


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _step(
    base: np.ndarray,
    geom: np.ndarray,
    armature: np.ndarray,
    damping: np.ndarray,
    implicit: bool,
    h: float,
    qs: np.ndarray,
    vs: np.ndarray,
    s: int,
    applied: np.ndarray,
    bias: np.ndarray,
    dofs: np.ndarray,
    cins: np.ndarray,
    heights: np.ndarray,
    b: int,
    mass: np.ndarray,
    damped: np.ndarray,
    low: np.ndarray,
    force: np.ndarray,
    qacc: np.ndarray,
    work: np.ndarray,
    vecs: np.ndarray,
) -> bool:  # pragma: no cover (compiled)
    """One `mj_step` (Euler) of timestep h from (q, v) = (qs[s], vs[s]) (n,), in place, with `qfrc_applied` =
    applied, for the arm's `ArmArrays` fields base, geom, armature, damping and implicit; returns
    whether MuJoCo would warn (then the state is left as it was or half-stepped: the experiment has fallen).

    bias (n,) must hold the bias at (q, v), and dofs[b], cins[b] the kinematics of q (`_kinematics`); on return
    they hold the kinematics of the new q (heights[b] too), not its bias. mass, damped, low (n, n), force and
    qacc (n,): work space (separate arrays: a view of one costs reference counting); work: (5, 3, 3) and vecs
    (5, 10) for the dynamics.
    """
    n = qs.shape[1]
    if _bad_row(qs, s) or _bad_row(vs, s):  # mj_checkPos, mj_checkVel
        return True
    _mass(armature, dofs, cins, b, mass, vecs)
    for c in range(n):  # qfrc_smooth = (qfrc_passive - qfrc_bias) + qfrc_applied
        force[c] = (-(damping[c] * vs[s, c]) - bias[c]) + applied[c]
    _solve(mass, force, low, qacc)
    if _bad(qacc):  # mj_checkAcc, on the explicit acceleration
        return True
    if implicit:  # mj_EulerSkip: (M + h diag(damping)) qacc = qfrc_smooth
        for r in range(n):
            for c in range(n):
                damped[r, c] = mass[r, c]
            damped[r, r] += h * damping[r]
        _solve(damped, force, low, qacc)
    for c in range(n):
        vs[s, c] = vs[s, c] + h * qacc[c]
    for c in range(n):
        qs[s, c] = qs[s, c] + h * vs[s, c]
    _kinematics(base, geom, qs, s, dofs, cins, heights, b, work)
    return False


@njit(cache=True, nogil=True, error_model="numpy", inline="always")
def _tipped(
    heights: np.ndarray,
    b: int,
    masses: np.ndarray,
    threshold: float,
    bodies: np.ndarray,
    floor: np.ndarray,
    links: np.ndarray,
    link_floor: np.ndarray,
    pivot: int,
) -> bool:  # pragma: no cover (compiled)
    """`osc_env.arm.steps.tipped` for one state, from its heights heights[b] (2, n) (`_kinematics`): the whole arm's
    sum_b m_b z_b below `threshold`, a checked body's COM above the pivot's anchor below its floor, or a planar
    link's COM above its own joint's anchor below its floor (NaN: fallen)."""
    t = 0.0
    for c in range(masses.shape[0]):
        t += heights[b, 0, c] * masses[c]
    down = not t >= threshold
    zp = heights[b, 1, pivot]
    for c in range(bodies.shape[0]):
        if not heights[b, 0, bodies[c]] - zp >= floor[c]:
            down = True
    for c in range(links.shape[0]):
        lk = links[c]
        if not heights[b, 0, lk] - heights[b, 1, lk] >= link_floor[c]:
            down = True
    return down


@njit(cache=True, nogil=True, error_model="numpy")
def _run_sims(
    sims: np.ndarray,
    clock: np.ndarray,
    opts: np.ndarray,
    arm: ArmArrays,
    weights: np.ndarray,
    qpos: np.ndarray,
    qvel: np.ndarray,
    read_q: np.ndarray,
    read_v: np.ndarray,
    pending: np.ndarray,
    zs: np.ndarray,
    zt: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    q_star: np.ndarray,
    masses: np.ndarray,
    rule: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, int],
    exits: np.ndarray,
    pushes: np.ndarray,
    buf_v: np.ndarray,
    valid: np.ndarray,
    amplitude: np.ndarray,
    fall_step: np.ndarray,
    reason: np.ndarray,
    record: bool,
    traj_q: np.ndarray,
    traj_v: np.ndarray,
) -> None:  # pragma: no cover (compiled)
    """Advance the simulations `sims` through one chunk of steps: the MuJoCo engine's loop, `BLOCK` simulations
    at a time stepping together, each on its own.

    clock: [first step, rows, substeps, delay, sensor noise on]; opts: [substep h, torque limit, angle noise,
    rate noise, fall threshold, control timestep, `FallRule.threshold`]; rule: `FallRule`'s (bodies, floor,
    links, link_floor, pivot); exits (N,) each push's `drift_exit`, pushes (N, n). State (N, n) arrays are read
    and written in place; zs (N, rows, 2, n) and zt (N, rows, n) are the chunk's draws (zt already scaled), empty
    without the noise.
    """
    n = q_star.shape[0]
    first, rows, substeps, delay, sensor = clock[0], clock[1], clock[2], clock[3], clock[4] != 0
    h, limit, sq, sv, threshold, dt, drift_threshold = opts[0], opts[1], opts[2], opts[3], opts[4], opts[5], opts[6]
    base, geom, gravity, armature, damping, implicit = (
        arm.base, arm.geom, arm.gravity, arm.armature, arm.damping, arm.implicit != 0
    )  # fmt: skip
    # Every array below is indexed in place, per simulation: a view (qpos[i]) costs reference counting.
    read_dof, read_cin, read_z = np.empty((1, n, 6)), np.empty((1, n, 10)), np.empty((1, 2, n))
    work, vecs, wrench = np.empty((5, 3, 3)), np.empty((5, 10)), np.empty((n, 6))
    mass, damped, low, force, qacc = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty(n), np.empty(n)
    bias, tau, out, dummy, zero = np.empty(n), np.empty(n), np.empty(n), np.empty(n), np.zeros((1, n))
    one, energy, warned = np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.bool_), np.zeros(1, dtype=np.bool_)
    shifted = np.empty((1, n))
    bodies, floor, links, link_floor, pivot = rule
    # A block of simulations advances step by step together: the chunk buffers' rows (chunk, n, N) are then
    # written along N, and the block's kinematics stay in the L1 cache.
    dofs, cins, zs_ = np.empty((BLOCK, n, 6)), np.empty((BLOCK, n, 10)), np.empty((BLOCK, 2, n))
    live = np.zeros(BLOCK, dtype=np.bool_)
    for start in range(0, sims.shape[0], BLOCK):
        stop = min(sims.shape[0], start + BLOCK)
        for b in range(stop - start):
            _kinematics(base, geom, qpos, sims[start + b], dofs, cins, zs_, b, work)
            live[b] = True
        for j in range(rows):
            k = first + j
            standing = 0
            for b in range(stop - start):
                if not live[b]:
                    continue
                i = sims[start + b]
                # the compensation from the readings (without sensor noise they are the state, whose bias it shares)
                if sensor:
                    _kinematics(base, geom, read_q, i, read_dof, read_cin, read_z, 0, work)
                    _rne(gravity, read_dof, read_cin, 0, read_v, i, weights, i, dummy, tau, wrench, vecs)
                else:
                    _rne(gravity, dofs, cins, b, qvel, i, weights, i, bias, tau, wrench, vecs)
                _torque(tau, pending, i, (k - 1) % max(delay, 1), zt, j, limit, out)
                # `substeps` MuJoCo steps with the torque held
                warned[0] = False
                for s in range(substeps):
                    if sensor or s > 0:
                        _rne(gravity, dofs, cins, b, qvel, i, zero, 0, bias, dummy, wrench, vecs)
                    if _step(
                        base, geom, armature, damping, implicit, h, qpos, qvel, i, out, bias, dofs, cins, zs_, b,
                        mass, damped, low, force, qacc, work, vecs,
                    ):  # fmt: skip
                        warned[0] = True
                        break
                # the fall rule's energy part (`tipped`), and the push's own drift taken off (`drift_clears`)
                energy[0] = _tipped(zs_, b, masses, threshold, bodies, floor, links, link_floor, pivot)
                if energy[0] and k >= exits[i]:
                    for c in range(n):
                        shifted[0, c] = qpos[i, c] - pushes[i, c] * (k * dt)
                    _kinematics(base, geom, shifted, 0, read_dof, read_cin, read_z, 0, work)
                    energy[0] = _tipped(read_z, 0, masses, drift_threshold, bodies, floor, links, link_floor, pivot)
                for c in range(n):
                    read_q[i, c] = qpos[i, c] + sq * zs[i, j, 0, c] if sensor else qpos[i, c]
                    read_v[i, c] = qvel[i, c] + sv * zs[i, j, 1, c] if sensor else qvel[i, c]
                one[0] = i
                live[b] = _bookkeep(
                    k, j, read_q, read_v, qpos, qvel, lo, hi, q_star, energy, warned, one,
                    buf_v, valid, amplitude, fall_step, reason, record, traj_q, traj_v,
                ) > 0  # fmt: skip
                standing += live[b]
            if standing == 0:
                break


def _draw(
    streams: NoiseStreams | None, rows: int, live: np.ndarray, empty: tuple[int, ...], scale: float = 1.0
) -> np.ndarray:
    """(N, rows, *shape) draws of the live simulations' streams times `scale`, simulations first; zeros of
    shape `empty` without the noise."""
    if streams is None:
        return np.zeros(empty)
    z = streams.draw(rows, live)
    return np.ascontiguousarray(np.moveaxis(scale * z if scale != 1.0 else z, -1, 0))


def _threads(nthread: int | None, count: int) -> int:
    """Threads for `count` simulations: the plants' rule (`batch_threads`), 0 meaning all CPUs."""
    cpus = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
    t = batch_threads(nthread, count)
    return max(1, min(cpus if t == 0 else t, cpus, count))


def run_compiled(
    exp: ArmExperiment,
    f_all: np.ndarray,
    p_all: np.ndarray,
    seeds: list[int | None],
    record: bool,
    nthread: int | None,
) -> list[ExperimentResult]:
    """N experiments of `exp` on the compiled engine, on inputs `PlantExperiment.check_batch` has checked.

    `ArmExperiment.run_batch` calls it when `exp.config.engine == "compiled"`.

    Args:
        exp: the arm experiment (its model, pose, config and fall rule).
        f_all: (N, n) factors, one per moving body.
        p_all: (N, n) pushes (initial joint velocities, rad/s).
        seeds: N noise seeds (ints when noise is on).
        record: keep the readings in each result.
        nthread: threads; None for the plants' rule (`batch_threads`), 0 for all CPUs.

    Returns:
        N results, what the MuJoCo engine returns up to the round-off of the dynamics.

    Raises:
        ValueError: an option or model element the engine does not reproduce (`check_compiled_arm`).
    """
    cfg, n, m = exp.config, exp.n, exp.model
    check_compiled(cfg)
    check_compiled_arm(m, pose=exp.arm.pose.qpos, limits_active=exp.arm.limits_active)
    count, steps = len(f_all), cfg.steps
    substeps = cfg.substeps
    arm = arm_arrays(m, exp.arm.body_ids)
    q_star = np.ascontiguousarray(exp.arm.pose.qpos, dtype=float)
    weights = np.ascontiguousarray(f_all - 1.0)
    qpos = np.tile(q_star, (count, 1))
    qvel = np.zeros((count, n))
    pending = np.zeros((count, cfg.delay, n))
    if cfg.delay:  # before the first reading arrives: the compensation of the arm held at q*, at rest
        _, rest, _ = bias_and_mass(arm, qpos, qvel, weights)
        pending[:] = rest[:, None, :]
    qvel[:] = p_all
    everyone = np.arange(count)
    sensor = sensor_streams(cfg, seeds, n)
    torque = torque_streams(cfg, seeds, n)
    sq, sv = cfg.angle_noise, cfg.rate_noise
    read_q, read_v = qpos.copy(), qvel.copy()
    if sensor is not None:  # reading 0, at t = 0
        z0 = sensor.draw(1, everyone)
        read_q = qpos + sq * z0[0, 0].T
        read_v = qvel + sv * z0[0, 1].T
    # Longer chunks than the MuJoCo engine's for small batches: the draws and the meter give the same numbers
    # whatever the chunking (`NoiseStreams`, `RateMeter`), and each chunk costs numpy calls.
    chunk = min(steps, max(CHUNK, SPAN // count))
    buf_v, amplitude, valid, fall_step, reason = step_buffers(count, n, chunk)
    lo, hi = stops(m, exp.arm.limits_active)
    lo, hi = np.ascontiguousarray(lo, dtype=float), np.ascontiguousarray(hi, dtype=float)
    meter, traj_q, traj_v = start_measurement(exp, f_all, p_all, read_q, read_v, record)
    read_q, read_v = np.ascontiguousarray(read_q), np.ascontiguousarray(read_v)
    limit = math.inf if cfg.torque_limit is None else float(cfg.torque_limit)
    fall = exp.fall_rule
    opts = np.array([cfg.timestep / substeps, limit, sq, sv, exp.height0 - exp.fall_drop, cfg.timestep, fall.threshold])
    rule = (fall.bodies, fall.floor, fall.links, fall.link_floor, int(fall.pivot))
    exits = exp.drift_exits(p_all)  # where each push's own drift at f = 1 leaves the rule, as the MuJoCo engine
    pushes = np.ascontiguousarray(p_all, dtype=float)
    masses = np.ascontiguousarray(exp.masses, dtype=float)
    threads = _threads(nthread, count)
    kernel: Callable[..., None] = _run_sims  # compiled: numba's dispatcher
    with ThreadPoolExecutor(threads) if threads > 1 else nullcontext() as pool:
        first = 1
        while first <= steps:
            alive = np.flatnonzero(fall_step == 0)
            if len(alive) == 0:
                break
            rows = min(chunk, steps - first + 1)
            zs = _draw(sensor, rows, alive, (count, 0, 2, n))
            zt = _draw(torque, rows, alive, (count, 0, n), cfg.torque_noise)
            clock = np.array([first, rows, substeps, cfg.delay, sensor is not None], dtype=np.int64)
            args = (clock, opts, arm, weights, qpos, qvel, read_q, read_v, pending, zs, zt, lo, hi, q_star, masses)
            plant = (rule, exits, pushes)
            tail = (buf_v, valid, amplitude, fall_step, reason, record, traj_q, traj_v)
            if pool is None:
                kernel(alive, *args, *plant, *tail)
            else:  # one contiguous share of the live simulations per thread; the kernel releases the GIL
                parts = [p for p in np.array_split(alive, threads) if len(p)]
                for task in [pool.submit(kernel, p, *args, *plant, *tail) for p in parts]:
                    task.result()
            # The meter takes the chunk up to its end, or up to the step where the last one fell (as the MuJoCo
            # engine's).
            standing = fall_step[alive] == 0
            width = rows if standing.any() else int(fall_step[alive].max()) - first + 1
            meter.update(buf_v[:width], first, valid[:width])
            valid[:] = False
            first += rows

    periods, freq, below = meter.results()
    # Round-off wobble is not an oscillation, nor is the drift of a neutral joint (as the MuJoCo engine).
    unseen = (amplitude <= STILL) | ~exp.arm.loaded
    measured = (np.where(unseen, 0.0, periods), np.where(unseen, 0.0, freq), below | unseen, amplitude)
    traj = (traj_q, traj_v) if record else (None, None)
    return make_results(measured, f_all, p_all, fall_step, steps, *traj, reasons=[FALL_REASONS[c] for c in reason])

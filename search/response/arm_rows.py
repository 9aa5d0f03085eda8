"""A serial arm's closed-loop rows, linear and homogeneous in the unknowns (docs/method.md section 12).

For a serial arm the rigid-body dynamics are linear in each moving body's ten
standard inertial parameters pi_b (mass, first moment, rotational inertia
about the joint frame, Pinocchio's `Inertia.toDynamicParameters` order):
tau = Y(q, qd, qdd) pi, with Y Pinocchio's joint-torque regressor, which
depends on the kinematics alone. MuJoCo's semi-implicit Euler step without
damping makes qdd_k = (qd_{k+1} - qd_k) / h exact, and the compensation at
step k is the estimate model's bias, f_b times an unknown nominal psi_b per
body, so every recorded step gives n rows

    Y(q_k, qd_k, qdd_k) pi + a * qdd_k - sum_b f_b Y_b(q_k, qd_k, 0) psi_b = 0

in the unknown vector x = [pi (10 n), a (n), d (n), psi (10 n)] (`unknown_slices`; with friction
[pi, a, d, c (n), psi]), d and c the joints' viscous damping and Coulomb friction, d_i qd_i + c_i sign(qd_i) on
the left (a real joint is damped, so d is always an unknown; c only once the readings show friction holding):
the plant's inertial parameters, its joint armature (unknown: a rotor's
inertia is a plant property like any other) and the nominal. The optimum
factor of body b is the scale theta_b with pi_b = theta_b psi_b (the
compensation with f_b = theta_b is the plant's own bias).

What the searcher knows (`ArmKinematics`): each moving body's frame relative
to its parent (MuJoCo's compiled `body_pos`, `body_quat`, the welded base's
placement), each joint's anchor and axis, gravity, the timestep and the pose
q* where every experiment starts. Never a mass, a centre of mass, an inertia
or an armature: `kinematics_of` reads only those arrays, and the Pinocchio
model it builds carries zero inertias (the regressor does not read them).
`true_parameters` is the answer key for tests and benchmarks; no searcher
calls it.

Pinocchio is the optional extra `arm-fit`; without it `require_pinocchio`
raises one line that names the extra.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

#: The refusal when the optional dependency is missing.
MISSING_PIN = "response-fit on arms needs the extra arm-fit: pip install 'oscid[arm-fit]'"


def require_pinocchio() -> Any:
    """The `pinocchio` module, or an ImportError naming the `arm-fit` extra."""
    try:
        import pinocchio
    except ImportError as exc:
        raise ImportError(MISSING_PIN) from exc
    return pinocchio


#: Unknowns per joint: the body's ten inertial parameters, the joint's armature and viscous damping and the
#: nominal's ten; with friction also the joint's Coulomb friction.
UNKNOWNS_PER_JOINT = 22
FRICTION_PER_JOINT = 1
#: The row forms of `RowBuilder` (`form`).
FORMS = ("euler", "integral")
#: Gauss-Legendre nodes of the "integral" rows' quadrature over one reading interval.
INTEGRAL_NODES = 3
#: With friction, a joint's row at a step whose rate after the step is below this share of the largest rate in the
#: record (any joint) is left out (zeroed): there static friction may hold the joint, whose force lies anywhere in
#: [-F, F], not F sign(rate).
SLIDE_SHARE = 0.05


def n_unknowns(n: int, friction: bool = False) -> int:
    """The length of x for an arm of n joints (`unknown_slices`)."""
    return (UNKNOWNS_PER_JOINT + (FRICTION_PER_JOINT if friction else 0)) * n


def unknown_slices(n: int, friction: bool = False) -> dict[str, slice]:
    """Where the unknowns sit in x: the plant's parameters (`pi`), its joints' armature (`armature`) and viscous
    damping (`viscous`, N m s / rad), with `friction` their Coulomb friction (`coulomb`, N m); all the joints'
    unknowns (`joints`), and the nominal (`psi`)."""
    k = FRICTION_PER_JOINT * n if friction else 0
    out = {
        "pi": slice(0, 10 * n),
        "armature": slice(10 * n, 11 * n),
        "viscous": slice(11 * n, 12 * n),
        "joints": slice(10 * n, 12 * n + k),
        "psi": slice(12 * n + k, 22 * n + k),
    }
    if friction:
        out["coulomb"] = slice(12 * n, 13 * n)
    return out


def slices_of(rows: np.ndarray, n: int) -> dict[str, slice]:
    """`unknown_slices` of rows whose last axis holds x's coordinates (with friction or without, by its length)."""
    return unknown_slices(n, friction=rows.shape[-1] == n_unknowns(n, friction=True))


def _rot(quat: np.ndarray) -> np.ndarray:
    w, x, y, z = (float(v) for v in np.asarray(quat, dtype=float) / np.linalg.norm(quat))
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class ArmKinematics:
    """What the arm's searcher knows: frames, joint anchors and axes, gravity, timestep, the pose.

    Attributes:
        base_rot, base_pos: (3, 3), (3,) the world placement of the first
            moving body's parent (the welded base).
        body_rot, body_pos: (n, 3, 3), (n, 3) each moving body's frame in its
            parent's (MuJoCo's body_quat, body_pos).
        joint_pos, joint_axis: (n, 3) each hinge's anchor and axis in its body frame.
        gravity: (3,) m/s^2.
        timestep: seconds per step.
        pose: (n,) q*, where every experiment starts (readings are q - q*).
    """

    base_rot: np.ndarray
    base_pos: np.ndarray
    body_rot: np.ndarray
    body_pos: np.ndarray
    joint_pos: np.ndarray
    joint_axis: np.ndarray
    gravity: np.ndarray
    timestep: float
    pose: np.ndarray

    @property
    def n(self) -> int:
        return len(self.joint_axis)

    def pinocchio_model(self) -> Any:
        """A Pinocchio model of the same chain with zero inertias (joint k's frame: body k's, moved to its anchor).

        Body k's pose is B_k(q) = B_{k-1}(q) P_k T(p_k) R(axis_k, q_k) T(-p_k)
        (P_k its placement in the parent, p_k the anchor); the joint frame
        J_k = B_k T(p_k) turns about its own origin, and J_k = J_{k-1}
        T(-p_{k-1}) P_k T(p_k) R(axis_k, q_k).
        """
        pin = require_pinocchio()
        model = pin.Model()
        model.gravity = pin.Motion(np.concatenate([self.gravity, np.zeros(3)]))
        parent = 0
        for k in range(self.n):
            if k == 0:
                before = pin.SE3(self.base_rot.copy(), self.base_pos.copy())
            else:
                before = pin.SE3(np.eye(3), -self.joint_pos[k - 1])
            place = (
                before
                * pin.SE3(self.body_rot[k].copy(), self.body_pos[k].copy())
                * pin.SE3(np.eye(3), self.joint_pos[k].copy())
            )
            axis = self.joint_axis[k] / np.linalg.norm(self.joint_axis[k])
            parent = model.addJoint(parent, pin.JointModelRevoluteUnaligned(axis), place, f"joint{k}")
            model.appendBodyToJoint(parent, pin.Inertia.Zero(), pin.SE3.Identity())
        return model


def kinematics_of(model: Any, body_ids: np.ndarray, pose: np.ndarray) -> ArmKinematics:
    """The `ArmKinematics` of a compiled serial hinge chain (`osc_env.arm.model.check_serial_hinge_chain`).

    Reads the model's frames, anchors, axes, gravity and timestep only.

    Args:
        model: the `mujoco.MjModel`.
        body_ids: (n,) the moving bodies in chain order (body k carries dof k).
        pose: (n,) q*.
    """
    import mujoco

    ids = np.asarray(body_ids, dtype=int)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    parent = int(model.body_parentid[ids[0]])  # welded to the world: its placement is fixed
    return ArmKinematics(
        base_rot=np.array(data.xmat[parent]).reshape(3, 3),
        base_pos=np.array(data.xpos[parent]),
        body_rot=np.array([_rot(model.body_quat[b]) for b in ids]),
        body_pos=np.array(model.body_pos[ids]),
        joint_pos=np.array(model.jnt_pos[: len(ids)]),
        joint_axis=np.array(model.jnt_axis[: len(ids)]),
        gravity=np.array(model.opt.gravity),
        timestep=float(model.opt.timestep),
        pose=np.array(pose, dtype=float),
    )


def true_parameters(model: Any, body_ids: np.ndarray) -> np.ndarray:
    """The answer key: each moving body's ten parameters in its joint frame, (10 n,). Tests and benchmarks only."""
    pin = require_pinocchio()
    out = []
    for k, b in enumerate(np.asarray(body_ids, dtype=int)):
        r = _rot(model.body_iquat[b])
        inertia = r @ np.diag(model.body_inertia[b]) @ r.T
        lever = np.array(model.body_ipos[b]) - np.array(model.jnt_pos[k])
        out.append(pin.Inertia(float(model.body_mass[b]), lever, inertia).toDynamicParameters())
    return np.concatenate(out)


class RowBuilder:
    """The rows of recorded experiments on one arm (a Pinocchio model built once).

    Args:
        kin: the `ArmKinematics`.
        min_span: the shortest low-pass kernel of `record_rows(..., filtered=True)`,
            in seconds (0: the band-limit rule alone). Under sensor noise a
            fast record (a fall, the wrists spun up) gets a kernel of a few
            steps from the band-limit rule, whose rows keep most of the
            differenced rate noise (at `--noise 1e-4` on the UR5e, 0.03-0.1 N m
            against 2e-3 N m for the other records) and outweigh every other
            record in the pooled fit; the floor keeps every record's noise
            alike. A record too short for it gets the longest kernel that
            leaves half its rows.
        friction: each joint's viscous and Coulomb friction as unknowns (`rows`).
        form: "euler": each step's row takes the plant's step as semi-implicit
            Euler at the reading period (exact for such a plant); "integral":
            each row is the dynamics averaged over one reading interval, the
            held compensation against the mean of Y(q, v, a) along the cubic
            Hermite through the interval's end readings (`INTEGRAL_NODES`-point
            Gauss), for a plant integrated more finely than it is read (docs/method.md section 13).
        slide: with `friction`, a joint's rows at a rate at most this (rad/s) are
            left out as well as those below `SLIDE_SHARE` of the record's largest rate (`rows`; None: the share alone).
    """

    def __init__(
        self,
        kin: ArmKinematics,
        *,
        min_span: float = 0.0,
        friction: bool = False,
        slide: float | None = None,
        form: str = "euler",
    ) -> None:
        if form not in FORMS:
            raise ValueError(f"form must be one of {FORMS}, got {form!r}")
        self.form = form
        self.kin = kin
        self.min_span = float(min_span)
        self.friction = bool(friction)
        self.slide = None if slide is None else float(slide)
        self.n = kin.n
        self._pin = require_pinocchio()
        self._model = kin.pinocchio_model()
        self._data = self._model.createData()

    def regressor(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Pinocchio's joint-torque regressor Y(q, v, a), (n, 10 n): tau = Y pi."""
        return np.array(self._pin.computeJointTorqueRegressor(self._model, self._data, q, v, a))

    def rows(
        self, factors: np.ndarray, q: np.ndarray, v: np.ndarray, a: np.ndarray, q_read: np.ndarray, v_read: np.ndarray
    ) -> np.ndarray:
        """The rows of T steps, (T, n, 22 n), or 23 n with `friction`: row (k, i) times x is joint i's actuator noise
        at step k.

        The joints' damping and friction act on the rate after the step,
        v + h a (MuJoCo's Euler step integrates damping implicitly: exact
        there): the viscous column is that rate; with `friction` the Coulomb column its sign
        (exact while the joint slides; a joint held by static friction has a
        force anywhere in [-F, F], which the row misses by at most 2 F, so the
        rows of a joint below `SLIDE_SHARE` of the record's largest rate are zeroed:
        docs/method.md section 13). With `slide` (rad/s) the rows of a joint at
        most that fast are zeroed too: a record whose largest rate is small
        (a small push) has its stick-slip band (MuJoCo's soft friction, a
        real joint's Stribeck band) above its own share.

        Args:
            factors: (n,) the experiment's factors.
            q, v, a: (T, n) the plant's absolute joint angles, rates and
                accelerations as the estimator sees them.
            q_read, v_read: (T, n) the readings the compensation was computed from.
        """
        n = self.n
        s = unknown_slices(n, self.friction)
        zero = np.zeros(n)
        weights = np.repeat(np.asarray(factors, dtype=float), 10)
        out = np.zeros((len(q), n, n_unknowns(n, self.friction)))
        for k in range(len(q)):
            out[k, :, s["pi"]] = self.regressor(q[k], v[k], a[k])
            out[k, :, s["psi"]] = -self.regressor(q_read[k], v_read[k], zero) * weights
        idx = np.arange(n)
        out[:, idx, s["armature"].start + idx] = a
        after = np.asarray(v) + self.kin.timestep * np.asarray(a)
        out[:, idx, s["viscous"].start + idx] = after
        if self.friction:
            out[:, idx, s["coulomb"].start + idx] = np.sign(after)
            floor = self._slide_floor(after)
            out[np.abs(after) <= floor] = 0.0  # (k, i) rows a held joint may break: left out
        return out

    def _slide_floor(self, rates: np.ndarray) -> float:
        """The rate (rad/s) at or below which a joint's friction rows are left out: `SLIDE_SHARE` of the record's
        largest rate, at least `slide`."""
        own = SLIDE_SHARE * float(np.max(np.abs(rates), initial=0.0))
        return own if self.slide is None else max(self.slide, own)

    def integral_rows(self, factors: np.ndarray, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The "integral" rows of T reading intervals, (T, n, p): the dynamics averaged over each interval (`form`).

        The armature and viscous columns are the exact means (v_{k+1} - v_k) / h and (q_{k+1} - q_k) / h, the
        Coulomb column the latter's sign; with `friction` a joint's row is zeroed when either end's rate is at most
        the slide floor (`rows`) or the two differ in sign.

        Args:
            factors: (n,) the experiment's factors.
            q, v: (T + 1, n) absolute angle readings and rate readings.
        """
        n, h = self.n, self.kin.timestep
        s = unknown_slices(n, self.friction)
        nodes, wts = np.polynomial.legendre.leggauss(INTEGRAL_NODES)
        nodes, wts = (nodes + 1.0) / 2.0, wts / 2.0
        q0, q1, v0, v1 = q[:-1], q[1:], v[:-1] * h, v[1:] * h
        out = np.zeros((len(q) - 1, n, n_unknowns(n, self.friction)))
        zero = np.zeros(n)
        weights = np.repeat(np.asarray(factors, dtype=float), 10)
        for x, w in zip(nodes, wts, strict=True):
            # the cubic Hermite basis and its first two derivatives at x (per unit interval)
            hq = (2 * x**3 - 3 * x**2 + 1, x**3 - 2 * x**2 + x, -2 * x**3 + 3 * x**2, x**3 - x**2)
            hv = (6 * x**2 - 6 * x, 3 * x**2 - 4 * x + 1, -6 * x**2 + 6 * x, 3 * x**2 - 2 * x)
            ha = (12 * x - 6, 6 * x - 4, -12 * x + 6, 6 * x - 2)
            qq = hq[0] * q0 + hq[1] * v0 + hq[2] * q1 + hq[3] * v1
            vv = (hv[0] * q0 + hv[1] * v0 + hv[2] * q1 + hv[3] * v1) / h
            aa = (ha[0] * q0 + ha[1] * v0 + ha[2] * q1 + ha[3] * v1) / h**2
            for k in range(len(q0)):
                out[k, :, s["pi"]] += w * self.regressor(qq[k], vv[k], aa[k])
        for k in range(len(q0)):
            out[k, :, s["psi"]] = -self.regressor(q[k], v[k], zero) * weights
        idx = np.arange(n)
        out[:, idx, s["armature"].start + idx] = (v[1:] - v[:-1]) / h
        mean = (q[1:] - q[:-1]) / h
        out[:, idx, s["viscous"].start + idx] = mean
        if self.friction:
            out[:, idx, s["coulomb"].start + idx] = np.sign(mean)
            floor = self._slide_floor(v)
            held = (np.minimum(np.abs(v[:-1]), np.abs(v[1:])) <= floor) | (np.sign(v[:-1]) != np.sign(v[1:]))
            out[held] = 0.0
        return out

    def record_rows(
        self, factors: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, *, filtered: bool = False
    ) -> np.ndarray:
        """The rows of one recording, (T, n, p) (`rows`), T = len(qpos) - 1 (exact without noise, and with friction
        where the joint slides).

        With `filtered`, the rows are low-pass filtered in time (a Hann FIR
        kernel whose first spectral zero sits at 3x the readings' band limit,
        `search.response.estimator.kernel_length`; 'valid' part only, so every
        filtered row is a combination of exact rows): it removes most of the
        differenced rate noise, whose spectrum rises with frequency, from the
        accelerations.

        Args:
            factors: (n,) the experiment's factors.
            qpos: (T + 1, n) readings q - q* from t = 0 (the record's convention).
            qvel: (T + 1, n) rate readings.
            filtered: low-pass the rows.
        """
        from scipy.signal import oaconvolve

        q = np.asarray(qpos, dtype=float) + self.kin.pose
        v = np.asarray(qvel, dtype=float)
        if self.form == "integral":
            rows = self.integral_rows(factors, q, v)
        else:
            a = (v[1:] - v[:-1]) / self.kin.timestep
            rows = self.rows(factors, q[:-1], v[:-1], a, q[:-1], v[:-1])
        kern = self._kernel(qpos) if filtered else np.ones(1)
        if len(kern) == 1:
            return rows
        return np.asarray(oaconvolve(rows, kern[:, None, None], mode="valid", axes=0))

    def lag(self, qpos: np.ndarray) -> int:
        """The lag of the instruments of `record_rows(..., filtered=True)`: the filter's span plus one step.

        Filtered row k combines raw rows k .. k + L - 1, which read steps
        k .. k + L and the torque noise of steps k .. k + L - 1; row k - L - 1
        reads steps up to k - 1, and the plant's state there was moved by
        readings and torque noise before step k only. So the noise in row k
        is independent of row k - lag (its instrument).
        """
        return len(self._kernel(qpos)) + 1

    def _kernel(self, qpos: np.ndarray) -> np.ndarray:
        """The low-pass kernel `record_rows` applies to a recording of `qpos` (ones(1): none)."""
        from search.response.estimator import hann_kernel, kernel_length

        q = np.asarray(qpos, dtype=float)
        # kernel_length reads absolute angles of a planar chain (cumulative sums): give it differences
        # whose cumulative sums are these joint angles.
        length = kernel_length(np.diff(q, axis=1, prepend=0.0), self.kin.timestep)
        floor = int(round(self.min_span / self.kin.timestep))
        if floor > length:
            length = max(length, min(floor, (len(q) - 1) // 2))
        kern = hann_kernel(length)
        return np.ones(1) if len(kern) > len(q) - 1 else kern

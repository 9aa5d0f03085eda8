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

from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

#: Relative size of ||G_b|| (to the largest body's) below which body b counts as unseen.
IDENTIFIABLE_RTOL = 1e-6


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
        pose: the upright equilibrium (n,) if known, or None to search from
            `start`, or without a `start` to take the model's first keyframe if
            it has one, else to search from zeros.
        start: (n,) a start pose for the Newton search (default zeros); a
            `start` given wins over a keyframe (a randomised arm searches from
            the nominal pose).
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
        elif model.nkey > 0 and start is None:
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

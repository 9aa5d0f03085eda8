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

import math
from collections.abc import Sequence

import mujoco
import numpy as np

from osc_env.arm.load import MAX_JOINTS, describe
from osc_env.arm.pose import Pose, check_angles, find_upright, unloaded_message, upright
from osc_env.core.checks import as_finite_array, check_int, show
from osc_env.plant.config import ExperimentConfig
from osc_env.plant.measure import check_horizon_resolves

__all__ = ["BLIND_CHUNK", "ArmModel", "Pose", "check_serial_hinge_chain", "resolution"]

#: Angle samples `ArmModel.gravity_blind` stacks before folding them into its running QR (bounded memory).
BLIND_CHUNK = 256


def resolution(horizon: float) -> float:
    """The identifiability floor (rad/s) of an experiment of `horizon` seconds: a quarter period over it.

    pi / (2 T), 0.019 rad/s at the defaults (5000 steps of 1/60 s): a body
    whose gravity stiffness alone gives less is unseen, however its
    round-off compares. It is a floor, not the meter's reach: the arm's
    meter reads a frequency between the first and the last zero crossing of
    a rate (`osc_env.plant.measure.RateMeter`), which needs three quarters
    of a period within the horizon (3 pi / (2 T)).
    """
    return math.pi / (2.0 * horizon)


class ArmModel:
    """A compiled arm checked as a serial chain of hinges, with its factors, pose and gravity stiffness.

    Args:
        model: the `MjModel` (its inertial values are the truth), e.g. from
            `osc_env.arm.load.load_mjcf`.
        pose: the upright equilibrium (n,) if known (checked to 1e-8 of the
            arm's gravity scale, and upright: an unstable direction and the
            mass centre above the first joint, `osc_env.arm.pose.upright`; a
            hanging pose is a ValueError), or None to find it (`osc_env.arm.pose`: from
            `start`, the model's first keyframe, zeros, and the arm
            stretched up; a documented rule chooses among the upright
            equilibria they reach, `Pose.rule`, `Pose.alternatives`).
        start: (n,) the first start of the pose search; the equilibrium it
            reaches is taken when it is upright.
        joint_limits: "refuse" (default): a pose outside a limited joint's
            range raises ValueError; "disable": joint limits are switched off
            in the model (the `limit` disable flag), so the arm can stand
            wherever gravity balances it.
        horizon: the experiment's length (s), for `identifiable` and `loaded`
            (default: `ExperimentConfig()`'s).
        nominal: the model whose masses `reach` and `identifiable` read (the
            nominal a searcher is given, e.g. the model as it was loaded; the
            same serial chain as `model`); None: `model` itself. The plant's
            own masses stay for the physics (`G`, the linear theory).

    Attributes:
        n: joints (= factors).
        body_ids: (n,) moving body ids in chain order; factor k is body k.
        factor_names: the moving bodies' names.
        joint_names: the joints' names.
        pose: the `Pose`.
        G: (n, n, n) gravity-torque Jacobians G_b at the pose.
        reach: (n,) the frequency (rad/s) body b's gravity stiffness alone
            gives at factor 2 (its weight doubled): sqrt of the largest
            |eigenvalue| of M^-1 G_b, both of the `nominal` model at the pose.
        identifiable: (n,) bool, reach >= `resolution(horizon)`: a body whose
            gravity stiffness moves the frequency by less than a quarter
            period over the horizon cannot be seen, whatever its round-off.
        loaded: (n,) bool, joints on which gravity acts as a spring at the
            pose: |H_jj| / M_jj above 1e-6 of the largest, H = sum_b G_b; the
            others are neutral: they drift, they do not oscillate.
        pivot: the first loaded joint (the fall rule's lever is measured
            from its height; the default push is `osc_env.arm.push`'s).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        pose: Sequence[float] | np.ndarray | None = None,
        start: Sequence[float] | np.ndarray | None = None,
        joint_limits: str = "refuse",
        horizon: float | None = None,
        nominal: mujoco.MjModel | None = None,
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
        if horizon is None:
            cfg = ExperimentConfig()
            horizon = cfg.steps * cfg.timestep
        if not (math.isfinite(horizon) and horizon > 0):
            raise ValueError(f"horizon must be a positive number of seconds, got {horizon!r}")
        self.data = mujoco.MjData(model)
        scale = self.gravity_scale()
        if pose is not None:
            q = check_angles(pose, n, "pose")
            self.pose = Pose(q, self._residual(q), "given")
            if not self.pose.residual <= 1e-8 * scale:
                raise ValueError(
                    f"the pose {q.tolist()} is not an equilibrium: gravity torque {self.pose.residual:.3g} N m "
                    f"(more than 1e-8 of the arm's {scale:.3g} N m scale)"
                )
            if not upright(self, q, scale):
                unloaded = unloaded_message(self, scale)  # "hanging" would send the user the wrong way
                if unloaded:
                    raise ValueError(unloaded)
                raise ValueError(
                    f"the pose {q.tolist()} is a stable (hanging) equilibrium, not an upright one: gravity has no "
                    "unstable direction there or the mass centre is below the first joint, so factors below 1 "
                    "would not fall; pass an upright pose, or none to have it found"
                )
        else:
            starts: list[tuple[str, np.ndarray | None]] = []
            if start is not None:
                starts.append(("start", check_angles(start, n, "start")))
            if model.nkey > 0:
                starts.append(("keyframe", check_angles(model.key_qpos[0], n, "the model's keyframe")))
            starts += [("zeros", np.zeros(n)), ("stretched up", None)]
            self.pose = find_upright(self, starts, first=start is not None)
        if self.limits_active:
            lo, hi = model.jnt_range[:, 0], model.jnt_range[:, 1]
            outside = model.jnt_limited.astype(bool) & ((self.pose.qpos < lo) | (self.pose.qpos > hi))
            if outside.any():
                j = int(np.flatnonzero(outside)[0])
                raise ValueError(
                    f"the upright pose puts joint {self.joint_names[j]!r} at {self.pose.qpos[j]:.6g} rad, outside its "
                    f"range [{lo[j]:.6g}, {hi[j]:.6g}]; pass joint_limits='disable' to run without joint limits, or, "
                    f"if it is a gripper's or another side branch's joint, hold it with lock={[self.joint_names[j]]}"
                )
        self.G = self.gravity_jacobians(self.pose.qpos)
        floor = resolution(horizon)
        M = self.mass_matrix()
        # The mask the strategies get reads the nominal's masses, never the plant's (a searcher is given the nominal).
        seen_g, seen_m = self.G, M
        if nominal is not None:
            if nominal.nv != n or nominal.nbody != model.nbody:
                raise ValueError(
                    f"the nominal model has {nominal.nv} joints and {nominal.nbody} bodies, the arm {n} and "
                    f"{model.nbody}: give the nominal of the same serial chain"
                )
            data = mujoco.MjData(nominal)
            seen_g = _gravity_jacobians(nominal, data, self.body_ids, self.pose.qpos)
            seen_m = _mass_matrix(nominal, data, self.pose.qpos)
        Li = np.linalg.inv(np.linalg.cholesky(seen_m))
        self.reach = np.array([np.sqrt(np.max(np.abs(np.linalg.eigvalsh(Li @ g @ Li.T)))) for g in seen_g])
        self.identifiable = self.reach >= floor
        if not self.identifiable.any():
            check_horizon_resolves(float(self.reach.max()), horizon, float(model.opt.timestep))
        # Loaded joints do not depend on the horizon (the pivot, where the push goes, must not): gravity's
        # stiffness on the joint against the largest one's, above round-off.
        stiff = np.abs(np.diagonal(self.G.sum(axis=0))) / np.diagonal(M)
        self.loaded = stiff > 1e-6 * stiff.max()
        if not self.loaded.any():
            raise ValueError("gravity loads no joint at this pose as a spring: nothing oscillates")
        self.pivot = int(np.flatnonzero(self.loaded)[0])

    def _residual(self, q: np.ndarray) -> float:
        return float(np.max(np.abs(self.gravity_torque(q))))

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """MuJoCo's gravity torques (qfrc_bias at zero velocity), (n,)."""
        d = self.data
        d.qpos[:] = q
        d.qvel[:] = 0.0
        mujoco.mj_forward(self.model, d)
        return np.array(d.qfrc_bias)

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
        d2 p / dq_i dq_j = a_i x (a_j x (p - o_j)); all at once in numpy.
        """
        return _gravity_jacobians(self.model, self.data, self.body_ids, q)

    def body_gravity_torques(self, q: np.ndarray) -> np.ndarray:
        """Each moving body's own gravity torque at q, tau_b = -J_b^T m_b g (J_b its COM Jacobian), (n bodies, n).

        Their sum is MuJoCo's gravity torque (`gravity_torque`); a factor f_b
        scales body b's row, so the arm's gravity torque with factors f is
        f @ body_gravity_torques(q). `q` other than n finite angles is a
        ValueError naming it.
        """
        m, d, n = self.model, self.data, self.n
        d.qpos[:] = check_angles(q, n, "q")
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        jac = np.zeros((3, m.nv))
        out = np.zeros((n, n))
        for k, b in enumerate(self.body_ids):
            mujoco.mj_jacBodyCom(m, d, jac, None, int(b))
            out[k] = -float(m.body_mass[b]) * (jac[:, :n].T @ m.opt.gravity)
        return out

    def gravity_blind(self, samples: int = 64, seed: int = 0) -> np.ndarray:
        """Factor directions along which no gravity torque changes at any angle: an orthonormal basis, (k, n).

        The gravity torque with factors f is f @ T(q) (`body_gravity_torques`),
        so a direction d with d @ T(q) = 0 at every q leaves it unchanged
        everywhere: no experiment that reads gravity alone (the oscillation's
        frequency at any pose, a static fit) can tell f from f + t d, only
        the inertia and Coriolis terms can. Single bodies with no gravity
        stiffness (a body turned only by a vertical axis) are such directions;
        so is a combination when three bodies move in one plane about parallel
        axes and one's COM lies on its own axis (its weight then acts as a
        point mass at its parent's tip): the UR5e's upper_arm, forearm and
        wrist_1 (docs/method.md section 12). Sampled at the pose and at
        `samples` angle vectors drawn uniformly within each joint's range
        (+-pi where unlimited) from a generator seeded by `seed`; the
        directions whose singular value of the stacked T is below 1e-9 of the
        largest. The stack is compressed as it is built (a QR of `BLIND_CHUNK`
        samples at a time onto the running (n, n) triangle), so memory stays
        O(n^2 BLIND_CHUNK) whatever `samples` (at most 100 000); `samples` or
        `seed` other than such an integer is a ValueError naming it.
        """
        qs = self.workspace(samples, seed)  # the same angles the compensation error is judged over
        # The singular values and right vectors of the tall stack T^T (n (samples + 1), n) are those of R in its
        # QR: each chunk's rows are folded into R (Householder, backward stable: nothing squared, unlike T T^T).
        r: np.ndarray = np.zeros((0, self.n))
        for start in range(0, len(qs), BLIND_CHUNK):
            rows = [self.body_gravity_torques(q).T for q in qs[start : start + BLIND_CHUNK]]  # each (n, n bodies)
            r = np.asarray(np.linalg.qr(np.vstack([r, *rows]), mode="r"))
        _, sv, vt = np.linalg.svd(r, full_matrices=False)
        sv = np.concatenate([sv, np.zeros(self.n - len(sv))])
        return np.asarray(vt[sv <= 1e-9 * sv[0]])

    def workspace(self, samples: int = 64, seed: int = 0) -> np.ndarray:
        """The workspace the compensation error is judged over, ((samples + 1), n): the pose, then `samples`
        angle vectors drawn uniformly within each joint's range (+-pi where unlimited) from a generator seeded by
        `seed`. A ValueError names a bad `samples` (an integer in [1, 100000]) or `seed`."""
        samples = check_int("samples", samples, low=1, high=100_000)
        rng = np.random.default_rng(check_int("seed", seed))
        limited = self.model.jnt_limited[: self.n].astype(bool)
        lo = np.where(limited, self.model.jnt_range[: self.n, 0], -math.pi)
        hi = np.where(limited, self.model.jnt_range[: self.n, 1], math.pi)
        return np.vstack([self.pose.qpos[None], rng.uniform(lo, hi, size=(samples, self.n))])

    def workspace_torques(self, samples: int = 64, seed: int = 0) -> np.ndarray:
        """Each body's gravity torque over the `workspace` (`body_gravity_torques` side by side), (n bodies,
        n * (samples + 1)): what `osc_env.core.scoring.max_compensation_error` reads."""
        return np.hstack([self.body_gravity_torques(q) for q in self.workspace(samples, seed)])

    def stands_up(self, q: np.ndarray) -> bool:
        """Whether the moving bodies' mass centre is above the first joint's anchor at q."""
        d = self.data
        d.qpos[:] = q
        mujoco.mj_kinematics(self.model, d)
        masses = self.model.body_mass[self.body_ids]
        return bool(masses @ d.xipos[self.body_ids, 2] > masses.sum() * d.xanchor[0, 2])

    def mass_matrix(self, q: np.ndarray | None = None) -> np.ndarray:
        """The joint-space inertia (armature included) at q (default the pose), `mj_fullM`, (n, n)."""
        return _mass_matrix(self.model, self.data, self.pose.qpos if q is None else q)

    def stiffness(self, factors: np.ndarray) -> np.ndarray:
        """K(f) = -sum_b (f_b - 1) G_b at the pose, (n, n).

        `factors` other than n finite numbers, or so large that K leaves the
        float range (`np.full(n, 1e308)`), is a ValueError naming them.
        """
        f = as_finite_array("factors", factors, (self.n,), what=f"{self.n} mass factors, one per moving body")
        with np.errstate(over="ignore", invalid="ignore"):
            k = -np.einsum("b,bij->ij", f - 1.0, self.G)
        if not np.all(np.isfinite(k)):
            raise ValueError(
                f"factors {show(f.tolist())} give a gravity stiffness beyond the float range; pass factors of a "
                "physical size (the action box is [0.5, 2.5])"
            )
        return k

    def rate_jitter(
        self, factors: np.ndarray, *, angle_noise: float, torque_noise: float, timestep: float
    ) -> np.ndarray:
        """The standard deviation (rad/s) of one step's change of each joint rate from noisy torques, (N, n).

        For N factor vectors (N, n): the torque noise, and the angle noise
        through the compensation's gravity stiffness sum_b f_b G_b (a reading
        off by dq moves the estimate's gravity torque by that times dq), both
        white per step, accelerate the arm by M^-1 of them for one step:
        covariance dt^2 M^-1 (s_t^2 I + s_q^2 G G^T) M^-1 at the pose, with
        M the arm's at f = 1 (the model the experimenter starts from). The
        rate noise moves the compensation only through its Coriolis terms,
        second order in the rates (0.01 rad/s): left out.
        """
        f = np.atleast_2d(np.asarray(factors, dtype=float))
        mi = np.linalg.inv(self.mass_matrix())
        g = np.einsum("kb,bij->kij", f, self.G)  # (N, n, n) the compensation's gravity stiffness
        s = max(float(torque_noise), float(angle_noise))
        if s < 1e150:  # the squares stay in the float range
            cov = torque_noise**2 * (mi @ mi.T)[None] + angle_noise**2 * (mi @ g @ np.transpose(g, (0, 2, 1)) @ mi.T)
            return timestep * np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
        # beyond: in units of the larger noise, so that no square leaves the float range (1e300 N m is finite)
        t, a = float(torque_noise) / s, float(angle_noise) / s
        cov = t * t * (mi @ mi.T)[None] + a * a * (mi @ g @ np.transpose(g, (0, 2, 1)) @ mi.T)
        with np.errstate(over="ignore"):
            return timestep * s * np.sqrt(np.diagonal(cov, axis1=1, axis2=2))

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

    def linear_growth(self, factors: np.ndarray) -> np.ndarray:
        """Every linear mode's growth rate (1/s) at the factors, in `linear_modes` order: sqrt(-omega^2), 0 if stable.

        The closed loop about q* is M qddot = sum_b (f_b - 1) G_b (q - q*); a mode with omega^2 < 0 grows as
        exp(sqrt(-omega^2) t). On a planar chain every mode is stable for all factors above 1; on 3D arms some
        stay unstable (docs/method.md section 12).
        """
        return np.sqrt(np.maximum(-self.linear_modes(factors)[0], 0.0))


def _gravity_jacobians(m: mujoco.MjModel, d: mujoco.MjData, body_ids: np.ndarray, q: np.ndarray) -> np.ndarray:
    """`ArmModel.gravity_jacobians` of the serial chain `m` (its data `d`) at q."""
    n = len(body_ids)
    d.qpos[:] = q
    mujoco.mj_kinematics(m, d)
    g = -float(m.opt.gravity[2])
    axes, anchors = np.array(d.xaxis[:n]), np.array(d.xanchor[:n])
    p = d.xipos[body_ids]  # (n, 3): body k's COM
    c = np.cross(axes[None, :, :], p[:, None, :] - anchors[None, :, :])  # (k, j, 3): a_j x (p_k - o_j)
    # z of a_i x c[k, j] = a_i,x c_y - a_i,y c_x, (k, i, j)
    h = axes[None, :, None, 0] * c[:, None, :, 1] - axes[None, :, None, 1] * c[:, None, :, 0]
    i, j = np.arange(n)[:, None], np.arange(n)[None, :]
    k = np.arange(n)[:, None, None]
    upper = np.where((i <= j) & (j <= k), h, 0.0)
    out = upper + np.transpose(upper, (0, 2, 1)) * (i != j)
    return np.asarray(out * (m.body_mass[body_ids] * g)[:, None, None])


def _mass_matrix(m: mujoco.MjModel, d: mujoco.MjData, q: np.ndarray) -> np.ndarray:
    """The joint-space inertia (armature included) of `m` at q, `mj_fullM`, (nv, nv)."""
    d.qpos[:] = q
    mujoco.mj_forward(m, d)
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


def check_serial_hinge_chain(model: mujoco.MjModel) -> int:
    """The number of joints n of a serial chain of hinges (joint k on body k of the chain), or a ValueError.

    Bodies welded to the world (a fixed base) and mocap bodies on the world
    (markers: nothing in the experiment moves them) are allowed; every other body
    must carry exactly one hinge and be the child of the previous one (what
    `osc_env.arm.load.load_mjcf` makes of a shipped model).
    """
    if model.njnt == 0:
        raise ValueError("the model has no joints: need a serial chain of hinge joints")
    if model.njnt > MAX_JOINTS:
        raise ValueError(f"the arm has {model.njnt} joints; at most {MAX_JOINTS} are supported (see MAX_JOINTS)")
    bad = [j for j in range(model.njnt) if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE]
    if bad:
        what = describe(model, mujoco.mjtObj.mjOBJ_JOINT, bad[0], "joint")
        raise ValueError(f"{what} is not a hinge: only serial chains of hinge joints are supported")
    n = model.njnt
    bodies = [int(model.jnt_bodyid[j]) for j in range(n)]
    if len(set(bodies)) != n:
        raise ValueError("a body carries several joints: only one hinge per body is supported")
    for k, b in enumerate(bodies):
        parent = int(model.body_parentid[b])
        if k > 0 and parent != bodies[k - 1]:
            what = describe(model, mujoco.mjtObj.mjOBJ_BODY, b, "body")
            raise ValueError(
                f"{what} is not the child of the previous jointed body: not a serial chain (load the MJCF path or "
                "text with osc_env.arm.load.load_mjcf, which fuses jointless bodies and takes lock=[...] for branches)"
            )
        if model.body_dofadr[b] != k:
            raise ValueError("joints must be ordered from the base outward (dof k on the k-th body)")
    for b in range(1, model.nbody):
        # A mocap body on the world (a target marker) is outside the chain and nothing in the experiment moves it.
        if model.body_mocapid[b] >= 0 and model.body_parentid[b] == 0:
            continue
        if b not in bodies and model.body_weldid[b] != 0:
            what = describe(model, mujoco.mjtObj.mjOBJ_BODY, b, "body")
            raise ValueError(
                f"{what} has no joint but moves with the chain: load the MJCF path or text with "
                "osc_env.arm.load.load_mjcf, which fuses it into its parent"
            )
    g = np.asarray(model.opt.gravity)
    if not (g[0] == 0.0 and g[1] == 0.0 and g[2] < 0.0):
        raise ValueError(f"gravity must point along -z, got {g.tolist()}")
    return n

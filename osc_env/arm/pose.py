"""The upright equilibrium of a serial arm: least squares on MuJoCo's gravity torques from documented starts.

docs/method.md section 10. The pose q* solves tau(q) = 0, tau the gravity
torque (MuJoCo's `qfrc_bias` at rest), whose exact Jacobian is the gravity
Hessian H = sum_b G_b (`ArmModel.gravity_jacobians`). scipy's
`least_squares` with the exact Jacobian solves it by Levenberg-Marquardt
(MINPACK: it stays near the start along neutral joints, where H is
singular; the trust-region method stalled at 1e-12 relative on a 1e-6 kg
body), or, where that leaves a joint's range, by the trust-region method
inside the ranges, polished by Levenberg-Marquardt to 1e-12 of the arm's gravity scale
sum_b m_b g r_b where an equilibrium exists. Angles are then wrapped into the
joint's range, or into (-pi, pi] for an unlimited joint. An equilibrium is
upright if gravity has an unstable direction there and the moving bodies'
mass centre is above the first joint (else the arm hangs), and it must lie
inside the ranges of limited joints while limits are on.

Starts (the error lists each one and what it gave when none stands):

1. the user's `start`, if given;
2. the model's first keyframe, if it has one;
3. zeros (q = 0);
4. the arm stretched up along gravity: the nearest maximum of the moving
   bodies' COM heights sum_b m_b z_b(q) from zeros (inverse kinematics on
   the COM heights by L-BFGS-B, its gradient being tau, inside the joint
   ranges while limits are on; where zeros is itself an equilibrium, a
   hanging arm, the climb starts 0.5 rad along the direction in which the
   height rises fastest). A maximum of the height is an equilibrium with
   every direction unstable or neutral: the arm pointing up.

A start that already balances to 1e-12 is taken as it is. The user's
`start`, when it reaches an upright equilibrium, and a keyframe that is one
as given are taken; otherwise every start is solved and `choose` ranks the
upright equilibria they reach (each first `settle`d: neutral joints at the
reference; then slowest growth of the loop at every factor 1.01, nearest to
the keyframe or zeros, the larger angles), so
that one arm gets one pose whatever file and round-off it comes from; the
others are `Pose.alternatives`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from scipy.optimize import least_squares, minimize

if TYPE_CHECKING:
    from osc_env.arm.model import ArmModel

#: A pose or start more than this many whole turns from zero is refused (no arm needs it; 1e15 rad is a typo).
TURNS = 2
#: The residual |tau| a solved pose reaches, relative to the arm's gravity scale.
SOLVED = 1e-12


@dataclass(frozen=True)
class Pose:
    """An upright equilibrium: where the arm stands and how it was found."""

    qpos: np.ndarray
    residual: float  # max |gravity torque| there (N m)
    source: str  # "given", "keyframe", or "least squares from <start> (k evaluations)"
    #: How it was chosen among the upright equilibria the starts reached (`choose`); "" when only one was sought.
    rule: str = ""
    #: The other upright equilibria the starts reached, in the rule's order (each (n,)).
    alternatives: tuple[np.ndarray, ...] = field(default=())


def check_angles(q: object, n: int, what: str) -> np.ndarray:
    """`q` as n finite joint angles within `TURNS` turns, or a ValueError naming it."""
    try:
        arr = np.asarray(q, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be {n} joint angles (rad), got {q!r}") from exc
    if arr.shape != (n,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be {n} finite joint angles (rad), got {q!r}")
    if np.any(np.abs(arr) > 2 * math.pi * TURNS):
        raise ValueError(
            f"{what} must be within {TURNS} turns of zero (|q| <= {2 * math.pi * TURNS:.4g} rad), got {q!r}"
        )
    return arr


def wrap(q: np.ndarray, lo: np.ndarray, hi: np.ndarray, limited: np.ndarray) -> np.ndarray:
    """Each angle into (-pi, pi], then, for a limited joint outside its range, the whole turn that brings it inside."""
    out = np.pi - np.mod(np.pi - np.asarray(q, dtype=float), 2 * np.pi)
    for j in np.flatnonzero(limited):
        if not lo[j] <= out[j] <= hi[j]:
            for k in (1, -1, 2, -2):
                if lo[j] <= out[j] + 2 * np.pi * k <= hi[j]:
                    out[j] += 2 * np.pi * k
                    break
    return out


def _bounds(arm: ArmModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    m = arm.model
    limited = m.jnt_limited.astype(bool) & arm.limits_active
    lo = np.where(limited, m.jnt_range[:, 0], -np.inf)
    hi = np.where(limited, m.jnt_range[:, 1], np.inf)
    return lo, hi, limited


def stretched(arm: ArmModel) -> np.ndarray:
    """The arm stretched up along gravity: the nearest maximum of sum_b m_b g z_b from zeros (module docstring)."""
    lo, hi, limited = _bounds(arm)
    scale = arm.gravity_scale()
    d, ids = arm.data, arm.body_ids
    masses = arm.model.body_mass[ids]
    g = -float(arm.model.opt.gravity[2])

    def minus_height(q: np.ndarray) -> tuple[float, np.ndarray]:
        tau = arm.gravity_torque(q)  # runs the kinematics of q too
        return -g * float(masses @ d.xipos[ids, 2]) / scale, -tau / scale

    x0 = np.clip(np.zeros(arm.n), lo, hi)
    if np.max(np.abs(arm.gravity_torque(x0))) <= 1e-9 * scale:
        # An equilibrium already (a hanging arm): no gradient to climb. Nudge along the direction in which the
        # height rises fastest, the largest eigenvalue's vector of the gravity Hessian, signed towards positive.
        lam, vec = np.linalg.eigh(arm.gravity_jacobians(x0).sum(axis=0))
        e = vec[:, -1] * np.sign(vec[np.argmax(np.abs(vec[:, -1])), -1])
        x0 = np.clip(x0 + 0.5 * e, lo, hi) if lam[-1] > 0 else x0
    bounds = [(float(a), float(b)) if lim else (None, None) for a, b, lim in zip(lo, hi, limited, strict=True)]
    res = minimize(minus_height, x0, jac=True, method="L-BFGS-B", bounds=bounds, options={"gtol": 1e-14, "ftol": 0})
    return np.asarray(res.x)


def find_upright(arm: ArmModel, starts: list[tuple[str, np.ndarray | None]], *, first: bool = False) -> Pose:
    """The upright equilibrium `choose` picks among those reached from `starts` ((label, q) pairs; q None:
    `stretched`), or a ValueError listing what each start gave.

    With `first`, the first start's equilibrium is taken as it is when it is upright (a pose the caller asked
    for by its start); so is a keyframe that is an upright equilibrium as given (the file's own upright pose).
    Otherwise every start is solved and the rule decides among what they reach.
    """
    lo, hi, limited = _bounds(arm)
    scale = arm.gravity_scale()
    tried = []
    found: list[Pose] = []
    held: set[int] = set()
    for k, (label, start) in enumerate(starts):
        q0 = stretched(arm) if start is None else np.asarray(start, dtype=float)
        res0 = float(np.max(np.abs(arm.gravity_torque(q0))))
        if res0 <= SOLVED * scale:
            q, res, source = q0, res0, label
        else:
            q, nfev = _solve(arm, q0, lo, hi)
            res = float(np.max(np.abs(arm.gravity_torque(q))))
            source = f"least squares from {label} ({nfev} evaluations)"
        shown = np.array2string(q, precision=5, separator=", ", max_line_width=1 << 30)
        # The outermost joint, where a gripper's jaw sits, held back by its range (on or beyond a stop): the
        # message suggests to lock it.
        held |= {arm.n - 1} if limited[-1] and not lo[-1] + 1e-9 < q[-1] < hi[-1] - 1e-9 else set()
        if not res <= SOLVED * scale:
            tried.append(f"{label}: stopped at {shown} with gravity torque {res:.3g} N m")
        elif not upright(arm, q, scale):
            tried.append(f"{label}: reached {shown}, where the arm hangs")
        elif limited.any() and np.any((q < lo) | (q > hi)):
            j = int(np.flatnonzero((q < lo) | (q > hi))[0])
            tried.append(
                f"{label}: reached {shown}, which puts joint {arm.joint_names[j]!r} outside its range "
                f"[{lo[j]:.6g}, {hi[j]:.6g}]"
            )
        else:
            if (first and k == 0) or source == "keyframe":
                given = "the model's keyframe, an upright equilibrium as given" if source == "keyframe" else ""
                return Pose(q, res, source, given)
            q = settle(arm, q, _reference(starts, arm.n), lo, hi, scale)
            if not any(np.max(np.abs(_turn(q - p.qpos))) <= SAME for p in found):
                found.append(Pose(q, float(np.max(np.abs(arm.gravity_torque(q)))), source))
    if found:
        return choose(arm, found, starts)
    unloaded = unloaded_message(arm, scale)
    if unloaded:
        raise ValueError(unloaded)
    outside = [arm.joint_names[j] for j in sorted(held)]
    raise ValueError(
        "no upright equilibrium found (tried "
        + "; ".join(tried)
        + "); give pose=, or start= near the upright pose"
        + (", or joint_limits='disable'" if limited.any() else "")
        + (
            f", or, if joint {outside[0]!r} moves a gripper's jaw or another side part, hold it with lock={outside}"
            if outside
            else ""
        )
    )


#: Two equilibria whose angles differ by at most this (rad, after wrapping) are one.
SAME = 1e-6
#: Growth rates (squared, 1/s^2) closer than this fraction of the arm's largest |M^-1 H| eigenvalue tie.
GROWTH_TIE = 1e-9


def choose(arm: ArmModel, found: list[Pose], starts: list[tuple[str, np.ndarray | None]]) -> Pose:
    """The rule among upright equilibria (docs/method.md section 10): the one whose closed loop at every factor
    1.01 grows slowest (the largest positive eigenvalue of M^-1 H, H the gravity Hessian, ties within
    `GROWTH_TIE`), then the nearest to the reference (the model's keyframe if the starts include it, else zeros;
    max |angle| after wrapping, ties within `SAME`), then the larger angles, joint by joint from the base (ties
    within `SAME`). The others go to `Pose.alternatives` in that order."""
    ref = _reference(starts, arm.n)
    rows = []
    for p in found:
        L = np.linalg.cholesky(arm.mass_matrix(p.qpos))
        Li = np.linalg.inv(L)
        lam = np.linalg.eigvalsh(Li @ arm.gravity_jacobians(p.qpos).sum(axis=0) @ Li.T)
        rows.append((max(float(lam[-1]), 0.0), float(np.max(np.abs(lam))), float(np.max(np.abs(_turn(p.qpos - ref))))))
    big = max(r[1] for r in rows)
    order = list(range(len(found)))

    def better(i: int, j: int) -> bool:
        gi, gj = rows[i][0], rows[j][0]
        if abs(gi - gj) > GROWTH_TIE * big:
            return gi < gj
        di, dj = rows[i][2], rows[j][2]
        if abs(di - dj) > SAME:
            return di < dj
        for a, b in zip(found[i].qpos, found[j].qpos, strict=True):
            if abs(a - b) > SAME:
                return bool(a > b)
        return False

    for i in range(1, len(order)):  # insertion sort: `better` is a tolerance order, not a key
        k = i
        while k > 0 and better(order[k], order[k - 1]):
            order[k - 1], order[k] = order[k], order[k - 1]
            k -= 1
    best = found[order[0]]
    rule = (
        f"the slowest-growing at all 1.01 of {len(found)} upright equilibria reached, then the nearest to the "
        f"{'keyframe' if any(label == 'keyframe' for label, _ in starts) else 'zero pose'}"
        if len(found) > 1
        else "the only upright equilibrium reached"
    )
    return Pose(best.qpos, best.residual, best.source, rule, tuple(found[i].qpos for i in order[1:]))


def _reference(starts: list[tuple[str, np.ndarray | None]], n: int) -> np.ndarray:
    """The configuration the file describes: its keyframe if the starts include it, else zeros."""
    ref = next((np.asarray(q, dtype=float) for label, q in starts if label == "keyframe" and q is not None), None)
    return np.zeros(n) if ref is None else ref


def settle(arm: ArmModel, q: np.ndarray, ref: np.ndarray, lo: np.ndarray, hi: np.ndarray, scale: float) -> np.ndarray:
    """The equilibrium q with each joint, base outward, moved to the reference where it stays one there.

    Along a neutral joint (a vertical axis at the pose, a wrist whose outer bodies' mass centres lie on its axis)
    every angle balances, and the solvers leave it wherever round-off took them. Each joint in turn is set to its
    reference angle and the pose polished by Levenberg-Marquardt; the move is kept if the result is an upright
    equilibrium inside the ranges that the polish moved by less than 1e-6 rad.
    """
    tol = {"xtol": 1e-15, "ftol": 1e-15, "gtol": 1e-15, "max_nfev": 100 * arm.n}
    limited = np.isfinite(lo) | np.isfinite(hi)
    for j in range(arm.n):
        if abs(_turn(q[j] - ref[j])) <= SAME:
            continue
        trial = q.copy()
        trial[j] = ref[j]
        if np.max(np.abs(arm.gravity_torque(trial))) > SOLVED * scale:
            polished = least_squares(
                arm.gravity_torque, trial, jac=lambda x: arm.gravity_jacobians(x).sum(axis=0), method="lm", **tol
            )
            if np.max(np.abs(polished.x - trial)) >= SAME:
                continue
            trial = np.asarray(polished.x)
        inside = not (limited.any() and np.any((trial < lo) | (trial > hi)))
        if np.max(np.abs(arm.gravity_torque(trial))) <= SOLVED * scale and inside and upright(arm, trial, scale):
            q = wrap(trial, lo, hi, limited)
    return q


def _turn(d: np.ndarray) -> np.ndarray:
    """Angle differences wrapped into (-pi, pi]."""
    return np.asarray(np.pi - np.mod(np.pi - np.asarray(d, dtype=float), 2 * np.pi))


def unloaded_message(arm: ArmModel, scale: float) -> str:
    """A message when gravity loads no joint at all (gravity torque and its Jacobian 0 at seeded angles), else ""."""
    rng = np.random.default_rng(0)
    for q in [np.zeros(arm.n), *rng.uniform(-math.pi, math.pi, (4, arm.n))]:
        if np.max(np.abs(arm.gravity_torque(q))) > SOLVED * scale:
            return ""
        if np.max(np.abs(arm.gravity_jacobians(q))) > 1e-9 * scale:
            return ""
    return (
        f"gravity loads none of the arm's joints {arm.joint_names} (its gravity torque and stiffness are 0 at every "
        "angle: every joint axis is vertical, or every body's mass centre lies on its axes), so nothing oscillates "
        "and nothing can be identified: the experiment needs a joint whose axis is not vertical"
    )


def _solve(arm: ArmModel, q0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, int]:
    """tau(q) = 0 near q0: Levenberg-Marquardt; if that leaves a joint's range, the trust-region method inside the
    ranges first, then Levenberg-Marquardt to round-off from there."""

    def jac(q: np.ndarray) -> np.ndarray:
        return arm.gravity_jacobians(q).sum(axis=0)

    tol = {"xtol": 1e-15, "ftol": 1e-15, "gtol": 1e-15, "max_nfev": 100 * arm.n}
    free = least_squares(arm.gravity_torque, q0, jac=jac, method="lm", **tol)
    limited = np.isfinite(lo) | np.isfinite(hi)
    q = wrap(free.x, lo, hi, limited)
    if not np.any((q < lo) | (q > hi)):
        return q, int(free.nfev)
    inside = np.clip(q0, np.nextafter(lo, np.inf), np.nextafter(hi, -np.inf))
    first = least_squares(arm.gravity_torque, inside, jac=jac, method="trf", bounds=(lo, hi), **tol)
    polish = least_squares(arm.gravity_torque, first.x, jac=jac, method="lm", **tol)
    return wrap(polish.x, lo, hi, limited), int(free.nfev + first.nfev + polish.nfev)


def upright(arm: ArmModel, q: np.ndarray, scale: float) -> bool:
    """Gravity has an unstable direction at q and the moving bodies' mass centre is above the first joint."""
    H = arm.gravity_jacobians(q).sum(axis=0)
    return bool(np.linalg.eigvalsh(H).min() < -1e-9 * scale) and arm.stands_up(q)

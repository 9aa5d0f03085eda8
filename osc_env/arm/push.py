"""The default push of an arm experiment: the joint gravity loads most, towards its farther stop.

docs/method.md section 10. The push is the experiment's only excitation
(initial joint velocities); at f = 1 the compensation cancels gravity and the
pushed arm drifts, at f != 1 what the push sets moving oscillates or falls.
It must reach what gravity loads: a push on a joint whose gravity stiffness is
a round-off's worth of the largest (an SO-100's shoulder_pan, 1e-6 of its
shoulder) moves nothing gravity acts on, and every rate reads 0 rad/s.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from osc_env.plant.config import DEFAULT_PUSH

if TYPE_CHECKING:
    from osc_env.arm.model import ArmModel

#: Joints whose gravity stiffness is within this fraction of the largest tie; the first of them (base outward)
#: takes the push, so that round-off between two files of one arm cannot move it.
TIE = 1e-9


def push_joint(arm: ArmModel) -> int:
    """The joint with the largest gravity stiffness |H_jj| (N m/rad, H = sum_b G_b at the pose), the first of ties.

    The torque stiffness, not the frequency |H_jj| / M_jj: a light wrist or gripper joint whose mass centre is
    near its axis has a high frequency of its own and carries almost none of the arm's weight; the joint that
    holds the most weight up (a shoulder) moves every body gravity loads beyond it.
    """
    stiff = np.abs(np.diagonal(arm.G.sum(axis=0)))
    return int(np.flatnonzero(stiff >= (1.0 - TIE) * stiff.max())[0])


def default_push(arm: ArmModel, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(n,) initial joint velocities: `DEFAULT_PUSH` rad/s on `push_joint`, 0 on the others.

    Args:
        arm: the arm at its pose.
        lo, hi: (n,) where each joint's stop engages (-inf / inf: none), `osc_env.arm.steps.stops`.

    Returns:
        The push, towards the joint's farther stop (positive when they are equally far or there are none), so
        that the drift at f = 1 has the most room.
    """
    j = push_joint(arm)
    q = float(arm.pose.qpos[j])
    push = np.zeros(arm.n)
    push[j] = DEFAULT_PUSH if hi[j] - q >= q - lo[j] else -DEFAULT_PUSH
    return push

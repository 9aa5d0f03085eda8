"""Why the arms' fall rule is an energy drop with a 90-degree window: the numbers behind it.

For each shipped arm, runs 5000-step experiments with no fall rule in the
way (window pi) and records q. From q it computes the drop of the moving
bodies' potential energy as a fraction of the lever (`ArmExperiment`: a rigid
tip by angle a about the pivot gives 1 - cos a) and, for comparison, the
prototype's rule (any body's COM 0.2 m below its upright height). Prints one
line per case: the largest drop reached, and the first step at which the drop
passes 0.05, 0.2, 0.33 (a rigid tip by 0.83 rad, the push's drift over the
horizon), 0.5 and 1.0 (90 degrees, the default window), and at which the 0.2 m
COM rule fires ('-' for never).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.experiment import ArmExperiment
from osc_env.plant.config import ExperimentConfig

LEVELS = (0.05, 0.2, 0.33, 0.5, 1.0)


def cases(exp: ArmExperiment) -> list[tuple[str, np.ndarray]]:
    n = exp.n
    out = [(f"all {v:g}", np.full(n, v)) for v in (1.0, 1.001, 1.01, 1.1, 1.3, 0.999, 0.99)]
    for b in range(n):
        f = np.ones(n)
        f[b] = 0.97
        out.append((f"{exp.factor_names[b]} 0.97", f))
    return out


def main() -> None:
    for name in ("ur5e", "iiwa14"):
        p = load_arm_params(name)
        exp = ArmExperiment(
            make_arm_model(p),
            ExperimentConfig(fall_window=math.pi),
            pose=p.get("upright_pose"),
            start=p.get("upright_start"),
        )
        m, ids = exp.model, exp.arm.body_ids
        d = mujoco.MjData(m)
        d.qpos[:] = exp.arm.pose.qpos
        mujoco.mj_kinematics(m, d)
        z0 = d.xipos[ids, 2].copy()
        todo = cases(exp)
        results = exp.run_batch(np.array([f for _, f in todo]), record=True)
        print(f"{name}: lever {exp.lever:.3f} kg m; columns: case, max drop, first step past {LEVELS}, 0.2 m COM rule")
        for (label, _), r in zip(todo, results, strict=True):
            drops, com_rule = [], None
            for k, q in enumerate(r.qpos):
                d.qpos[:] = exp.arm.pose.qpos + q
                mujoco.mj_kinematics(m, d)
                z = d.xipos[ids, 2]
                drops.append(float(exp.masses @ (z0 - z)) / exp.lever)
                if com_rule is None and np.any(z0 - z > 0.2):
                    com_rule = k
            drops_a = np.array(drops)
            firsts = []
            for level in LEVELS:
                hit = np.flatnonzero(drops_a > level)
                firsts.append(str(int(hit[0])) if len(hit) else "-")
            print(
                f"  {label:22s} max {drops_a.max():7.3f}  "
                + " ".join(f"{x:>5s}" for x in firsts)
                + f"   com0.2m {com_rule if com_rule is not None else '-'}"
            )


if __name__ == "__main__":
    main()

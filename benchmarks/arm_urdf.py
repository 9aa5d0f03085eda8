"""Arm files nobody here wrote, as shipped: the serial-arm URDFs and MJCFs of packages on the registries.

    python benchmarks/arm_urdf.py [--budget 12] [--seed 0] [--only NAME ...] [--out FILE]

The packages are found where pip installs them (nothing is downloaded; a
package that is not installed is said so and skipped):

- example-robot-data (pip, a cmeel package): every serial-arm URDF in it
  (`ERD_ARMS`: the UR3/5/10 with and without joint limits and grippers, the
  Panda, a Kinova, the Z1, the SO-100 and SO-101, the xArm 7, the double
  pendulums, the finger, a two-DOF arm, TALOS's left arm, Baxter, two
  flying arms), with their `package://` meshes as the package lays them out;
- openarm-mujoco (pip): the OpenArm MJCFs (two arms on a body; their scenes
  with objects are not arm files).

Each file runs as `gym.make("OscId-arm", model=<its path>)` with no other
option. Where the one-line refusal names a `lock=[...]`, a second row pastes
that list (what a user does next); nothing else is set per arm. Printed per
row: loads or the refusal (cut at 150 characters); the pose's start and the
rule that chose it (`Pose.rule`; "+k" other upright equilibria reached,
`Pose.alternatives`); the bodies the experiment identifies (of n); the reward
at every factor 1.0, 0.99 and 1.01 (with the fall reason where it fell); and
`response-fit`, noiseless, at `--budget` experiments, in the benchmark's box
for `--seed` (`search.bench.box.draw_box`): the worst |f - 1| over the
identifiable bodies, the experiments and the falls.

With `--out FILE` every finished row is kept in FILE (JSON, rewritten whole
through a temporary file after each row) and a later call with the same FILE
prints the rows it holds instead of running them again. Delete FILE after
changing the code.
"""

from __future__ import annotations

import argparse
import ast
import re
import sys
import sysconfig
import warnings
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import osc_env
from benchmarks.arm_third_party import load, save
from search.bench.box import draw_box
from search.objective import Objective
from search.registry import make_strategy

#: example-robot-data's serial-arm URDFs, relative to its robots/ folder.
ERD_ARMS = (
    "ur_description/urdf/ur3_robot.urdf",
    "ur_description/urdf/ur3_joint_limited_robot.urdf",
    "ur_description/urdf/ur3_gripper.urdf",
    "ur_description/urdf/ur3.urdf",
    "ur_description/urdf/ur5_robot.urdf",
    "ur_description/urdf/ur5_joint_limited_robot.urdf",
    "ur_description/urdf/ur5_gripper.urdf",
    "ur_description/urdf/ur10_robot.urdf",
    "ur_description/urdf/ur10_joint_limited_robot.urdf",
    "panda_description/urdf/panda.urdf",
    "panda_description/urdf/panda_collision.urdf",
    "kinova_description/robots/kinova.urdf",
    "z1_description/urdf/z1.urdf",
    "so_arm_description/urdf/so100.urdf",
    "so_arm_description/urdf/so101.urdf",
    "xarm_description/urdf/xarm7.urdf",
    "double_pendulum_description/urdf/double_pendulum.urdf",
    "double_pendulum_description/urdf/double_pendulum_continuous.urdf",
    "double_pendulum_description/urdf/double_pendulum_simple.urdf",
    "finger_edu_description/robots/finger_edu.urdf",
    "asr_twodof_description/urdf/TwoDofs.urdf",
    "talos_data/robots/talos_left_arm.urdf",
    "baxter_description/urdf/baxter.urdf",
    "borinot_description/urdf/borinot_flying_arm_2.urdf",
    "hextilt_description/urdf/hextilt_flying_arm_5.urdf",
)
#: openarm-mujoco's arm MJCFs, relative to its share/openarm_mujoco/v2 folder.
OPENARM = ("openarm_bimanual.xml", "pedestal/openarm_pedestal.xml")
HEADER = (
    "| file | loads | pose (rule) | identified | 1.0 | 0.99 | 1.01 | response-fit max error | experiments | falls |\n"
    "|---|---|---|---|---|---|---|---|---|---|"
)


def packages() -> list[tuple[str, Path, tuple[str, ...]]]:
    """(package, folder, files) of each package found; a line on stderr for each one that is not installed."""
    out = []
    erd = Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share" / "example-robot-data" / "robots"
    oa = Path(sys.prefix) / "share" / "openarm_mujoco" / "v2"
    for name, folder, files in (("example-robot-data", erd, ERD_ARMS), ("openarm-mujoco", oa, OPENARM)):
        if folder.is_dir():
            out.append((name, folder, files))
        else:
            print(f"{name} is not installed (pip install {name}): its files are skipped", file=sys.stderr)
    return out


def one_line(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return text if len(text) <= 150 else text[:147] + "..."


def run_row(path: Path, options: dict[str, Any], seed: int, budget: int) -> dict[str, Any]:
    """One file with `options`: the row's fields (module docstring), or {"refused": the message}."""
    kwargs = {"model": str(path), **options}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the loader's warnings (meshes left out) are the file's, not the row's
        try:
            env = gym.make("OscId-arm", **kwargs)
        except ValueError as exc:
            return {"refused": " ".join(str(exc).split())}
    arm = env.unwrapped.experiment.arm  # type: ignore[attr-defined]
    row: dict[str, Any] = {
        "n": arm.n,
        "identified": int(arm.identifiable.sum()),
        "pose": arm.pose.source.split(" (")[0].replace("least squares from ", ""),
        "rule": arm.pose.rule,
        "alternatives": len(arm.pose.alternatives),
    }
    for f in (1.0, 0.99, 1.01):
        env.reset(seed=seed)
        _, reward, _, _, info = env.step(np.full(arm.n, f))
        row[str(f)] = [float(reward), info["fall_reason"]]
    objective = Objective("OscId-arm", env_kwargs=kwargs, seed=seed)
    space = objective.space
    low, high = draw_box(seed, space.dim)
    strategy = make_strategy("response-fit", space=space, low=low, high=high, budget=budget, seed=seed)
    result = strategy.optimize(objective)  # type: ignore[attr-defined]
    seen = np.array(space.gravity)
    row.update(
        error=float(np.max(np.abs(result.best_factors[seen] - 1.0))),
        experiments=result.experiments,
        falls=result.falls,
    )
    return row


def suggested_lock(refusal: str) -> list[Any] | None:
    """The `lock=[...]` a refusal names, as a list, or None."""
    found = re.search(r"lock=(\[[^\]]*\])", refusal)
    return list(ast.literal_eval(found.group(1))) if found else None


def cell(r: dict[str, Any]) -> str:
    if "refused" in r:
        text = r["refused"] if len(r["refused"]) <= 150 else r["refused"][:147] + "..."
        return f"| refused: {text.replace('|', '/')} | - | - | - | - | - | - | - | - |"
    rule = "only one reached" if r["alternatives"] == 0 else f"slowest growth, +{r['alternatives']}"
    if r["rule"].startswith("the model's keyframe"):
        rule = "keyframe as given"
    rewards = []
    for f in ("1.0", "0.99", "1.01"):
        reward, reason = r[f]
        rewards.append(f"{reward:.3g}" + (f" (fell: {reason})" if reason else ""))
    return (
        f"| loads | {r['pose']} ({rule}) | {r['identified']} of {r['n']} | {' | '.join(rewards)} "
        f"| {r['error']:.2e} | {r['experiments']} | {r['falls']} |"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--budget", type=int, default=12)
    ap.add_argument("--only", nargs="+", default=None, help="run only files whose path contains one of these")
    ap.add_argument("--out", type=Path, default=None, help="keep finished rows here and skip them next time")
    args = ap.parse_args()
    if args.budget < 1 or args.seed < 0:
        ap.error(f"--budget must be at least 1 and --seed at least 0, got {args.budget} and {args.seed}")
    osc_env.register_envs()
    kept = load(args.out)
    print(HEADER)
    for package, folder, files in packages():
        for rel in files:
            if args.only and not any(s in rel for s in args.only):
                continue
            path = folder / rel
            options: dict[str, Any] = {}
            for attempt in range(2):
                key = f"{package}/{rel}/{options}/{args.seed}/{args.budget}"
                if key not in kept:
                    kept[key] = run_row(path, options, args.seed, args.budget)
                    if args.out is not None:
                        save(args.out, kept)
                r = kept[key]
                shown = f"{package}: {rel}" + (" with the lock it names" if attempt else "")
                print(f"| {shown} {cell(r)}", flush=True)
                lock = suggested_lock(r.get("refused", "")) if attempt == 0 else None
                if lock is None:
                    break
                options = {"lock": lock}


if __name__ == "__main__":
    main()

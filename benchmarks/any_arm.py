"""Every arm MJCF the installed registry packages ship, judged as shipped: the note table of docs/method.md section 12.

    python benchmarks/any_arm.py [--steps 5000] [--out table.md]

For each model file (robosuite's robots, dm_control's Kinova Jaco and suite
models; a package that is not installed is skipped, and said so): whether
`gym.make("OscId-arm", model=<its path>)` loads it, the pose and how it was
found, the identifiable bodies, the outcome at all factors 1.0, 0.99 and
1.01 (stands, with its largest frequency, or falls at a step, and why), the
largest linear growth rate at all 1.01, and whether a frame shows the arm
(our tracking camera; the arm's pixels are those that change when its
moving bodies' geoms are hidden, ok from 1% of the frame). No file is edited: the only option
given is `lock` where a model has two arms (baxter: the left one held).
Nothing is downloaded: the packages' files are found with
`importlib.util.find_spec`, without importing them.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

import osc_env  # noqa: F401  (registers the ids)
from osc_env.plant.result import ExperimentResult

#: (package, path inside it, options): the arm MJCFs to try. Models that are not arms (a humanoid, a
#: quadruped, a mobile base) are listed too: their refusal is part of the table.
ROBOSUITE = "models/assets/robots"
BAXTER_LEFT = [f"left_{j}" for j in ("s0", "s1", "e0", "e1", "w0", "w1", "w2")]
CANDIDATES: list[tuple[str, str, dict[str, object]]] = [
    *[
        ("robosuite", f"{ROBOSUITE}/{name}/robot.xml", {})
        for name in ("iiwa", "jaco", "kinova3", "panda", "sawyer", "spot_arm", "ur5e", "xarm7", "gr1", "spot", "tiago")
    ],
    ("robosuite", f"{ROBOSUITE}/baxter/robot.xml", {}),
    ("robosuite", f"{ROBOSUITE}/baxter/robot.xml", {"lock": BAXTER_LEFT}),
    ("dm_control", "third_party/kinova/jaco_arm.xml", {}),
    ("dm_control", "suite/acrobot.xml", {}),
    ("dm_control", "suite/manipulator.xml", {}),
]


def package_dir(name: str) -> Path | None:
    """Where an installed package's files are, without importing it (None if it is not installed)."""
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0])


def outcome(result: ExperimentResult) -> str:
    if result.fell:
        return f"falls {result.fall_step} ({result.fall_reason})"
    return f"stands, {float(np.max(result.frequency)):.3g} rad/s"


def growth(rate: float) -> str:
    """A growth rate; below 1e-6 /s (a factor 1.0001 over the default 83 s) it is round-off of a zero."""
    return f"{rate:.3g} /s" if rate >= 1e-6 else "0 (< 1e-6 /s)"


def judge(path: Path, options: dict[str, object], steps: int) -> dict[str, str]:
    """One row of the table."""
    try:
        env = gym.make(
            "OscId-arm", model=str(path), steps=steps, render_mode="rgb_array", width=160, height=160, **options
        )
    except ValueError as exc:
        return {"loads": "refused: " + str(exc).split(":")[0][:90]}
    u = env.unwrapped
    arm = u.experiment.arm
    n = arm.n
    unseen = [name for name, seen in zip(arm.factor_names, arm.identifiable, strict=True) if not seen]
    one, low, high = u.experiment.run_batch(np.array([[1.0] * n, [0.99] * n, [1.01] * n]))
    env.reset(seed=0)
    frame = env.render().astype(int)
    # The arm's pixels: those that change when the moving bodies' geoms are hidden (whatever their colour).
    model = u.experiment.model
    moving = np.isin(model.geom_bodyid, arm.body_ids)
    alpha = model.geom_rgba[moving, 3].copy()
    model.geom_rgba[moving, 3] = 0.0
    bare = env.render().astype(int)
    model.geom_rgba[moving, 3] = alpha
    lit = float(np.mean(np.abs(frame - bare).max(axis=2) > 8))
    env.close()
    return {
        "loads": f"yes, {n} joints",
        "pose": f"{arm.pose.source}, residual {arm.pose.residual:.1e} N m",
        "identifiable": f"{int(arm.identifiable.sum())}/{n}" + (f" (unseen: {', '.join(unseen)})" if unseen else ""),
        "1.0": outcome(one),
        "0.99": outcome(low),
        "1.01": outcome(high),
        "growth at 1.01": growth(float(u.linear_growth(np.full(n, 1.01)).max())),
        "frame": f"{'ok' if lit >= 0.01 else 'EMPTY'} ({100 * lit:.0f}% arm)",
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=5000, help="steps per experiment (default 5000)")
    parser.add_argument("--out", type=Path, default=None, help="also write the table to this Markdown file")
    args = parser.parse_args(argv)
    columns = ["arm", "loads", "pose", "identifiable", "1.0", "0.99", "1.01", "growth at 1.01", "frame"]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    t0 = time.perf_counter()
    for package, rel, options in CANDIDATES:
        where = package_dir(package)
        name = f"{package}/{rel}" + (f" lock={len(options['lock'])} joints" if "lock" in options else "")  # type: ignore[arg-type]
        if where is None or not (where / rel).is_file():
            print(f"skipped {name}: {package} is not installed", file=sys.stderr)
            continue
        row = judge(where / rel, options, args.steps)
        lines.append("| " + " | ".join([name] + [row.get(c, "") for c in columns[1:]]) + " |")
        print(lines[-1], flush=True)
    table = "\n".join(lines) + "\n"
    print(f"\n{table}\n({time.perf_counter() - t0:.0f} s)")
    if args.out is not None:
        with tempfile.NamedTemporaryFile("w", dir=args.out.parent or ".", delete=False, suffix=".tmp") as fh:
            fh.write(table)
        os.replace(fh.name, args.out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

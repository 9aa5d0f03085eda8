"""Peak memory of a `response-fit` run: long experiments, many of them; this tree against a baseline tree.

    nice python benchmarks/response_memory.py --baseline OLD_CHECKOUT     # 40 x 1e6 steps, 3-DOF
    python benchmarks/response_memory.py --experiments 4 --steps 100000  # a quick look

Each run is a fresh child process (`--child`) that runs `response-fit` on
OscId-3dof (compiled engine, noiseless, so every experiment stands all its
steps; `gtol = ctol = 1e-300`, so it never stops early) for
`--experiments` experiments of `--steps` steps and prints its peak resident
memory (`ru_maxrss`). With `--baseline DIR` the same child runs with DIR (a
checkout of another commit, e.g. the one before response-fit stopped keeping
its recordings) first on the import path runs beside the same child with this
tree, and the ratio is printed. The recording of one experiment, (steps + 1) x n angles and rates
in float64, is what the engine hands over either way (48 MB at 1e6 steps on
3-DOF); what the strategy keeps beyond it is the difference.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

TREE = Path(__file__).resolve().parent.parent


def child(experiments: int, steps: int, env: str) -> None:
    import numpy as np

    from search.bench import draw_box
    from search.objective import Objective
    from search.registry import make_strategy

    options = {"steps": steps, "engine": "compiled"}
    objective = Objective(env, env_kwargs=options, seed=0, nthread=1)
    low, high = draw_box(0, objective.space.dim)
    strategy = make_strategy(
        "response-fit", space=objective.space, low=low, high=high, budget=experiments, seed=0, gtol=1e-300, ctol=1e-300
    )
    t = time.perf_counter()
    result = strategy.optimize(objective)  # type: ignore[attr-defined]
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024  # Linux reports KiB
    err = float(np.max(np.abs(result.best_factors[: objective.n_links] - 1.0)))
    print(f"{result.experiments} {peak} {time.perf_counter() - t:.1f} {err:.3g}")


def start(tree: Path, args: argparse.Namespace) -> subprocess.Popen[str]:
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", "--experiments", str(args.experiments)]
    cmd += ["--steps", str(args.steps), "--env", args.env]
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=tree)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--experiments", type=int, default=40)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--env", default="OscId-3dof")
    parser.add_argument("--baseline", type=Path, default=None, help="another checkout to measure first")
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.child:
        child(args.experiments, args.steps, args.env)
        return 0
    trees = ([("baseline", args.baseline.resolve())] if args.baseline else []) + [("this tree", TREE)]
    peaks = {}
    runs = [(label, tree, start(tree, args)) for label, tree in trees]  # side by side: each its own peak
    for label, tree, proc in runs:
        out, err_text = proc.communicate()
        if proc.returncode != 0:
            raise SystemExit(f"the run with {tree} failed:\n{err_text.strip()}")
        done, peak, wall, err = out.split()
        peaks[label] = int(peak)
        print(
            f"{label}: {args.env}, {done} experiments of {args.steps} steps: peak RSS {int(peak) / 2**30:.2f} GiB "
            f"({float(wall):.0f} s, max gravity error {err})"
        )
    if len(peaks) == 2:
        print(f"peak RSS this tree / baseline: {peaks['this tree'] / peaks['baseline']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

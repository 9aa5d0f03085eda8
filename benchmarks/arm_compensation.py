"""The compensation error of each arm run in `oscid bench` results files, computed from the answer.

    python benchmarks/arm_compensation.py results/bench.csv [more.csv ...]

For every row of a serial arm (an env whose factor columns are its bodies),
rebuilds the env with the row's env options, and prints the strategy, env,
seed, env options, falls and `osc_env.core.scoring.max_compensation_error` of
the row's factors over the env's workspace (a NaN factor, a body the
strategy says it cannot see, counts as the nominal 1.0: it is one no gravity
torque sees, or its error shows). Rows with an error print it instead. A file
that cannot be read is one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

import osc_env
from osc_env.core.scoring import max_compensation_error


def rows_of(path: Path) -> list[dict[str, str]]:
    """The rows of one results CSV, or a ValueError naming the file."""
    try:
        with path.open(newline="") as fh:
            return list(csv.DictReader(fh))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ValueError(f"cannot read results file {str(path)!r}: {exc}") from exc


def compensation(row: dict[str, str], torques: dict[str, tuple[list[str], np.ndarray]]) -> float | None:
    """The row's compensation error, or None when its env is not a serial arm."""
    key = row["env"] + row["env_options"]
    if key not in torques:
        options = {k: v for k, v in json.loads(row["env_options"] or "{}").items() if not k.startswith("_")}
        env = gym.make(row["env"], **options).unwrapped
        if getattr(env, "factor_names", None) is None or not hasattr(env.experiment, "workspace_torques"):
            return None
        torques[key] = (list(env.factor_names), env.experiment.workspace_torques)
    names, t = torques[key]
    f = np.array([float(row[name]) if row.get(name) not in (None, "") else math.nan for name in names])
    return max_compensation_error(np.where(np.isfinite(f), f, 1.0), t)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="+", type=Path, help="oscid bench results CSV files")
    args = parser.parse_args(argv)
    try:
        tables = [(path, rows_of(path)) for path in args.files]
    except ValueError as exc:
        print(f"arm_compensation: error: {exc}", file=sys.stderr)
        return 2
    osc_env.register_envs()
    torques: dict[str, tuple[list[str], np.ndarray]] = {}
    print("| file | strategy | env | seed | env options | falls | compensation error |")
    print("|---|---|---|---|---|---|---|")
    for path, rows in tables:
        for row in rows:
            if row.get("error"):
                value = f"error: {row['error']}"
            else:
                err = compensation(row, torques)
                if err is None:
                    continue
                value = f"{err:.3g}"
            cells = (path.name, row["strategy"], row["env"], row["seed"], row["env_options"], row["falls"], value)
            print("| " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

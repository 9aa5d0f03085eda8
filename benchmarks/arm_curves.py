"""Error versus experiments on the shipped arms: response-fit against bisection and CMA-ES at three noise levels.

    python benchmarks/arm_curves.py [--seeds 3] [--budget 30] [--out results/arm_curves]

For each noise level (0, 1e-4, 1e-3: `--noise` of `oscid bench`) it runs
`python -m search.bench --strategies response-fit bisection cmaes
least-squares --envs OscId-ur5e OscId-iiwa14` (a finished run in the CSV is
not run again), then draws one panel per arm and noise level: the median
over seeds of the best-so-far max |f_g - 1| over the identifiable bodies,
against the experiments spent, with the quartile band. It prints the final
median error and falls per strategy, arm and level, and writes
the figure `docs/arm_curves.png` (`--figure`).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np

from search.bench.cli import main as bench
from search.bench.store import load_traces

LEVELS = (0.0, 1e-4, 1e-3)
ENVS = ("OscId-ur5e", "OscId-iiwa14")
STRATEGIES = ("response-fit", "bisection", "cmaes", "least-squares")


def run(seeds: int, budget: int, out: Path, levels: tuple[float, ...] = LEVELS) -> dict[float, Path]:
    """Run the benchmark at every level; the CSV of each."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for level in levels:
        path = out / f"noise_{level:g}.csv"
        argv = ["--strategies", *STRATEGIES, "--envs", *ENVS, "--seeds", str(seeds), "--budget", str(budget)]
        argv += ["--noise", repr(level), "--out", str(path), "--quiet", "--no-plots"]
        if bench(argv) != 0:
            raise SystemExit(f"the benchmark at noise {level:g} failed")
        paths[level] = path
    return paths


def draw(paths: dict[float, Path], png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(ENVS), len(paths), figsize=(4.2 * len(paths), 3.3 * len(ENVS)), squeeze=False)
    colors = dict(zip(STRATEGIES, ("C3", "C0", "C2", "C7"), strict=True))
    print("| arm | noise | strategy | runs | final max error: median | falls: median | experiments: median |")
    print("|---|---|---|---|---|---|---|")
    for col, level in enumerate(paths):
        traces = load_traces(paths[level].with_name(paths[level].stem + ".traces.jsonl"))
        with paths[level].open() as fh:
            rows = list(csv.DictReader(fh))
        for row_i, env in enumerate(ENVS):
            ax = axes[row_i][col]
            for s in STRATEGIES:
                mine = [r for r in rows if r["env"] == env and r["strategy"] == s]
                ts = [t for key, t in traces.items() if key[0] == s and key[1] == env and t]
                if not mine or not ts:
                    continue
                length = max(len(t) for t in ts)
                m = np.array([t + [t[-1]] * (length - len(t)) for t in ts], dtype=float)
                m = np.where(np.isfinite(m), m, np.nan)
                with np.errstate(all="ignore"):
                    q1, med, q3 = (
                        np.nanpercentile(m, p, axis=0) if np.isfinite(m).any(axis=0).any() else m[0]
                        for p in (25, 50, 75)
                    )
                x = np.arange(1, length + 1)
                ax.plot(x, med, color=colors[s], label=s, marker="o", ms=2.5)
                ax.fill_between(x, q1, q3, color=colors[s], alpha=0.15, lw=0)
                errs = [float(r["max_gravity_error"] or "inf") for r in mine]
                falls = [int(r["falls"]) for r in mine]
                exps = [int(r["experiments"]) for r in mine]
                print(
                    f"| {env} | {level:g} | {s} | {len(mine)} | {np.median(errs):.3g} | {np.median(falls):g} "
                    f"| {np.median(exps):g} |"
                )
            ax.set_yscale("log")
            ax.set_title(f"{env}, noise {level:g}", fontsize="small")
            ax.set_xlabel("experiments")
            ax.set_ylabel("max |f_g - 1|, best so far")
    axes[0][0].legend(fontsize="x-small")
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    tmp = png.with_name(png.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(png)
    print(f"wrote {png}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--budget", type=int, default=30)
    ap.add_argument("--out", type=Path, default=Path("results/arm_curves"))
    ap.add_argument("--figure", type=Path, default=Path("docs/arm_curves.png"))
    ap.add_argument("--levels", type=float, nargs="+", default=list(LEVELS), help="noise levels (default 0 1e-4 1e-3)")
    ap.add_argument("--draw-only", action="store_true", help="draw from the CSVs already in --out")
    args = ap.parse_args()
    levels = tuple(args.levels)
    if args.draw_only:
        paths = {lv: args.out / f"noise_{lv:g}.csv" for lv in levels if (args.out / f"noise_{lv:g}.csv").is_file()}
    else:
        paths = run(args.seeds, args.budget, args.out, levels)
    draw(paths, args.figure)


if __name__ == "__main__":
    main()

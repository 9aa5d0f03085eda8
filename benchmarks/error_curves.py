"""Median error-versus-experiments curves of strategies from finished benchmark runs, one panel per run.

    python benchmarks/error_curves.py --out docs/response_vs_bisection.png \\
        noiseless=results/cmp0/bench.csv "noise 1e-4=results/cmp4/bench.csv"

Each `LABEL=CSV[,CSV...]` names `search.bench` outputs (their
`bench.traces.jsonl` sidecars are read); every strategy run at one budget
gets the median over seeds of the max gravity error of its estimate after
each experiment (a run that stopped early keeps its last estimate; infinite
before the first estimate, drawn as missing). A strategy run at several
budgets gets instead the median over seeds of its final error at each budget
("at budget k"), which is fair to strategies that plan for their budget
(bisection keeps one experiment for its refine step). The medians are
printed too.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
from pathlib import Path

import numpy as np


def median_traces(csv_paths: list[Path]) -> tuple[str, dict[str, np.ndarray]]:
    """(env, {label: median error per experiment or per budget}) of benchmark outputs."""
    rows = [r for path in csv_paths for r in csv.DictReader(path.open())]
    traces = {}
    for path in csv_paths:
        for line in path.with_suffix(".traces.jsonl").open():
            rec = json.loads(line)
            traces[tuple(rec["key"])] = rec["trace"]
    out: dict[str, np.ndarray] = {}
    for strategy in dict.fromkeys(r["strategy"] for r in rows):
        runs = [r for r in rows if r["strategy"] == strategy]
        budgets = sorted({int(r["budget"]) for r in runs})
        if len(budgets) > 1:
            final = np.full(max(budgets), math.inf)
            for b in budgets:
                final[b - 1] = np.median([float(r["max_gravity_error"]) for r in runs if int(r["budget"]) == b])
            out[f"{strategy} (at budget k)"] = final
            continue
        budget = budgets[0]
        m = np.full((len(runs), budget), math.inf)
        for i, r in enumerate(runs):
            t = traces[(r["strategy"], r["env"], r["seed"], r["budget"], r["env_options"])]
            if t:
                m[i, : len(t)] = t
                m[i, len(t) :] = t[-1]
        out[strategy] = np.median(m, axis=0)
    return rows[0]["env"], out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", metavar="LABEL=CSV[,CSV...]")
    parser.add_argument("--out", default="error_curves.png")
    args = parser.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(args.runs), figsize=(4.2 * len(args.runs), 3.4), squeeze=False)
    for ax, spec in zip(axes[0], args.runs, strict=True):
        label, _, path = spec.partition("=")
        env, curves = median_traces([Path(p) for p in path.split(",")])
        for strategy, med in curves.items():
            k = np.arange(1, len(med) + 1)
            shown = np.where(np.isfinite(med), med, np.nan)
            ax.semilogy(k, shown, marker=".", label=strategy)
            print(f"{label} {env} {strategy}: " + " ".join(f"{v:.1e}" for v in med))
        ax.set_title(f"{env}, {label}")
        ax.set_xlabel("experiments")
        ax.grid(True, which="both", alpha=0.3)
    axes[0][0].set_ylabel("median max |f_g - 1|")
    axes[0][0].legend()
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

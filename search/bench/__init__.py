"""Benchmark the search strategies against the analytic optimum (every factor 1.0).

`python -m search.bench` (or `oscid bench`) runs strategies x envs x seeds,
each run one strategy with one budget of experiments on one env, in a search
box drawn per seed, and writes next to `--out`:

- `bench.csv`: one row per run, appended as runs finish (a killed benchmark
  loses nothing; a rerun with the same `--out` skips the finished runs), and
  rewritten in a canonical order at the end, so the same seeds give the same
  file whatever the backend (wall time aside);
- `bench.traces.jsonl`: per run, the max gravity error |f_g - 1| of the
  best-so-far standing factors after each experiment;
- `bench.md`: a table per env (median and spread of `max_gravity_error`,
  experiments to 1e-2 and 1e-3 COCO-style, falls);
- `bench_error.png` (error versus experiments, median and quartiles over
  seeds) and `bench_ecdf.png` (ECDF of experiments to each target).

"Best so far" after k experiments is the strategy's estimate at that point:
its own (`best_at`, for grid and bisection) or else the base rule, the lowest
objective among the first k experiments that stood. Its error is infinite
until there is one.

The package: `box` (the per-seed search box), `record` (`RunSpec`,
`RunRow`: one typed CSV row), `plan` (the flags checked, the runs listed), `run` (one run, its error trace), `store`
(append, resume, canonical rewrite, sidecars), `report` (tables, figures),
`backends` (local, Ray) and `cli` (the command line).
"""

from search.bench.box import box_is_fair, draw_box
from search.bench.cli import main
from search.bench.record import TARGETS, RunRow, RunSpec, target_column
from search.bench.run import error_trace, first_met, run_one
from search.bench.store import BenchError, sidecar_paths

__all__ = [
    "TARGETS",
    "BenchError",
    "RunRow",
    "RunSpec",
    "box_is_fair",
    "draw_box",
    "error_trace",
    "first_met",
    "main",
    "run_one",
    "sidecar_paths",
    "target_column",
]

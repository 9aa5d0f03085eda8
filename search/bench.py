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
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from osc_env.checks import is_integer
from osc_env.cli import env_option
from search.base import Strategy

DEFAULT_STRATEGIES = ("grid", "bisection", "cmaes", "random", "least-squares")
DEFAULT_ENVS = ("OscId-1dof", "OscId-2dof", "OscId-3dof")
DEFAULT_SEEDS = 3
DEFAULT_BUDGET = 100
DEFAULT_OUT = "results/bench.csv"
TARGETS = (1e-2, 1e-3)

#: Where the per-seed box comes from: low in LOW_RANGE, high in HIGH_RANGE, per factor.
LOW_RANGE = (0.6, 0.9)
HIGH_RANGE = (1.6, 2.4)
#: 1.0 keeps at least this distance from the box centre and from every dyadic
#: point low + m (high - low) / 2^p, p <= FAIR_DEPTH (grid nodes, bisection midpoints).
FAIR_MARGIN = 1e-3
FAIR_DEPTH = 6

KEY_COLUMNS = ("strategy", "env", "seed", "budget", "env_options")
RUN_COLUMNS = (
    "experiments",
    "falls",
    "best_value",
    "best_fell",
    "max_gravity_error",
    "max_coriolis_error",
    "experiments_to_1e-2",
    "experiments_to_1e-3",
    "box_low",
    "box_high",
    "error",
)


def target_column(target: float) -> str:
    """The CSV column of experiments until `target` was met, e.g. `experiments_to_1e-2`."""
    return f"experiments_to_{target:.0e}".replace("e-0", "e-")


class BenchError(Exception):
    """A bad flag or an unusable output: reported as one line, exit code 2."""


# -- the search box ------------------------------------------------------------


def box_is_fair(low: np.ndarray, high: np.ndarray, *, margin: float = FAIR_MARGIN, depth: int = FAIR_DEPTH) -> bool:
    """Whether 1.0 keeps `margin` from the centre and every dyadic point of depth <= `depth` on each side.

    Args:
        low: (d,) lower bounds.
        high: (d,) upper bounds.
        margin: the distance 1.0 must keep.
        depth: dyadic depth p of the points low + m (high - low) / 2^p checked.
    """
    low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    for lo, hi in zip(low, high, strict=True):
        points = lo + np.arange(2**depth + 1) * (hi - lo) / 2**depth
        if np.min(np.abs(points - 1.0)) <= margin:
            return False
    return True


def draw_box(seed: int, n_factors: int) -> tuple[np.ndarray, np.ndarray]:
    """The search box of one seed, (n_factors,) low and high.

    Per factor low is uniform in [0.6, 0.9] and high in [1.6, 2.4], from a
    generator seeded by (seed, n_factors); boxes that put 1.0 within 1e-3 of
    the centre, a grid node or a bisection midpoint (dyadic points to depth
    6) are drawn again. Every strategy of a seed gets the same box.
    """
    if not is_integer(seed, 0):
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    if not is_integer(n_factors, 1):
        raise ValueError(f"n_factors must be an integer >= 1, got {n_factors!r}")
    rng = np.random.default_rng([int(seed), int(n_factors)])
    for _ in range(10_000):
        low = rng.uniform(*LOW_RANGE, size=n_factors)
        high = rng.uniform(*HIGH_RANGE, size=n_factors)
        if box_is_fair(low, high):
            return low, high
    raise RuntimeError(f"no fair box found for seed {seed}")  # pragma: no cover  (probability ~0)


# -- one run ---------------------------------------------------------------------


@dataclass(frozen=True)
class RunSpec:
    """One run of the benchmark."""

    strategy: str
    env: str
    seed: int
    budget: int
    env_options: dict[str, Any] = field(default_factory=dict)

    @property
    def options_json(self) -> str:
        return json.dumps(self.env_options, sort_keys=True, separators=(",", ":"))

    @property
    def key(self) -> tuple[str, str, str, str, str]:
        return (self.strategy, self.env, str(self.seed), str(self.budget), self.options_json)


def error_trace(strategy: Strategy) -> list[float]:
    """Max gravity error of the best-so-far factors after each experiment of a finished strategy.

    Best so far is `Strategy.best_at(k)`: the strategy's own estimate where it
    tracks one, else the lowest objective among the first k experiments that
    stood. Infinite while there is none.
    """
    n = strategy.n_links
    trace = []
    for k in range(1, len(strategy.history) + 1):
        b = strategy.best_at(k)
        trace.append(math.inf if b is None or b.fell else float(np.max(np.abs(b.factors[:n] - 1.0))))
    return trace


def first_met(trace: Sequence[float], target: float) -> int | None:
    """Experiments until the trace first reached `target` (1-based), None if never."""
    for k, err in enumerate(trace, start=1):
        if err <= target:
            return k
    return None


def run_one(spec: RunSpec, nthread: int | None = 1) -> tuple[dict[str, str], dict[str, Any]]:
    """Run one benchmark run; returns its CSV row (strings) and its trace record."""
    from osc_env import factor_names
    from search.base import make_strategy
    from search.objective import Objective

    objective = Objective(spec.env, env_kwargs=spec.env_options, nthread=nthread, seed=spec.seed)
    n = objective.n_links
    names = factor_names(n)
    low, high = draw_box(spec.seed, len(names))
    strategy = make_strategy(spec.strategy, n_links=n, low=low, high=high, budget=spec.budget, seed=spec.seed)
    t0 = time.perf_counter()
    try:
        result = strategy.optimize(objective)
    except Exception as exc:  # a run that fails is a result too (e.g. a solver refusing), never a lost benchmark
        return _failed_row(spec, names, low, high, objective, exc, time.perf_counter() - t0), {
            "key": list(spec.key),
            "trace": error_trace(strategy),
        }
    wall = time.perf_counter() - t0
    trace = error_trace(strategy)
    err = np.abs(result.best_factors - 1.0)
    row = dict(zip(KEY_COLUMNS, spec.key, strict=True))
    row.update(
        {
            "experiments": str(result.experiments),
            "falls": str(result.falls),
            "best_value": repr(float(result.best_value)),
            "best_fell": str(int(bool(_best_fell(result)))),
            "max_gravity_error": repr(float(err[:n].max())),
            "max_coriolis_error": repr(float(err[n:].max())) if len(names) > n else "",
            "box_low": json.dumps([float(v) for v in low]),
            "box_high": json.dumps([float(v) for v in high]),
            "error": "",
        }
    )
    for target in TARGETS:
        met = first_met(trace, target)
        row[target_column(target)] = "" if met is None else str(met)
    for name, f, e in zip(names, result.best_factors, err, strict=True):
        row[name] = repr(float(f))
        row[f"err_{name}"] = repr(float(e))
    row["wall_s"] = f"{wall:.3f}"
    return row, {"key": list(spec.key), "trace": trace}


def _failed_row(
    spec: RunSpec, names: list[str], low: np.ndarray, high: np.ndarray, objective: Any, exc: Exception, wall: float
) -> dict[str, str]:
    """The CSV row of a run whose strategy raised: no estimate, the error recorded."""
    row = dict(zip(KEY_COLUMNS, spec.key, strict=True))
    row.update({c: "" for c in RUN_COLUMNS})
    row.update(
        {
            "experiments": str(objective.experiments),
            "falls": str(objective.falls),
            "best_value": "inf",
            "best_fell": "1",
            "max_gravity_error": "inf",
            "box_low": json.dumps([float(v) for v in low]),
            "box_high": json.dumps([float(v) for v in high]),
            "error": " ".join(f"{type(exc).__name__}: {exc}".split()),
        }
    )
    for name in names:
        row[name] = row[f"err_{name}"] = ""
    row["wall_s"] = f"{wall:.3f}"
    return row


def _best_fell(result: Any) -> bool:
    for e in result.history:
        if np.array_equal(e.factors, result.best_factors) and e.value == result.best_value:
            return bool(e.fell)
    return True


# -- the results files -------------------------------------------------------------


def factor_columns(max_links: int) -> list[str]:
    """The factor and error columns for chains of up to `max_links` links."""
    from osc_env import factor_names

    names = factor_names(max_links)
    gravity = [c for c in names if c.startswith("f_g")]
    coriolis = [c for c in names if not c.startswith("f_g")]
    ordered = gravity + coriolis
    return ordered + [f"err_{c}" for c in ordered]


def header_for(max_links: int) -> list[str]:
    return [*KEY_COLUMNS, *RUN_COLUMNS, *factor_columns(max_links), "wall_s"]


def _links_in_header(header: Sequence[str]) -> int:
    return sum(1 for c in header if c.startswith("f_g"))


def sidecar_paths(out: Path) -> dict[str, Path]:
    """The files written next to the CSV."""
    stem = out.stem
    return {
        "traces": out.with_name(f"{stem}.traces.jsonl"),
        "md": out.with_name(f"{stem}.md"),
        "error_png": out.with_name(f"{stem}_error.png"),
        "ecdf_png": out.with_name(f"{stem}_ecdf.png"),
    }


def load_rows(out: Path) -> tuple[list[str] | None, dict[tuple[str, ...], dict[str, str]]]:
    """Finished runs in an existing CSV, by key; a torn last line (killed mid-write) is dropped."""
    if not out.exists():
        return None, {}
    try:
        text = out.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise BenchError(f"--out {str(out)!r} exists and is not a benchmark results file (not UTF-8 text)") from exc
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]
    reader = csv.DictReader(io.StringIO(text))
    header = list(reader.fieldnames or [])
    if header and (header[: len(KEY_COLUMNS)] != list(KEY_COLUMNS) or header[-1] != "wall_s"):
        raise BenchError(f"--out {str(out)!r} exists and is not a benchmark results file (header {header[:5]}...)")
    rows: dict[tuple[str, ...], dict[str, str]] = {}
    for row in reader:
        if any(row.get(c) is None for c in header) or None in row:
            continue
        rows[tuple(row[c] for c in KEY_COLUMNS)] = row
    return header or None, rows


def load_traces(path: Path) -> dict[tuple[str, ...], list[float]]:
    traces: dict[tuple[str, ...], list[float]] = {}
    if not path.exists():
        return traces
    for line in path.read_text().splitlines():
        try:
            rec = json.loads(line)
            traces[tuple(str(k) for k in rec["key"])] = [float(v) for v in rec["trace"]]
        except (ValueError, KeyError, TypeError):
            continue  # a torn line from a killed run
    return traces


def _order(key: tuple[str, ...], env_rank: dict[str, int], strategy_rank: dict[str, int]) -> tuple[Any, ...]:
    strategy, env, seed, budget, options = key
    return (
        env_rank.get(env, len(env_rank)),
        env,
        options,
        int(budget),
        strategy_rank.get(strategy, len(strategy_rank)),
        strategy,
        int(seed),
    )


def write_canonical(
    out: Path,
    header: list[str],
    rows: dict[tuple[str, ...], dict[str, str]],
    traces: dict[tuple[str, ...], list[float]],
    *,
    envs: Sequence[str],
    strategies: Sequence[str],
) -> None:
    """Rewrite the CSV and traces atomically, in a fixed order (envs, options, budget, strategies, seeds)."""
    env_rank = {e: i for i, e in enumerate(envs)}
    strategy_rank = {s: i for i, s in enumerate(strategies)}
    keys = sorted(rows, key=lambda k: _order(k, env_rank, strategy_rank))
    tmp = out.with_name(out.name + ".tmp")
    with tmp.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header, restval="", lineterminator="\n")
        writer.writeheader()
        for k in keys:
            writer.writerow({c: rows[k].get(c, "") for c in header})
    os.replace(tmp, out)
    tpath = sidecar_paths(out)["traces"]
    ttmp = tpath.with_name(tpath.name + ".tmp")
    with ttmp.open("w") as fh:
        for k in keys:
            if k in traces:
                fh.write(json.dumps({"key": list(k), "trace": traces[k]}) + "\n")
    os.replace(ttmp, tpath)


class ResultsWriter:
    """Appends finished runs: the trace first, then the CSV row, which marks the run done."""

    def __init__(self, out: Path, header: list[str]) -> None:
        self.out, self.header = out, header
        self.traces_path = sidecar_paths(out)["traces"]

    def write(self, row: dict[str, str], trace: dict[str, Any]) -> None:
        with self.traces_path.open("a") as fh:
            fh.write(json.dumps(trace) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        buf = io.StringIO()
        csv.DictWriter(buf, fieldnames=self.header, restval="", lineterminator="\n").writerow(
            {c: row.get(c, "") for c in self.header}
        )
        with self.out.open("a", newline="") as fh:
            fh.write(buf.getvalue())
            fh.flush()
            os.fsync(fh.fileno())


# -- summaries -----------------------------------------------------------------------


def _num(s: str) -> float:
    return float(s) if s not in ("", None) else math.nan


def summarize(rows: Iterable[dict[str, str]], *, envs: Sequence[str], strategies: Sequence[str]) -> str:
    """The markdown tables, one per env (and env options / budget)."""
    groups: dict[tuple[str, str, str], dict[str, list[dict[str, str]]]] = {}
    for r in rows:
        groups.setdefault((r["env"], r["env_options"], r["budget"]), {}).setdefault(r["strategy"], []).append(r)
    env_rank = {e: i for i, e in enumerate(envs)}
    parts = []
    for env, options, budget in sorted(groups, key=lambda g: (env_rank.get(g[0], 99), g[0], g[1], int(g[2]))):
        title = f"### {env}, budget {budget} experiments per run"
        if options != "{}":
            title += f", env options `{options}`"
        lines = [
            title,
            "",
            "| strategy | seeds | max gravity error: median [min, max] | to 1e-2: met, median exp., ERT "
            "| to 1e-3: met, median exp., ERT | falls: median [min, max] | max Coriolis error: median | "
            "experiments: median | wall s: median |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        by_strategy = groups[(env, options, budget)]
        order = [s for s in strategies if s in by_strategy] + sorted(set(by_strategy) - set(strategies))
        for s in order:
            rs = by_strategy[s]
            errs = np.array([_num(r["max_gravity_error"]) for r in rs])
            falls = np.array([_num(r["falls"]) for r in rs])
            used = np.array([_num(r["experiments"]) for r in rs])
            failed = sum(1 for r in rs if r.get("error"))
            seeds = f"{len(rs)} ({failed} failed)" if failed else str(len(rs))
            cells = [s, seeds, f"{np.median(errs):.2e} [{errs.min():.1e}, {errs.max():.1e}]"]
            for target in TARGETS:
                col = target_column(target)
                met = np.array([_num(r[col]) for r in rs])
                ok = ~np.isnan(met)
                if ok.any():
                    # COCO's expected running time: all experiments spent (to the
                    # target, or the whole run when missed) over the successes.
                    ert = (met[ok].sum() + used[~ok].sum()) / ok.sum()
                    cells.append(f"{ok.sum()}/{len(rs)}, {np.median(met[ok]):.0f}, {ert:.0f}")
                else:
                    cells.append(f"0/{len(rs)}, -, -")
            cells.append(f"{np.median(falls):.0f} [{falls.min():.0f}, {falls.max():.0f}]")
            cor = np.array([_num(r["max_coriolis_error"]) for r in rs])
            cells.append("-" if np.isnan(cor).all() else f"{np.nanmedian(cor):.2f}")
            cells.append(f"{np.median(used):.0f}")
            cells.append(f"{np.median([_num(r['wall_s']) for r in rs]):.1f}")
            lines.append("| " + " | ".join(cells) + " |")
        parts.append("\n".join(lines))
    note = (
        "Max gravity error: max over gravity factors of |f_g - 1| of the factors each run returned. "
        "To 1e-k: runs (seeds) whose best-so-far standing factors reached that error, the median "
        "experiments they needed, and COCO's expected running time (experiments spent by all runs "
        "until success or budget, over successes). Coriolis factors are weakly identifiable "
        "(METHOD.md section 5): their error is reported, not targeted. A failed run (the strategy "
        "raised, its message in the CSV's error column) counts as error inf."
    )
    return "\n\n".join(parts) + "\n\n" + note + "\n"


def plot(
    rows: Sequence[dict[str, str]],
    traces: dict[tuple[str, ...], list[float]],
    *,
    envs: Sequence[str],
    strategies: Sequence[str],
    error_png: Path,
    ecdf_png: Path,
) -> None:
    """Error versus experiments (median, quartiles over seeds) per env, and the ECDF of experiments to target."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    env_list = [e for e in envs if any(r["env"] == e for r in rows)] or sorted({r["env"] for r in rows})
    colours = {s: f"C{i}" for i, s in enumerate(strategies)}
    fig, axes = plt.subplots(1, len(env_list), figsize=(4.5 * len(env_list), 3.8), squeeze=False)
    for ax, env in zip(axes[0], env_list, strict=True):
        for s in strategies:
            ts = [traces.get(tuple(r[c] for c in KEY_COLUMNS)) for r in rows if r["env"] == env and r["strategy"] == s]
            ts = [t for t in ts if t]
            if not ts:
                continue
            length = max(len(t) for t in ts)
            # A run that stopped early keeps its last error.
            m = np.array([t + [t[-1]] * (length - len(t)) for t in ts], dtype=float)
            m = np.where(np.isfinite(m), m, np.nan)
            x = np.arange(1, length + 1)
            with np.errstate(all="ignore"), _quiet_nan():
                q1, med, q3 = np.nanpercentile(m, [25, 50, 75], axis=0)
            ax.plot(x, med, color=colours[s], label=s)
            ax.fill_between(x, q1, q3, color=colours[s], alpha=0.2)
        for target in TARGETS:
            ax.axhline(target, color="grey", lw=0.6, ls=":")
        ax.set_yscale("log")
        ax.set_title(env)
        ax.set_xlabel("experiments")
        ax.set_ylabel("max |f_g - 1| of best so far")
        ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(error_png, dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(TARGETS), figsize=(4.5 * len(TARGETS), 3.8), squeeze=False)
    for ax, target in zip(axes[0], TARGETS, strict=True):
        col = target_column(target)
        for s in strategies:
            rs = [r for r in rows if r["strategy"] == s]
            if not rs:
                continue
            met = np.sort([_num(r[col]) for r in rs if r[col] != ""])
            budget = max(int(r["budget"]) for r in rs)
            x = np.concatenate([[0], met, [budget]])
            y = np.concatenate([[0], np.arange(1, len(met) + 1), [len(met)]]) / len(rs)
            ax.step(x, y, where="post", color=colours[s], label=s)
        ax.set_ylim(0, 1.02)
        ax.set_title(f"target max |f_g - 1| <= {target:g}, all envs")
        ax.set_xlabel("experiments")
        ax.set_ylabel("fraction of runs")
        ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(ecdf_png, dpi=110)
    plt.close(fig)


class _quiet_nan:
    def __enter__(self) -> None:
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc: object) -> None:
        self._w.__exit__(*exc)


# -- backends --------------------------------------------------------------------------


def _run_local(todo: list[RunSpec], workers: int, on_done: Callable[[dict[str, str], dict[str, Any]], None]) -> None:
    if workers == 1:
        for spec in todo:
            on_done(*run_one(spec, nthread=1))
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as pool:
        pending = {pool.submit(run_one, spec, 1) for spec in todo}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                on_done(*fut.result())


def _ray_task(spec: RunSpec) -> tuple[dict[str, str], dict[str, Any]]:
    return run_one(spec, nthread=1)


def _run_ray(
    todo: list[RunSpec],
    workers: int,
    address: str | None,
    on_done: Callable[[dict[str, str], dict[str, Any]], None],
) -> None:
    import ray

    root = str(Path(__file__).resolve().parent.parent)
    started = False
    if not ray.is_initialized():
        if address:
            import osc_env
            import search

            modules = [str(Path(osc_env.__file__).parent), str(Path(search.__file__).parent)]
            ray.init(address=address, runtime_env={"py_modules": modules}, log_to_driver=False)
        else:
            # Local workers import the project from the same tree as the driver.
            path = os.environ.get("PYTHONPATH")
            os.environ["PYTHONPATH"] = root + (os.pathsep + path if path else "")
            try:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            finally:  # the local cluster has taken its copy of the environment
                if path is None:
                    del os.environ["PYTHONPATH"]
                else:
                    os.environ["PYTHONPATH"] = path
        started = True
    try:
        task = ray.remote(num_cpus=1)(_ray_task)
        refs = [task.remote(spec) for spec in todo]
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            on_done(*ray.get(done[0]))
    finally:
        if started:
            ray.shutdown()


# -- command line ------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise BenchError(message)


def _names(values: list[str] | None) -> list[str] | None:
    if values is None:
        return None
    out = [v.strip() for item in values for v in item.split(",") if v.strip()]
    return out


def build_parser() -> argparse.ArgumentParser:
    """The `bench` command line."""
    p = _Parser(
        prog="oscid bench",
        description="Run search strategies x envs x seeds against the analytic optimum (every factor 1.0).",
    )
    p.add_argument(
        "--strategies",
        nargs="+",
        metavar="NAME",
        help=f"strategies, space or comma separated (default: {','.join(DEFAULT_STRATEGIES)})",
    )
    p.add_argument(
        "--envs", nargs="+", metavar="ID", help=f"env ids, space or comma separated (default: {','.join(DEFAULT_ENVS)})"
    )
    p.add_argument(
        "--seeds", type=int, default=DEFAULT_SEEDS, metavar="N", help="seeds 0 .. N-1 (default: %(default)s)"
    )
    p.add_argument(
        "--budget", type=int, default=DEFAULT_BUDGET, metavar="N", help="experiments per run (default: %(default)s)"
    )
    p.add_argument("--out", default=DEFAULT_OUT, metavar="PATH", help="results CSV (default: %(default)s)")
    p.add_argument("--backend", choices=("local", "ray"), default="local", help="where runs execute (default: local)")
    p.add_argument(
        "--ray-address", default=None, metavar="ADDR", help="Ray cluster to join (default: start a local one)"
    )
    p.add_argument("--workers", type=int, default=None, metavar="N", help="parallel runs (default: os.cpu_count())")
    p.add_argument(
        "--env-option",
        action="append",
        type=env_option,
        default=[],
        metavar="KEY=VALUE",
        help="gym.make option for every env, VALUE parsed as JSON else a string; repeatable",
    )
    p.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="L",
        help="noise level: angle_noise L rad, rate_noise 10 L rad/s, torque_noise 100 L N m (default 0)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the matplotlib figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table on stdout")
    return p


@dataclass
class _Plan:
    strategies: list[str]
    envs: list[str]
    specs: list[RunSpec]
    max_links: int
    out: Path


NOISE_SCALES = {"angle_noise": 1.0, "rate_noise": 10.0, "torque_noise": 100.0}


def noise_options(level: float, options: dict[str, Any]) -> dict[str, float]:
    """The env options of `--noise L`: readings in rad and rad/s, torques in N m.

    The scales make L = 1e-4 a modest encoder (1e-4 rad, 1e-3 rad/s) with
    1e-2 N m of torque noise; the oscillation experiment applies all three,
    the excitation baselines record them.
    """
    if not (math.isfinite(level) and level >= 0):
        raise BenchError(f"--noise must be a finite level >= 0, got {level}")
    if level == 0:
        return {}
    clash = sorted(set(NOISE_SCALES) & set(options))
    if clash:
        raise BenchError(f"--noise sets {clash}; do not also give them as --env-option")
    return {name: scale * level for name, scale in NOISE_SCALES.items()}


def _plan(args: argparse.Namespace) -> _Plan:
    import gymnasium as gym

    import osc_env
    import search.strategies  # noqa: F401  (registers the built-in strategies)
    from search.base import LAZY_STRATEGIES, STRATEGIES

    strategies = _names(args.strategies) or list(DEFAULT_STRATEGIES)
    envs = _names(args.envs) or list(DEFAULT_ENVS)
    known = set(STRATEGIES) | set(LAZY_STRATEGIES)
    for s in strategies:
        if s not in known:
            raise BenchError(f"unknown strategy {s!r}; choose from {', '.join(sorted(known))}")
        if s not in STRATEGIES:
            import importlib

            try:
                importlib.import_module(LAZY_STRATEGIES[s])
            except ImportError as exc:
                raise BenchError(f"strategy {s!r} needs an optional extra that is not installed: {exc}") from exc
    if args.seeds < 1:
        raise BenchError(f"--seeds must be >= 1, got {args.seeds}")
    if args.budget < 1:
        raise BenchError(f"--budget must be >= 1, got {args.budget}")
    if args.workers is not None and args.workers < 1:
        raise BenchError(f"--workers must be >= 1, got {args.workers}")
    options = dict(args.env_option)
    options.update(noise_options(args.noise, options))
    max_links = 1
    for e in envs:
        if e not in gym.registry:
            raise BenchError(f"unknown env {e!r}; registered OscId envs: {', '.join(sorted(osc_env.ENV_IDS))}")
        try:
            env = gym.make(e, **options)
        except (ValueError, TypeError) as exc:
            raise BenchError(f"env {e!r} rejects --env-option {options}: {exc}") from exc
        from osc_env.env import OscIdEnv

        if not isinstance(env.unwrapped, OscIdEnv):
            env.close()
            raise BenchError(f"env {e!r} is not a one-experiment OscId env; choose from {', '.join(osc_env.ENV_IDS)}")
        max_links = max(max_links, int(env.unwrapped.n_links))
        env.close()
    out = Path(args.out)
    _check_writable(out)
    specs = [
        RunSpec(s, e, seed, args.budget, options)
        for e in envs
        for s in dict.fromkeys(strategies)
        for seed in range(args.seeds)
    ]
    return _Plan(list(dict.fromkeys(strategies)), list(dict.fromkeys(envs)), specs, max_links, out)


def _check_writable(out: Path) -> None:
    if out.exists() and out.is_dir():
        raise BenchError(f"--out {str(out)!r} is a directory; give a file path such as {DEFAULT_OUT}")
    load_rows(out)  # a foreign or corrupted file is refused before anything is written beside it
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with out.open("a"):
            pass
        with sidecar_paths(out)["traces"].open("a"):
            pass
    except OSError as exc:
        raise BenchError(f"--out {str(out)!r} is not writable: {exc.strerror or exc}") from exc


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit code (2 for bad flags or an unusable `--out`)."""
    try:
        args = build_parser().parse_args(argv)
        plan = _plan(args)
        return _execute(args, plan)
    except BenchError as exc:
        print(f"oscid bench: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)


def _execute(args: argparse.Namespace, plan: _Plan) -> int:
    from tqdm import tqdm

    out = plan.out
    header, rows = load_rows(out)
    traces = load_traces(sidecar_paths(out)["traces"])
    max_links = max(plan.max_links, _links_in_header(header) if header else 1)
    header = header_for(max_links)
    traces = {k: v for k, v in traces.items() if k in rows}
    # Start from a clean file: drops a torn line and widens the header if needed.
    write_canonical(out, header, rows, traces, envs=plan.envs, strategies=plan.strategies)
    todo = [s for s in plan.specs if s.key not in rows]
    skipped = len(plan.specs) - len(todo)
    writer = ResultsWriter(out, header)
    workers = args.workers or os.cpu_count() or 1
    bar = tqdm(total=len(plan.specs), initial=skipped, desc="bench", unit="run", file=sys.stderr, disable=args.quiet)

    def on_done(row: dict[str, str], trace: dict[str, Any]) -> None:
        writer.write(row, trace)
        key = tuple(row[c] for c in KEY_COLUMNS)
        rows[key] = row
        traces[key] = trace["trace"]
        bar.set_postfix_str(f"{row['strategy']} {row['env']} seed {row['seed']}", refresh=False)
        bar.update(1)

    try:
        if todo:
            if args.backend == "ray":
                try:
                    import ray  # noqa: F401
                except ImportError as exc:
                    raise BenchError("--backend ray needs the optional extra: pip install 'oscid[ray]'") from exc
                _run_ray(todo, workers, args.ray_address, on_done)
            else:
                _run_local(todo, workers, on_done)
    finally:
        bar.close()
    write_canonical(out, header, rows, traces, envs=plan.envs, strategies=plan.strategies)
    wanted = {s.key for s in plan.specs}
    mine = [rows[k] for k in sorted(wanted, key=lambda k: _order(k, {}, {})) if k in rows]
    paths = sidecar_paths(out)
    table = summarize(mine, envs=plan.envs, strategies=plan.strategies)
    paths["md"].write_text(
        f"# Benchmark: {', '.join(plan.strategies)} on {', '.join(plan.envs)}\n\n"
        f"{len(mine)} runs, seeds 0..{args.seeds - 1}, results in `{out.name}`.\n\n{table}"
    )
    if not args.no_plots:
        plot(
            mine,
            traces,
            envs=plan.envs,
            strategies=plan.strategies,
            error_png=paths["error_png"],
            ecdf_png=paths["ecdf_png"],
        )
    if not args.quiet:
        print(table)
        print(
            f"wrote {out} ({len(mine)} runs, {skipped} already done), {paths['md'].name}"
            + ("" if args.no_plots else f", {paths['error_png'].name}, {paths['ecdf_png'].name}")
        )
    failed = [r for r in mine if r.get("error")]
    for r in failed:
        print(f"oscid bench: run failed: {r['strategy']} {r['env']} seed {r['seed']}: {r['error']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

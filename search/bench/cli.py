"""The `oscid bench` command line (`python -m search.bench`): plan the runs, execute them, write the reports."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Iterator
from typing import IO, Any

from osc_env.plant.config import ENGINES
from oscid.options import env_option
from search.bench.backends import run_local, run_ray
from search.bench.box import draw_box
from search.bench.plan import (
    DEFAULT_BUDGET,
    DEFAULT_ENVS,
    DEFAULT_OUT,
    DEFAULT_SEEDS,
    DEFAULT_STRATEGIES,
    Plan,
    check_ray,
    make_plan,
    noise_options,
)
from search.bench.record import Key, RunRow, RunSpec, chain_factor_names, factor_names_in_header, header_for
from search.bench.report import plot, summarize
from search.bench.store import (
    BenchError,
    OutLock,
    ResultsWriter,
    atomic_path,
    atomic_write,
    load_records,
    load_traces,
    order,
    os_error,
    sidecar_paths,
    write_canonical,
)

__all__ = ["DEFAULT_STRATEGIES", "build_parser", "main", "noise_options"]


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise BenchError(message)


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
    p.add_argument(
        "--engine",
        choices=ENGINES,
        default="mujoco",
        help="what steps the plant: mujoco (the reference) or compiled (osc_env.chain.compiled, the same equations, "
        "faster); recorded in env_options when not mujoco (default: %(default)s)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip the matplotlib figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no table on stdout")
    return p


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit code (2 for bad flags or an unusable `--out`)."""
    try:
        args = build_parser().parse_args(argv)
        plan = make_plan(args)
        if args.backend == "ray":
            check_ray(args.ray_address)
        plan.out.parent.mkdir(parents=True, exist_ok=True)
        with OutLock(plan.out):
            return _execute(args, plan)
    except OSError as exc:  # a full disk, a name too long, a directory in the way: nothing half-written
        print(f"oscid bench: error: {os_error(exc, '--out')}", file=sys.stderr)
        return 2
    except BenchError as exc:
        print(f"oscid bench: error: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except KeyboardInterrupt:  # Ctrl-C before any run started (the runs' own are handled in _execute)
        print("oscid bench: interrupted before any run started; nothing written", file=sys.stderr)
        return 130


def _execute(args: argparse.Namespace, plan: Plan) -> int:
    from tqdm import tqdm

    out = plan.out
    header, rows = load_records(out)
    traces = load_traces(sidecar_paths(out)["traces"])
    known = factor_names_in_header(header) if header else []
    max_links = max(plan.max_links, sum(1 for c in known if c.startswith("f_g")))
    chain = chain_factor_names(max_links) if max_links else []
    header = header_for(chain + [c for c in [*known, *plan.arm_factors] if c not in chain])
    traces = {k: v for k, v in traces.items() if k in rows}
    # Start from a clean file: drops a torn line and widens the header if needed.
    write_canonical(out, header, rows, traces, envs=plan.envs, strategies=plan.strategies)
    # A failed run is never done: it runs again (its old row is replaced when the new one lands); so is a row
    # that is not what this code runs under its key (another search box or other factors: a code change).
    stale = {s.key for s in plan.specs if s.key in rows and not _is_this_run(rows[s.key], s, plan)}
    todo = [s for s in plan.specs if s.key not in rows or rows[s.key].failed or s.key in stale]
    retried = sum(1 for s in todo if s.key in rows and s.key not in stale)
    skipped = len(plan.specs) - len(todo)
    writer = ResultsWriter(out, header)
    workers = args.workers or os.cpu_count() or 1
    bar = tqdm(total=len(plan.specs), initial=skipped, desc="bench", unit="run", file=sys.stderr, disable=args.quiet)

    def on_done(record: RunRow, trace: dict[str, Any]) -> None:
        with _interrupts(defer=True):  # the file and `rows` agree when Ctrl-C lands
            writer.write(record, trace)
            rows[record.key] = record
            traces[record.key] = trace["trace"]
        spec = record.spec
        bar.set_postfix_str(f"{spec.strategy} {spec.env} seed {spec.seed}", refresh=False)
        bar.update(1)

    interrupted = False
    try:
        if todo:
            if args.backend == "ray":
                run_ray(todo, workers, args.ray_address, on_done, quiet=args.quiet)
            else:
                run_local(todo, workers, on_done)
    except KeyboardInterrupt:  # Ctrl-C: the finished runs are saved; report them
        interrupted = True
    finally:
        bar.close()
    with _interrupts(defer=False):  # a second Ctrl-C would leave the reports half-written
        write_canonical(out, header, rows, traces, envs=plan.envs, strategies=plan.strategies)
        wanted = {s.key for s in plan.specs}
        mine = [rows[k] for k in sorted(wanted, key=lambda k: order(k, {}, {})) if k in rows]
        _report(args, plan, mine, traces, skipped, retried, len(stale), interrupted=interrupted)
    if interrupted:
        saved = f"{len(mine)} run{'' if len(mine) == 1 else 's'} saved"
        print(f"oscid bench: interrupted: {saved}; rerun to resume", file=sys.stderr)
        return 130
    return 0


def _is_this_run(row: RunRow, spec: RunSpec, plan: Plan) -> bool:
    """Whether a finished row is the run `spec` would be now: the same search box (`draw_box` of its seed) and,
    unless it failed, the env's factor names."""
    names = plan.factor_names.get(spec.env)
    if names is None:
        return True
    low, high = draw_box(spec.seed, len(names))
    same_box = row.box_low == [float(v) for v in low] and row.box_high == [float(v) for v in high]
    return same_box and (row.failed or sorted(row.factors) == sorted(names))


@contextlib.contextmanager
def _interrupts(*, defer: bool) -> Iterator[None]:
    """Hold Ctrl-C off the block (main thread only): `defer` raises it when the block ends, else it is ignored."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []

    def hold(signum: int, frame: object) -> None:
        caught.append(signum)

    previous = signal.signal(signal.SIGINT, hold)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if defer and caught:
        raise KeyboardInterrupt


def _report(
    args: argparse.Namespace,
    plan: Plan,
    mine: list[RunRow],
    traces: dict[Key, list[float]],
    skipped: int,
    retried: int,
    stale: int = 0,
    *,
    interrupted: bool = False,
) -> None:
    """Write the markdown table and the figures next to the CSV; print the table and the failed runs."""
    out = plan.out
    paths = sidecar_paths(out)
    table = summarize(mine, envs=plan.envs, strategies=plan.strategies)
    figures = (
        ""
        if args.no_plots
        else f"\n![error versus experiments]({paths['error_png'].name})\n\n"
        f"![experiments to each target (ECDF)]({paths['ecdf_png'].name})\n"
    )
    text = (
        f"# Benchmark: {', '.join(plan.strategies)} on {', '.join(plan.envs)}\n\n"
        f"{len(mine)} runs, seeds 0..{args.seeds - 1}, results in `{out.name}`.\n\n{table}{figures}"
    )

    def markdown(fh: IO[str]) -> None:
        fh.write(text)

    atomic_write(paths["md"], markdown)
    if not args.no_plots:
        with atomic_path(paths["error_png"]) as error_png, atomic_path(paths["ecdf_png"]) as ecdf_png:
            plot(mine, traces, envs=plan.envs, strategies=plan.strategies, error_png=error_png, ecdf_png=ecdf_png)
    if interrupted:  # one line, from the caller
        return
    if not args.quiet:
        print(table)
        print(
            f"wrote {out} ({len(mine)} runs, {skipped} already done, {retried} retried after failing"
            + (f", {stale} rerun: their box or factors are not this code's" if stale else "")
            + "), "
            f"{paths['md'].name}" + ("" if args.no_plots else f", {paths['error_png'].name}, {paths['ecdf_png'].name}")
        )
    for r in mine:
        if r.failed:
            s = r.spec
            print(f"oscid bench: run failed: {s.strategy} {s.env} seed {s.seed}: {r.error}", file=sys.stderr)


if __name__ == "__main__":
    raise SystemExit(main())

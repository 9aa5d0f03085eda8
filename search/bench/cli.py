"""The `oscid bench` command line (`python -m search.bench`): plan the runs, execute them, write the reports."""

from __future__ import annotations

import argparse
import importlib.util
import math
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from osc_env.plant.config import ENGINES
from oscid.options import env_option
from search.bench.backends import run_local, run_ray
from search.bench.record import Key, RunRecord, RunSpec, chain_factor_names, factor_names_in_header, header_for
from search.bench.report import plot, summarize
from search.bench.store import (
    BenchError,
    OutLock,
    ResultsWriter,
    atomic_path,
    atomic_write,
    check_out,
    load_records,
    load_traces,
    order,
    os_error,
    sidecar_paths,
    write_canonical,
)
from search.registry import STRATEGIES, install_hint, load, missing_extra, names

DEFAULT_STRATEGIES = ("grid", "bisection", "cmaes", "random", "response-fit", "secant", "least-squares")
DEFAULT_ENVS = ("OscId-1dof", "OscId-2dof", "OscId-3dof")
DEFAULT_SEEDS = 3
DEFAULT_BUDGET = 100
DEFAULT_OUT = "results/bench.csv"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise BenchError(message)


#: Upper bounds on the sizes a flag can ask for (memory and time grow with them).
MAX_SEEDS = 1000
MAX_BUDGET = 100_000
MAX_WORKERS = 1024
#: Seconds for a TCP connect to `--ray-address` (then `ray.init` gets `backends.RAY_INIT_TIMEOUT_S`).
RAY_CONNECT_TIMEOUT_S = 5.0


def _names(flag: str, values: list[str] | None, default: tuple[str, ...]) -> list[str]:
    """Names given space or comma separated, duplicates dropped in order; the default when the flag is absent."""
    if values is None:
        return list(default)
    out = [v.strip() for item in values for v in item.split(",") if v.strip()]
    if not out:
        raise BenchError(f"{flag} is empty; give at least one name (default: {','.join(default)})")
    return list(dict.fromkeys(out))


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


@dataclass
class _Plan:
    strategies: list[str]
    envs: list[str]
    specs: list[RunSpec]
    max_links: int
    arm_factors: list[str]  # the serial arms' factor (body) names, in env order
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


def _applies(strategy: str, space: Any) -> str:
    """Why `strategy` cannot search `space` (its constructor's ValueError, e.g. a planar-chain baseline on an arm),
    or "" when it can."""
    import numpy as np

    from search.registry import make_strategy

    low, high = np.full(space.dim, 0.8), np.full(space.dim, 1.6)
    try:
        make_strategy(strategy, space=space, low=low, high=high, budget=1, seed=0)
    except ValueError as exc:
        return str(exc)
    return ""


def _plan(args: argparse.Namespace) -> _Plan:
    import gymnasium as gym

    import osc_env
    from osc_env.envs.arm import OscIdArmEnv
    from osc_env.envs.chain import OscIdEnv

    osc_env.register_envs()
    strategies = _names("--strategies", args.strategies, DEFAULT_STRATEGIES)
    envs = _names("--envs", args.envs, DEFAULT_ENVS)
    for s in strategies:
        if s not in STRATEGIES:
            raise BenchError(f"unknown strategy {s!r}; choose from {', '.join(sorted(names()))}")
        why = missing_extra(s)
        if why:
            others = [t for t in strategies if t in STRATEGIES and not missing_extra(t)]
            hint = f"; or leave it out: --strategies {','.join(others)}" if args.strategies is None and others else ""
            raise BenchError(why + hint)
        try:
            load(s)
        except ImportError as exc:
            raise BenchError(f"strategy {s!r} cannot be imported: {' '.join(str(exc).split())}") from exc
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise BenchError(f"--seeds must be in [1, {MAX_SEEDS}], got {args.seeds}")
    if not 1 <= args.budget <= MAX_BUDGET:
        raise BenchError(f"--budget must be in [1, {MAX_BUDGET}] experiments, got {args.budget}")
    if args.workers is not None and not 1 <= args.workers <= MAX_WORKERS:
        raise BenchError(f"--workers must be in [1, {MAX_WORKERS}], got {args.workers}")
    if args.ray_address is not None and args.backend != "ray":
        raise BenchError("--ray-address needs --backend ray")
    options = dict(args.env_option)
    options.update(noise_options(args.noise, options))
    if args.engine != "mujoco":
        if "engine" in options:
            raise BenchError("--engine sets engine; do not also give it as --env-option")
        options["engine"] = args.engine
    max_links = 0
    known_ids = ", ".join(sorted([*osc_env.ENV_IDS, *osc_env.ARM_ENV_IDS]))
    arm_factors: list[str] = []
    spaces: dict[str, Any] = {}
    for e in envs:
        if e not in gym.registry:
            raise BenchError(f"unknown env {e!r}; registered OscId envs: {known_ids}")
        try:
            env = gym.make(e, **options)
        except (ValueError, TypeError) as exc:
            raise BenchError(f"env {e!r} rejects --env-option {options}: {exc}") from exc
        u = env.unwrapped
        if isinstance(u, OscIdArmEnv):
            arm_factors.extend(u.factor_names)
        elif isinstance(u, OscIdEnv):
            max_links = max(max_links, int(u.n_links))
        else:
            env.close()
            raise BenchError(f"env {e!r} is not a one-experiment OscId env; choose from {known_ids}")
        spaces[e] = u.experiment.space
        env.close()
    out = Path(args.out)
    check_out(out, DEFAULT_OUT)
    applies = {(s, e): _applies(s, spaces[e]) for e in envs for s in strategies}
    for (s, e), why in applies.items():
        if why:
            print(f"oscid bench: {s} does not apply to {e}, skipped: {why}", file=sys.stderr)
    specs = [
        RunSpec(s, e, seed, args.budget, options)
        for e in envs
        for s in strategies
        if not applies[s, e]
        for seed in range(args.seeds)
    ]
    if not specs:
        raise BenchError(f"none of the strategies {strategies} applies to the envs {envs}")
    return _Plan(strategies, envs, specs, max_links, arm_factors, out)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; returns the exit code (2 for bad flags or an unusable `--out`)."""
    try:
        args = build_parser().parse_args(argv)
        plan = _plan(args)
        if args.backend == "ray":
            _check_ray(args.ray_address)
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


def _execute(args: argparse.Namespace, plan: _Plan) -> int:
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
    # A failed run is never done: it runs again (its old row is replaced when the new one lands).
    todo = [s for s in plan.specs if s.key not in rows or rows[s.key].failed]
    retried = sum(1 for s in todo if s.key in rows)
    skipped = len(plan.specs) - len(todo)
    writer = ResultsWriter(out, header)
    workers = args.workers or os.cpu_count() or 1
    bar = tqdm(total=len(plan.specs), initial=skipped, desc="bench", unit="run", file=sys.stderr, disable=args.quiet)

    def on_done(record: RunRecord, trace: dict[str, Any]) -> None:
        writer.write(record, trace)
        rows[record.key] = record
        traces[record.key] = trace["trace"]
        spec = record.spec
        bar.set_postfix_str(f"{spec.strategy} {spec.env} seed {spec.seed}", refresh=False)
        bar.update(1)

    try:
        if todo:
            if args.backend == "ray":
                run_ray(todo, workers, args.ray_address, on_done)
            else:
                run_local(todo, workers, on_done)
    finally:
        bar.close()
    write_canonical(out, header, rows, traces, envs=plan.envs, strategies=plan.strategies)
    wanted = {s.key for s in plan.specs}
    mine = [rows[k] for k in sorted(wanted, key=lambda k: order(k, {}, {})) if k in rows]
    _report(args, plan, mine, traces, skipped, retried)
    return 0


def _report(
    args: argparse.Namespace,
    plan: _Plan,
    mine: list[RunRecord],
    traces: dict[Key, list[float]],
    skipped: int,
    retried: int,
) -> None:
    """Write the markdown table and the figures next to the CSV; print the table and the failed runs."""
    out = plan.out
    paths = sidecar_paths(out)
    table = summarize(mine, envs=plan.envs, strategies=plan.strategies)
    text = (
        f"# Benchmark: {', '.join(plan.strategies)} on {', '.join(plan.envs)}\n\n"
        f"{len(mine)} runs, seeds 0..{args.seeds - 1}, results in `{out.name}`.\n\n{table}"
    )

    def markdown(fh: IO[str]) -> None:
        fh.write(text)

    atomic_write(paths["md"], markdown)
    if not args.no_plots:
        with atomic_path(paths["error_png"]) as error_png, atomic_path(paths["ecdf_png"]) as ecdf_png:
            plot(mine, traces, envs=plan.envs, strategies=plan.strategies, error_png=error_png, ecdf_png=ecdf_png)
    if not args.quiet:
        print(table)
        print(
            f"wrote {out} ({len(mine)} runs, {skipped} already done, {retried} retried after failing), "
            f"{paths['md'].name}" + ("" if args.no_plots else f", {paths['error_png'].name}, {paths['ecdf_png'].name}")
        )
    for r in mine:
        if r.failed:
            s = r.spec
            print(f"oscid bench: run failed: {s.strategy} {s.env} seed {s.seed}: {r.error}", file=sys.stderr)


def _check_ray(address: str | None) -> None:
    """Fail within a bounded time when `--ray-address` cannot be reached (Ray itself waits minutes)."""
    if importlib.util.find_spec("ray") is None:
        raise BenchError(f"--backend ray needs the extra 'ray': {install_hint('ray')}")
    if address is None or address in ("auto", "local"):
        return
    import socket

    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise BenchError(f"--ray-address must be HOST:PORT or ray://HOST:PORT, got {address!r}")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=RAY_CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise BenchError(
            f"--ray-address {address!r} cannot be reached within {RAY_CONNECT_TIMEOUT_S:g} s: {exc.strerror or exc}"
        ) from exc


if __name__ == "__main__":
    raise SystemExit(main())

"""The noise floor: each noisy `response-fit` run's compensation error beside the Cramér-Rao bound of its own designs.

    python benchmarks/crlb.py [--envs OscId-ur5e OscId-iiwa14] [--seeds 3] [--budget 30] --noise 1e-4
                              [--env-option KEY=VALUE ...] [--out table.md]

Runs `response-fit` as `python -m search.bench --noise L` does (the same env
options, the seed's search box, the objective seeded by the seed), through an
objective that keeps each experiment's design (factors, steps, push, noise
seed, fall; the strategy is unchanged). Per run it prints the compensation
error of the answer (`osc_env.core.scoring.max_compensation_error`, an unseen
body scored at the file's value), its bound (`search.response.crlb.bound`:
the expected compensation error of an efficient estimator with those designs,
docs/method.md section 13), their ratio, the bound's 1-sigma form, the largest
|factor error| / factor bound, the factors' 1-sigma bound along each of the
arm's gravity-blind directions (`ArmModel.gravity_blind`: a compensation
error does not see them), how many distinct designs the run used, and the
bound of a plain random design of the same size (factors uniform in the box,
the plant's default push and horizon, seeded). Progress goes to stderr;
`--out` also writes the table (markdown) atomically. Bad flags: one line,
exit code 2, nothing written.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from osc_env.core.scoring import max_compensation_error
from oscid.options import env_option
from search.bench.box import draw_box
from search.bench.plan import noise_options
from search.bench.store import BenchError, atomic_write
from search.objective import Objective
from search.response import crlb

ENVS = ("OscId-ur5e", "OscId-iiwa14")
MAX_SEEDS, MAX_BUDGET = 100, 1000
HEADER = (
    "| env | seed | experiments | falls | distinct designs | steps | compensation error | bound | error / bound "
    "| bound (1 sigma) | max abs(factor error) / factor bound | factor bound along each gravity-blind direction "
    "| random design's bound |"
)


class Capturing(Objective):
    """An `Objective` that keeps every experiment's `search.response.crlb.Design` in `designs` (the values, falls
    and readings it hands the strategy are the plain objective's)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.designs: list[crlb.Design] = []
        self._seeds: list[int | None] = []

    def _next_seeds(self, count: int) -> list[int | None]:
        self._seeds = super()._next_seeds(count)
        return self._seeds

    def __call__(self, factors: np.ndarray) -> float:
        return self.value(self.run_batch(np.asarray(factors, dtype=float)[None])[0])

    def run_batch(
        self, factors: np.ndarray, *, record: bool = False, steps: int | None = None, push: np.ndarray | None = None
    ) -> list[Any]:
        results = super().run_batch(factors, record=record, steps=steps, push=push)
        length = int(self.experiment.config.steps if steps is None else steps)
        for r, seed in zip(results, self._seeds, strict=True):
            self.designs.append(crlb.Design(r.factors.copy(), length, r.push.copy(), seed, r.fall_step))
        return results


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        raise BenchError(message)


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog="crlb", description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", metavar="ID", help=f"arm env ids (default: {' '.join(ENVS)})")
    p.add_argument("--seeds", type=int, default=3, metavar="N", help="seeds 0 .. N-1 (default: %(default)s)")
    p.add_argument(
        "--seed", type=int, action="append", default=None, metavar="S", help="run only seed S (repeatable; for --seeds)"
    )
    p.add_argument("--budget", type=int, default=30, metavar="N", help="experiments per run (default: %(default)s)")
    p.add_argument(
        "--noise",
        type=float,
        required=True,
        metavar="L",
        help="noise level as oscid bench has it: angle_noise L rad, rate_noise 10 L rad/s, torque_noise 100 L N m",
    )
    p.add_argument("--env-option", action="append", type=env_option, default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default=None, metavar="PATH", help="also write the table here (markdown)")
    p.add_argument(
        "--cache",
        default=None,
        metavar="DIR",
        help="keep each run's designs and answer here (JSON, one file per run) and read them back instead of "
        "refitting a run already there",
    )
    return p


def plan(args: argparse.Namespace) -> tuple[list[str], dict[str, Any]]:
    """The envs and their options, every one checked (a BenchError, one line, for the first bad one)."""
    if not (math.isfinite(args.noise) and args.noise > 0):
        raise BenchError(f"--noise must be a finite level > 0 (the bound of noiseless readings is 0), got {args.noise}")
    if not 1 <= args.seeds <= MAX_SEEDS:
        raise BenchError(f"--seeds must be in [1, {MAX_SEEDS}], got {args.seeds}")
    if args.seed is not None and not all(0 <= s < MAX_SEEDS for s in args.seed):
        raise BenchError(f"--seed must be in [0, {MAX_SEEDS - 1}], got {args.seed}")
    if not 1 <= args.budget <= MAX_BUDGET:
        raise BenchError(f"--budget must be in [1, {MAX_BUDGET}] experiments, got {args.budget}")
    if args.out is not None and not Path(args.out).parent.is_dir():
        raise BenchError(f"--out {args.out!r}: its folder does not exist")
    if args.cache is not None and not Path(args.cache).is_dir():
        raise BenchError(f"--cache {args.cache!r} is not a folder; make it first")
    options = dict(args.env_option)
    options.update(noise_options(args.noise, options))
    envs = [e for item in (args.envs or ENVS) for e in str(item).split(",") if e]
    for env in envs:
        try:
            exp = Objective(env, env_kwargs=options, nthread=1).experiment
            crlb.check_plant(exp)
        except (TypeError, ValueError) as exc:
            raise BenchError(f"{env}: {' '.join(str(exc).split())}") from None
    return envs, options


def random_designs(exp: Any, count: int, low: np.ndarray, high: np.ndarray, seed: int) -> list[crlb.Design]:
    """`count` designs with factors uniform in [low, high], the plant's default push and horizon, their noise seeds
    and their falls from running them (a generator seeded by [seed, 26])."""
    rng = np.random.default_rng([seed, 26])
    factors = rng.uniform(low, high, size=(count, exp.n))
    seeds = [int(s) for s in rng.integers(2**63 - 1, size=count)]
    results = exp.run_batch(factors, pushes=None, seeds=seeds, nthread=1)
    steps = int(exp.config.steps)
    return [crlb.Design(f, steps, exp.push, s, r.fall_step) for f, s, r in zip(factors, seeds, results, strict=True)]


def _cache_path(cache: str, env: str, options: dict[str, Any], seed: int, budget: int) -> Path:
    """The run's file in `cache`: named by a digest of everything the run depends on."""
    key = json.dumps([env, sorted(options.items()), seed, budget], sort_keys=True, default=str)
    return Path(cache) / f"{env}-seed{seed}-{hashlib.sha256(key.encode()).hexdigest()[:16]}.json"


def fit(env: str, options: dict[str, Any], seed: int, budget: int) -> tuple[np.ndarray, int, list[crlb.Design]]:
    """One `response-fit` run as `python -m search.bench` runs it: its answer (n,), falls and designs."""
    from search.base import run_search
    from search.registry import make_strategy

    objective = Capturing(env, env_kwargs=options, nthread=1, seed=seed)
    low, high = draw_box(seed, objective.space.dim)
    strategy = make_strategy("response-fit", space=objective.space, low=low, high=high, budget=budget, seed=seed)
    result = run_search(strategy, objective)
    return np.asarray(result.best_factors, dtype=float), int(result.falls), objective.designs


def cached_fit(
    env: str, options: dict[str, Any], seed: int, budget: int, cache: str | None
) -> tuple[np.ndarray, int, list[crlb.Design]]:
    """`fit`, read from / kept in `cache` when one is given (written whole: a temporary file, then os.replace)."""
    path = None if cache is None else _cache_path(cache, env, options, seed, budget)
    if path is not None and path.exists():
        data = json.loads(path.read_text(encoding="utf-8"))
        designs = [
            crlb.Design(np.array(d["factors"]), int(d["steps"]), np.array(d["push"]), d["seed"], d["fall_step"])
            for d in data["designs"]
        ]
        answer = np.array([math.nan if a is None else a for a in data["answer"]], dtype=float)
        return answer, int(data["falls"]), designs
    answer, falls, designs = fit(env, options, seed, budget)
    if path is not None:
        data = {
            "env": env,
            "options": options,
            "seed": seed,
            "budget": budget,
            "answer": [None if math.isnan(a) else float(a) for a in answer],
            "falls": falls,
            "designs": [
                {
                    "factors": d.factors.tolist(),
                    "steps": d.steps,
                    "push": d.push.tolist(),
                    "seed": d.seed,
                    "fall_step": d.fall_step,
                }
                for d in designs
            ],
        }
        text = json.dumps(data, default=str)

        def write(fh: IO[str]) -> None:
            fh.write(text)

        atomic_write(path, write)
    return answer, falls, designs


def one_run(env: str, options: dict[str, Any], seed: int, budget: int, log: IO[str], cache: str | None = None) -> str:
    """One run's table row."""
    t0 = time.perf_counter()
    answer, falls, designs = cached_fit(env, options, seed, budget, cache)
    exp: Any = Objective(env, env_kwargs=options, nthread=1, seed=seed).experiment  # the run's plant (`plan`: an arm)
    low, high = draw_box(seed, exp.n)
    achieved = max_compensation_error(np.where(np.isnan(answer), 1.0, answer), exp.workspace_torques)
    print(f"crlb: {env} seed {seed}: fit done ({len(designs)} experiments, {time.perf_counter() - t0:.0f} s)", file=log)
    t1 = time.perf_counter()
    own = crlb.bound(exp, designs)
    print(f"crlb: {env} seed {seed}: bound of its designs ({time.perf_counter() - t1:.0f} s)", file=log)
    t2 = time.perf_counter()
    plain = crlb.bound(exp, random_designs(exp, len(designs), low, high, seed))
    print(f"crlb: {env} seed {seed}: random design's bound ({time.perf_counter() - t2:.0f} s)", file=log, flush=True)
    err = np.abs(answer - 1.0)
    finite = np.isfinite(own.factor_std) & np.isfinite(err) & (own.factor_std > 0)
    worst = float(np.max(err[finite] / own.factor_std[finite])) if finite.any() else math.nan
    blind = ", ".join(f"{own.std_along(d):.2g}" for d in exp.arm.gravity_blind()) or "none"
    distinct = len({(d.factors.tobytes(), d.steps, d.push.tobytes()) for d in designs})
    return (
        f"| {env} | {seed} | {len(designs)} | {falls} | {distinct} | {own.steps} | {achieved:.2g} "
        f"| {own.compensation:.2g} | {achieved / own.compensation:.2g} | {own.compensation_sigma:.2g} "
        f"| {worst:.2g} | {blind} | {plain.compensation:.2g} |"
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the table; returns the exit code (2 for bad flags, nothing written)."""
    try:
        args = build_parser().parse_args(None if argv is None else list(argv))
        envs, options = plan(args)
    except BenchError as exc:
        print(f"crlb: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    lines = [HEADER, "|" + "---|" * HEADER.count(" | ") + "---|"]
    print("\n".join(lines), flush=True)
    for env in envs:
        for seed in range(args.seeds) if args.seed is None else args.seed:
            lines.append(one_run(env, options, seed, args.budget, sys.stderr, args.cache))
            print(lines[-1], flush=True)
    if args.out is not None:
        text = "\n".join(lines) + "\n"

        def write(fh: IO[str]) -> None:
            fh.write(text)

        atomic_write(Path(args.out), write)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

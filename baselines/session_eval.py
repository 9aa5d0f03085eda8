"""One evaluation of searchers on unseen robots of `OscIdSearch-*`: the learned one and the hand-written ones.

Every method gets the same budget (the env's K experiments) on the same
robots, drawn by `reset(seed=S + i)` for i < robots (training never draws a
robot that way: `baselines/searcher_train.py` seeds the env's generator
with `[seed, 1]`). Scored alike: the error of the method's answer,
max_a |true_factor_a - 1|, and the falls in the session.

- `learned`: the shipped searcher (`baselines/searcher.py`), its answer its
  reference (`searcher.REFERENCE_RULES`: the env's own answer, the standing
  experiment with the lowest mean frequency, or the last one that stood).
- `bisection` (`coriolis="hold"`), `secant` and `response-fit` from the
  search registry, through `SessionObjective` (their answer: bisection's
  refined point; secant's roots and response-fit's estimate, at which no
  experiment ran).

    python -m baselines.learn_to_search evaluate --env OscIdSearch-3dof --session-length 30 \\
        --eval-robots 30 --eval-seed-base 1000000 --json out.json
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import osc_env
from osc_env.core.space import FactorSpace
from osc_env.envs.search import OscIdSearchEnv
from search.base import Outcome, run_search
from search.bench.store import atomic_write

PROG = "python -m baselines.learn_to_search evaluate"
#: The default first seed of the evaluation robots.
EVAL_SEED_BASE = 1_000_000


class SessionObjective:
    """The env's current robot as a strategy objective, in the env's nominal coordinates.

    It takes (k, 2n - 1) factor vectors whose first n entries are gravity
    factors on the nominal model and whose last n - 1 are Coriolis factors on
    the nominal couplings (1.0 = the couplings the env holds); `evaluate_batch`
    returns the objective values (`osc_env.core.scoring.objective`) and falls,
    `run_batch` the full results (what `secant` reads), `kinematics` what
    `response-fit` may know (lengths, timestep, gravity).
    """

    def __init__(self, env: OscIdSearchEnv) -> None:
        if env.experiment is None:
            raise RuntimeError("reset the env before wrapping its robot")
        from search.objective import Objective

        self.env = env
        self.inner = Objective(env.experiment)
        self.n_links = env.n_links
        self.experiment = env.experiment
        self.kinematics = self.inner.kinematics
        self.value = self.inner.value

    @property
    def experiments(self) -> int:
        return self.inner.experiments

    @property
    def falls(self) -> int:
        return self.inner.falls

    def _full(self, factors: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(factors, dtype=float))
        n = self.n_links
        full = np.stack([self.env.full_factors(row[:n]) for row in x])
        full[:, n:] *= x[:, n:]
        return full

    def run_batch(self, factors: np.ndarray, *, record: bool = False) -> list[Any]:
        return self.inner.run_batch(self._full(factors), record=record)

    def evaluate_batch(self, factors: np.ndarray, *, record: bool = False) -> Outcome:
        return self.inner.evaluate_batch(self._full(factors), record=record)


@dataclass(frozen=True)
class SessionScore:
    """One session on one robot."""

    error: float
    falls: int
    experiments: int


#: The hand-written strategies `evaluate` compares with, and their options.
REFERENCES: dict[str, dict[str, Any]] = {"bisection": {"coriolis": "hold"}, "secant": {}, "response-fit": {}}


def run_reference(name: str, env: OscIdSearchEnv, seed: int) -> SessionScore:
    """Strategy `name` with the env's budget on the robot drawn by `env.reset(seed=seed)`.

    The box is the env's for the gravity factors and [0.5, 1.5] for the
    Coriolis factors (its centre, where bisection and secant hold them, is
    the env's nominal couplings). The error is that of the strategy's answer
    (for `secant` and `response-fit` an estimate no experiment ran at).
    """
    from search.registry import make_strategy

    env.reset(seed=seed)
    n = env.n_links
    objective = SessionObjective(env)
    low = np.concatenate([env.low, np.full(n - 1, 0.5)])
    high = np.concatenate([env.high, np.full(n - 1, 1.5)])
    strategy = make_strategy(
        name,
        space=FactorSpace.for_chain(n),
        low=low,
        high=high,
        budget=env.session_length,
        seed=seed,
        **REFERENCES.get(name, {}),
    )
    result = run_search(strategy, objective)
    err = float(np.max(np.abs(env.true_factors(result.best_factors[:n]) - 1.0)))
    return SessionScore(err, objective.falls, objective.experiments)


def run_bisection(env: OscIdSearchEnv, seed: int) -> SessionScore:
    """Bisection with the env's budget on the robot drawn by `env.reset(seed=seed)`."""
    return run_reference("bisection", env, seed)


def run_learned(env: OscIdSearchEnv, searcher: Any, seed: int) -> SessionScore:
    """One session of a `LearnedSearcher` on the robot drawn by `env.reset(seed=seed)`."""
    from baselines.searcher import run_session

    info = run_session(env, searcher, seed)
    error = float(info["best_error"])  # the env's answer, the searcher's own under its default rule
    if searcher.rule != "lowest-frequency":
        error = float(np.max(np.abs(env.true_factors(searcher.history.reference) - 1.0)))
    return SessionScore(error, int(info["falls"]), int(info["experiments"]))


def summary(scores: list[SessionScore]) -> dict[str, Any]:
    """median_error, worst_error, falls_per_session and the per-robot errors and falls."""
    err = np.array([s.error for s in scores])
    falls = np.array([s.falls for s in scores])
    return {
        "median_error": float(np.median(err)),
        "worst_error": float(err.max()),
        "falls_per_session": float(falls.mean()),
        "experiments_per_session": float(np.mean([s.experiments for s in scores])),
        "errors": err.tolist(),
        "falls": falls.tolist(),
    }


def evaluate(
    env_id: str,
    *,
    session_length: int,
    robots: int,
    seed_base: int = EVAL_SEED_BASE,
    searcher_path: str | Path | None = None,
    engine: str = "mujoco",
    methods: tuple[str, ...] = ("learned", *REFERENCES),
) -> dict[str, Any]:
    """Each method on the same `robots` unseen robots; one `summary` per method, plus the settings."""
    from baselines.searcher import LearnedSearcher, QuantileNet, shipped_path

    path = Path(searcher_path) if searcher_path is not None else shipped_path(env_id)
    env: OscIdSearchEnv = gym.make(env_id, session_length=session_length, engine=engine).unwrapped  # type: ignore[assignment]
    out: dict[str, Any] = {
        "env": env_id,
        "session_length": session_length,
        "robots": robots,
        "seeds": [seed_base, seed_base + robots - 1],
        "engine": engine,
    }
    seeds = [seed_base + i for i in range(robots)]
    for name in methods:
        start = time.time()
        if name == "learned":
            net = QuantileNet.load(path)
            if net.meta.get("env_id") != env_id or net.meta.get("session_length") != session_length:
                raise ValueError(
                    f"searcher {str(path)!r} was trained on {net.meta.get('env_id')} with "
                    f"K={net.meta.get('session_length')}, not {env_id} with K={session_length}"
                )
            if net.n != env.n_links:
                raise ValueError(f"searcher {str(path)!r} is for {net.n} links, {env_id} has {env.n_links}")
            searcher = LearnedSearcher(net, env.low, env.high, session_length)
            scores = [run_learned(env, searcher, s) for s in seeds]
            out["searcher"] = {
                "file": Path(path).name,  # the name only: a report never carries a machine's path
                "command": net.meta.get("command"),
                "train_experiments": net.meta.get("train_experiments"),
            }
        else:
            scores = [run_reference(name, env, s) for s in seeds]
        out[name] = summary(scores)
        out[name]["seconds"] = round(time.time() - start, 1)
    return out


def summary_line(out: dict[str, Any], methods: list[str]) -> str:
    """One line: per method the median and worst error and the falls per session."""
    parts = [
        f"{m} median {out[m]['median_error']:.2e} worst {out[m]['worst_error']:.2e} "
        f"falls {out[m]['falls_per_session']:.2f}"
        for m in methods
    ]
    head = f"{out['env']} K={out['session_length']}, {out['robots']} robots from seed {out['seeds'][0]}"
    return head + ": " + " | ".join(parts)


def build_parser() -> argparse.ArgumentParser:
    from oscid.options import Parser, int_at_least

    p = Parser(prog=PROG, description="the learned searcher against bisection, secant and response-fit")
    p.add_argument("--env", default="OscIdSearch-1dof", help="learn-to-search env id (default OscIdSearch-1dof)")
    p.add_argument("--session-length", type=int_at_least(1), default=12, help="experiments per session, K (default 12)")
    p.add_argument("--eval-robots", type=int_at_least(1), default=30, help="unseen robots (default 30)")
    p.add_argument(
        "--eval-seed-base",
        type=int_at_least(0),
        default=EVAL_SEED_BASE,
        help=f"robot i is reset(seed=base + i) (default {EVAL_SEED_BASE})",
    )
    p.add_argument("--searcher", default=None, help="searcher file (.npz; default the shipped one for --env)")
    p.add_argument(
        "--engine",
        choices=("mujoco", "compiled"),
        default="mujoco",
        help="engine of the evaluation experiments (default mujoco, the reference)",
    )
    p.add_argument(
        "--methods",
        default="learned,bisection,secant,response-fit",
        help="comma-separated methods (default learned,bisection,secant,response-fit)",
    )
    p.add_argument("--json", default=None, help="path of the JSON report; its folder must exist")
    return p


def evaluate_main(argv: list[str] | None) -> int:
    """`evaluate`: print one summary line, write the JSON report (a bad flag: `CliError`)."""
    from baselines.searcher import shipped_path
    from oscid.options import CliError, check_out_folder

    args = build_parser().parse_args(argv)
    if args.env not in osc_env.SEARCH_ENV_IDS:
        raise CliError(f"--env must be one of {sorted(osc_env.SEARCH_ENV_IDS)}, got {args.env!r}")
    methods = [m.strip() for m in args.methods.split(",")]
    known = ["learned", *REFERENCES]
    bad = [m for m in methods if m not in known]
    if bad or not methods:
        raise CliError(f"--methods: unknown method {bad[0] if bad else args.methods!r}; choose from {known}")
    if args.json is not None:
        check_out_folder("--json", args.json)
    path = Path(args.searcher) if args.searcher is not None else shipped_path(args.env)
    if "learned" in methods and not path.is_file():
        raise CliError(f"--searcher {str(path)!r}: no such file")
    out = evaluate(
        args.env,
        session_length=args.session_length,
        robots=args.eval_robots,
        seed_base=args.eval_seed_base,
        searcher_path=path,
        engine=args.engine,
        methods=tuple(methods),
    )
    if args.json is not None:
        atomic_write(Path(args.json), lambda fh: json.dump(out, fh, indent=2))
    print(summary_line(out, methods))
    return 0


def plot_curves(env_ids: list[str], out: str | Path, reports: list[str | Path] | None = None) -> Path:
    """The training curves of the shipped searchers (validation median error against training experiments).

    With `reports` (JSON files written by `evaluate`), each env's bisection
    median on the evaluation robots is drawn as a dashed line.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from baselines.searcher import QuantileNet, shipped_path

    lines = {}
    for r in reports or []:
        env_id, median = _report_line(Path(r))
        lines.setdefault(env_id, median)
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    for env_id, colour in zip(env_ids, ("C0", "C1", "C2"), strict=False):
        if env_id not in osc_env.SEARCH_ENV_IDS:
            raise ValueError(
                f"--envs: {env_id!r} is not a learn-to-search env; choose from {sorted(osc_env.SEARCH_ENV_IDS)}"
            )
        path = shipped_path(env_id)
        meta = QuantileNet.load(path).meta
        try:
            curve, k = meta["curve"], meta["session_length"]
            x = [float(c["experiments"]) for c in curve]
            y = [float(c["median_error"]) for c in curve]
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"searcher {str(path)!r} has no training curve in its meta ({exc!r})") from None
        ax.plot(x, y, "o-", color=colour, label=f"{env_id}, K={k}: learned")
        if env_id in lines:
            ax.axhline(lines[env_id], color=colour, ls="--", label=f"{env_id}: bisection (evaluation robots)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("training experiments")
    ax.set_ylabel("median error on validation robots")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return Path(out)


def _report_line(path: Path) -> tuple[str, float]:
    """(env id, bisection median error) of a report written by `evaluate`; a one-line ValueError naming the file
    when it is missing, not JSON or not such a report."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ValueError(f"--json {str(path)!r}: no such file") from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ValueError(f"--json {str(path)!r} is not a JSON report: {' '.join(str(exc).split())}") from None
    try:
        return str(data["env"]), float(data["bisection"]["median_error"])
    except (KeyError, TypeError, ValueError):
        raise ValueError(
            f"--json {str(path)!r} is not an evaluate report (it needs env and bisection.median_error; "
            "write one with python -m baselines.learn_to_search evaluate --methods ...,bisection --json)"
        ) from None


def curves_main(argv: list[str] | None) -> int:
    """`curves`: write the training-curve figure of the shipped searchers."""
    from oscid.options import Parser, check_out_folder

    p = Parser(
        prog="python -m baselines.learn_to_search curves", description="training curves of the shipped searchers"
    )
    p.add_argument("--out", required=True, help="figure path (.png); its folder must exist")
    p.add_argument("--json", nargs="*", default=[], help="evaluate reports whose bisection medians to draw")
    p.add_argument("--envs", default="OscIdSearch-1dof,OscIdSearch-3dof", help="comma-separated env ids")
    args = p.parse_args(argv)
    check_out_folder("--out", args.out)
    print(plot_curves([e.strip() for e in args.envs.split(",")], args.out, args.json))
    return 0

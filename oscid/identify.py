"""`oscid identify MODEL`: identify one arm's mass factors from its MJCF or URDF, the command a user with an arm runs.

`identify(model, ...)` runs one search (default `response-fit`) on
`gym.make("OscId-arm", model=...)` over the whole action box and returns an
`Identification`: per body the factor, its standard deviation and its status
(identified, unseen: no gravity torque moves it, or on a gravity-blind span:
only a combination is seen), the experiments and falls, the compensation error
the stds imply and, on a simulated arm, the one measured against the truth.
`main(argv)` is the command line: a progress bar per experiment, the table,
and with `--out FILE.json` the result as JSON and a figure of each factor's
estimate and std against the experiments (`FILE.png`).

On a simulated arm the factors are relative to the file's model, so the truth
is 1.0 unless `randomize=` draws an arm around it (then `true_params` holds
the drawn truth and the factors are relative to it).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from oscid.options import CliError, Parser, check_out_folder, env_option, finite_at_least, int_at_least

#: What `--out` writes is marked so, and a later run replaces only a file so marked.
KIND = "oscid-identify"
#: The box searched: the arm env's whole action space.
BOX = (0.5, 2.5)


@dataclass
class Identification:
    """One arm identified.

    Attributes:
        model: the model as given (a path, or "<MJCF text>").
        strategy: the search used.
        bodies: the moving bodies, base outward (the factors' order).
        factors: (n,) the answer; NaN for a body no experiment sees.
        std: (n,) one standard deviation each (inf where unidentified, NaN where the strategy reports none).
        status: per body "identified", "unseen" (no gravity torque at the pose moves it) or "gravity-blind"
            (on a span of factor combinations no gravity torque sees at any angle: `ArmModel.gravity_blind`).
        experiments, falls: what the search used.
        implied_compensation_error: the worst gravity-torque error over the workspace at 2 std, relative to
            the largest gravity torque, the bodies' errors taken independent; inf without a finite std.
        compensation_error: the one measured against the truth (a simulated arm only).
        trace: per experiment k (1-based): the factors it ran at ("design"), and the estimate and its std after
            the first k experiments ("factor", "std"; NaN and inf before the strategy has one).
        flags: the strategy's reasons its std may not cover the error (`SearchResult.flags`).
    """

    model: str
    strategy: str
    bodies: list[str]
    factors: np.ndarray
    std: np.ndarray
    status: list[str]
    experiments: int
    falls: int
    implied_compensation_error: float
    compensation_error: float
    trace: list[dict[str, list[float]]] = field(default_factory=list)
    flags: dict[str, str] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """Plain JSON values (NaN and inf as null and the strings "inf"/"-inf")."""

        def num(x: float) -> float | str | None:
            x = float(x)
            return None if math.isnan(x) else (str(x) if math.isinf(x) else x)

        return {
            "kind": KIND,
            "model": self.model,
            "strategy": self.strategy,
            "bodies": [
                {"name": b, "factor": num(f), "std": num(s), "status": st}
                for b, f, s, st in zip(self.bodies, self.factors, self.std, self.status, strict=True)
            ],
            "experiments": self.experiments,
            "falls": self.falls,
            "implied_compensation_error": num(self.implied_compensation_error),
            "compensation_error": num(self.compensation_error),
            "flags": self.flags,
            "trace": [{k: [num(v) for v in vals] for k, vals in row.items()} for row in self.trace],
        }

    def table(self) -> str:
        """The printed result: a row per body, then the experiments, falls and compensation errors."""
        w = max(4, *(len(b) for b in self.bodies))
        lines = [f"{'body':<{w}}  {'factor':>9}  {'std':>9}  status"]
        for b, f, s, st in zip(self.bodies, self.factors, self.std, self.status, strict=True):
            lines.append(f"{b:<{w}}  {_cell(f, '.6f')}  {_cell(s)}  {st}")
        lines.append(f"experiments {self.experiments}, falls {self.falls}")
        lines.append(
            "compensation error implied by the std (2 std): "
            f"{_short(self.implied_compensation_error)}; measured against the simulated truth: "
            f"{_short(self.compensation_error)}"
        )
        for code, why in self.flags.items():
            lines.append(f"flag {code}: {why}")
        return "\n".join(lines)


def _cell(x: float, digits: str = ".2e") -> str:
    return f"{'-':>9}" if math.isnan(x) else f"{'inf':>9}" if math.isinf(x) else f"{x:9{digits}}"


def _short(x: float) -> str:
    return "-" if math.isnan(x) else f"{x:.3g}"


def implied_compensation_error(std: np.ndarray, body_torques: np.ndarray, scale: float) -> float:
    """2 std of the gravity torque, max over the workspace, relative to `scale`: max_c 2 sqrt(sum_b (std_b T_bc)^2)
    / scale, bodies whose torques are all zero left out; inf when a body that torques see has no finite std."""
    t = np.asarray(body_torques, dtype=float)
    seen = np.any(t != 0.0, axis=1)
    s = np.asarray(std, dtype=float)
    if not np.all(np.isfinite(s[seen])):
        return math.inf
    spread = 2.0 * np.sqrt(np.sum((s[seen, None] * t[seen]) ** 2, axis=0))
    return float(np.max(spread)) / scale


def identify(
    model: str | Path,
    *,
    strategy: str = "response-fit",
    budget: int = 30,
    noise: float = 0.0,
    seed: int = 0,
    progress: bool = False,
    **env_options: Any,
) -> Identification:
    """Identify the arm of `model` (an MJCF or URDF path, or MJCF text).

    Args:
        model: the arm as its authors ship it (`osc_env.arm.load`).
        strategy: a registered search (`search.registry`); response-fit is the one for arms.
        budget: the most experiments (>= 1).
        noise: the benchmark's noise level (`search.bench.plan.noise_options`: angle, rate and torque noise).
        seed: seeds the env's reset (the truth drawn with `randomize`), the noise and the strategy.
        progress: a progress bar per experiment on stderr.
        env_options: any other `OscId-arm` option (`lock`, `pose`, `push`, `randomize`, `frictionloss`, ...).

    Returns:
        An `Identification`.

    Raises:
        ValueError: a bad option or a model that does not load (one line, from the env or here).
    """
    import gymnasium as gym

    import osc_env
    from osc_env.core.scoring import max_compensation_error
    from osc_env.envs.arm import OscIdArmEnv
    from search.base import run_search
    from search.bench.plan import BenchError, noise_options
    from search.objective import Objective
    from search.registry import make_strategy

    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ValueError(f"budget must be an integer >= 1, got {budget!r}")
    try:
        options = {"model": str(model) if isinstance(model, Path) else model, **env_options}
        options.update(noise_options(float(noise), options))
    except BenchError as exc:
        raise ValueError(str(exc)) from None
    osc_env.register_envs()
    env = gym.make("OscId-arm", **options).unwrapped
    assert isinstance(env, OscIdArmEnv)
    env.reset(seed=seed)  # with `randomize`, this draws the arm's truth (as `Objective` does for an env id)
    exp = env.experiment
    objective = Objective(exp, fall_penalty=env.fall_penalty, seed=seed)
    nominal_torques = env.nominal.arm.workspace_torques()  # the file's model, what the user has: never the truth
    space = objective.space
    low, high = np.full(space.dim, BOX[0]), np.full(space.dim, BOX[1])
    searcher = make_strategy(strategy, space=space, low=low, high=high, budget=budget, seed=seed)
    counted = _Progress(objective, budget) if progress else objective
    try:
        result = run_search(searcher, counted)
    finally:
        if isinstance(counted, _Progress):
            counted.close()
    n = space.dim
    blind = env.nominal.arm.gravity_blind()  # from the file's model, as the implied error: never the truth
    in_span = np.abs(blind) > 1e-9  # (k, n): the bodies each blind direction involves
    alone = in_span.sum(axis=1) == 1  # a body no gravity torque sees by itself
    unseen = ~np.asarray(space.gravity) | in_span[alone].any(axis=0)
    on_blind = in_span[~alone].any(axis=0) & ~unseen
    status = ["unseen" if u else "gravity-blind" if b else "identified" for u, b in zip(unseen, on_blind, strict=True)]
    std = np.full(n, np.nan) if result.uncertainty is None else np.asarray(result.uncertainty, dtype=float)
    scale = float(np.max(np.abs(np.ones(n) @ nominal_torques)))
    answer = np.asarray(result.best_factors, dtype=float)
    scored = np.where(np.isnan(answer), 1.0, answer)  # an unseen body is left as the file has it
    measured = max_compensation_error(scored, exp.workspace_torques)
    std_at = getattr(searcher, "uncertainty_at", None)
    trace = []
    for k in range(1, len(searcher.history) + 1):
        best = searcher.best_at(k)
        trace.append(
            {
                "design": list(np.asarray(searcher.history[k - 1].factors, dtype=float)),
                "factor": list(np.full(n, np.nan) if best is None else np.asarray(best.factors, dtype=float)),
                "std": list(np.full(n, np.nan) if std_at is None else np.asarray(std_at(k), dtype=float)),
            }
        )
    return Identification(
        model=str(model) if not str(model).lstrip().startswith("<") else "<MJCF text>",
        strategy=strategy,
        bodies=list(space.names),
        factors=answer,
        std=std,
        status=status,
        experiments=result.experiments,
        falls=result.falls,
        implied_compensation_error=implied_compensation_error(np.where(unseen, 0.0, std), nominal_torques, scale),
        compensation_error=measured,
        trace=trace,
        flags=dict(result.flags),
    )


class _Progress:
    """The objective with a tqdm bar advanced by every experiment it runs."""

    def __init__(self, objective: Any, budget: int) -> None:
        from tqdm import tqdm

        self.objective = objective
        self.bar = tqdm(total=budget, unit="exp", desc="identify", file=sys.stderr, leave=True)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.objective, name)

    def evaluate_batch(self, factors: np.ndarray, **kwargs: Any) -> Any:
        out = self.objective.evaluate_batch(factors, **kwargs)
        self.bar.update(len(np.atleast_2d(factors)))
        self.bar.set_postfix(falls=self.objective.falls)
        return out

    def close(self) -> None:
        self.bar.close()


def write_result(ident: Identification, path: Path) -> Path:
    """Write `ident` as JSON to `path` and its figure beside it (same name, .png), each through a temporary file.

    Returns:
        The figure's path.

    Raises:
        CliError: `path` exists and is not an earlier `oscid identify` result (never overwritten).
    """
    figure = check_out(path)
    _atomic(path, (json.dumps(ident.to_json(), indent=2) + "\n").encode())
    _atomic(figure, _figure_png(ident))
    return figure


def check_out(path: Path) -> Path:
    """The figure's path beside `path` (.png), or a CliError when either file exists and is not an earlier
    `oscid identify` result."""
    figure = path.with_suffix(".png")
    for p in (path, figure):
        if p.exists() and not _ours(p, path):
            raise CliError(f"{p} exists and is not an oscid identify result; give another --out")
    return figure


def _ours(p: Path, json_path: Path) -> bool:
    if p != json_path:  # the figure: ours when the JSON beside it is
        return json_path.exists() and _ours(json_path, json_path)
    try:
        return json.loads(p.read_text()).get("kind") == KIND
    except (OSError, ValueError, AttributeError):
        return False


def _atomic(path: Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # as a plain open() would make it (mkstemp's file is 600)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _figure_png(ident: Identification) -> bytes:
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = np.arange(1, len(ident.trace) + 1)
    est = np.array([row["factor"] for row in ident.trace], dtype=float).reshape(len(k), -1)
    std = np.array([row["std"] for row in ident.trace], dtype=float).reshape(len(k), -1)
    design = np.array([row.get("design", row["factor"]) for row in ident.trace], dtype=float).reshape(len(k), -1)
    fig, (ax, ax_std) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    for b, name in enumerate(ident.bodies):
        if ident.status[b] == "unseen":
            continue
        # The experiments' factors (open markers), then the estimate once the strategy has one (band: 1 std).
        (line,) = ax.plot(k, design[:, b], marker="o", mfc="none", ls=":", lw=0.8, label=name)
        ax.plot(k, est[:, b], marker=".", color=line.get_color())
        s = np.where(np.isfinite(std[:, b]), std[:, b], np.nan)
        ax.fill_between(k, est[:, b] - s, est[:, b] + s, color=line.get_color(), alpha=0.2)
        ax_std.semilogy(k, s, marker=".", color=line.get_color())
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set_ylabel("factor: run at (o), estimate (.)")
    ax.set_title(f"{ident.strategy} on {Path(ident.model).name}")
    if ax.get_legend_handles_labels()[1]:  # none when every body is unseen
        ax.legend(fontsize="small", ncol=2)
    ax_std.set_xlabel("experiments")
    ax_std.set_ylabel("std of the estimate")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    return buf.getvalue()


def _floats(flag: str) -> Any:
    def parse(text: str) -> list[float]:
        try:
            return [float(x) for x in text.split(",")]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None

    parse.__name__ = f"{flag} list"
    return parse


def build_parser() -> argparse.ArgumentParser:
    p = Parser(
        prog="oscid identify",
        description="Identify an arm's mass factors from its MJCF or URDF (response-fit by default).",
    )
    p.add_argument("model", help="the arm's MJCF or URDF file, as its authors ship it")
    p.add_argument("--lock", nargs="+", default=[], metavar="JOINT", help="joints to hold (side branches: grippers)")
    p.add_argument(
        "--package-dir",
        action="append",
        dest="package_dirs",
        metavar="DIR",
        help="where a URDF's package://NAME/ URIs resolve (repeatable; then ROS_PACKAGE_PATH, then the folders above)",
    )
    p.add_argument("--pose", type=_floats("--pose"), help="q*, comma-separated (default: found)")
    p.add_argument("--push", type=_floats("--push"), help="initial joint velocities, comma-separated (rad/s)")
    p.add_argument("--budget", type=int_at_least(1), default=30, help="the most experiments (default 30)")
    p.add_argument("--strategy", default="response-fit", help="a registered search (default response-fit)")
    p.add_argument("--noise", type=finite_at_least(0.0), default=0.0, help="the benchmark's noise level (default 0)")
    p.add_argument("--seed", type=int_at_least(0), default=0, help="seed of the truth drawn, the noise, the search")
    p.add_argument("--out", metavar="FILE.json", help="write the result as JSON and its figure as FILE.png")
    p.add_argument(
        "--env-option", action="append", type=env_option, metavar="KEY=VALUE", help="any OscId-arm option (JSON)"
    )
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """`oscid identify`: exit 0 with the table printed, 2 with one `oscid identify: error:` line."""
    try:
        args = build_parser().parse_args(list(argv) if argv is not None else None)
        options = dict(args.env_option or [])
        for name in ("lock", "pose", "push", "package_dirs"):
            value = getattr(args, name)
            if value:
                if name in options:
                    flag = "--package-dir" if name == "package_dirs" else f"--{name}"
                    raise CliError(f"{flag} and --env-option {name}=... both given; give one")
                options[name] = value
        out = None
        if args.out is not None:
            check_out_folder("--out", args.out)
            out = Path(args.out)
            if out.suffix != ".json":
                raise CliError(f"--out {args.out!r}: give a .json file (its figure goes beside it as .png)")
            check_out(out)  # before the run, not after it
        from search.registry import names

        if args.strategy not in names():
            raise CliError(f"unknown strategy {args.strategy!r}; choose one of {sorted(names())}")
        ident = identify(
            args.model,
            strategy=args.strategy,
            budget=args.budget,
            noise=args.noise,
            seed=args.seed,
            progress=True,
            **options,
        )
    except (CliError, ValueError, TypeError, ImportError) as exc:
        print(f"oscid identify: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    print(ident.table())
    if out is not None:
        figure = write_result(ident, out)
        print(f"wrote {out} and {figure}")
    return 0

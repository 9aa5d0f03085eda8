"""The `oscid` command line: `oscid sweep` (experiments for listed factors) and `oscid bench`.

The top layer, above `osc_env`, `search` and `baselines` (it hands `oscid bench`
to `search.bench.cli`). The text `oscid --help` prints is `USER_HELP` and `EXAMPLES`.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from oscid.options import CliError, Parser, env_option, int_at_least

USER_HELP = """\
Identify a robot arm's dynamics parameters by minimising its natural oscillation.

Each experiment stands the arm upright under a gravity and Coriolis compensation
built from estimated mass factors (relative to the true robot: the answer is every
factor 1.0), pushes it once and measures how it oscillates or falls."""

EXAMPLES = """\
examples:
  oscid sweep 1.05 1.0 0.98                  three experiments on OscId-1dof, at f_g1 = 1.05, 1.0, 0.98
  oscid sweep --env OscId-2dof 1.1,1.05,1.0  one experiment: f_g1, f_g2, f_c2 (the action order)
  oscid sweep --env OscId-ur5e 1.05 1.0      the UR5e arm: one factor per moving body
  oscid bench                                the search benchmark on its defaults (results/bench.csv)
  oscid bench --envs OscId-1dof --seeds 1 --budget 10
  oscid identify arm.urdf --out result.json  identify your own arm (MJCF or URDF): a table per body

`oscid sweep --help` and `oscid bench --help` list each command's options."""

__all__ = ["CliError", "Parser", "build_parser", "main", "parse_factor_vector", "sweep"]


def parse_factor_vector(text: str, n_factors: int) -> np.ndarray:
    """'1.1' (every factor) or '1.1,1.05,1.2' (one per factor) as an array."""
    try:
        values = [float(x) for x in text.split(",")]
    except ValueError as exc:
        raise CliError(f"factor vector {text!r} is not a comma-separated list of numbers") from exc
    if len(values) == 1:
        values = values * n_factors
    if len(values) != n_factors:
        raise CliError(f"factor vector {text!r} has {len(values)} entries; this env takes {n_factors}")
    return np.array(values)


def sweep(args: argparse.Namespace) -> int:
    import gymnasium as gym

    import osc_env
    from osc_env.envs.base import OscIdBaseEnv

    ids = osc_env.one_experiment_ids()
    if args.env not in gym.registry or not args.env.startswith("OscId"):
        raise CliError(f"unknown env {args.env!r}; choose one of {ids}")
    try:
        env = gym.make(args.env, **dict(args.env_option or [])).unwrapped
    except (ValueError, TypeError) as exc:  # a TypeError names an unknown option
        raise CliError(str(exc)) from exc
    if not isinstance(env, OscIdBaseEnv):
        raise CliError(f"{args.env!r} is not a one-experiment OscId env; choose one of {ids}")
    factors = np.array([parse_factor_vector(t, env.action_space.shape[0]) for t in args.factors])
    for row in factors:
        try:
            env.check_action(row)
        except ValueError as exc:
            raise CliError(str(exc)) from exc
    # One reset, seeded: with `randomize` it draws the one true robot every row runs on; then each
    # row's noise seed is drawn as consecutive `env.step` calls would draw it.
    env.reset(seed=args.seed)
    seeds = [env.noise_seed() for _ in factors] if env.config.noisy else None
    results = env.experiment.run_batch(factors, seeds=seeds)
    n = env.n_links
    widths = [max(9, len(name)) for name in env.factor_names]
    header = (
        [f"{name:>{w}}" for name, w in zip(env.factor_names, widths, strict=True)]
        + [f"{'periods' + str(k + 1):>9}" for k in range(n)]
        + [f"{'freq' + str(k + 1):>10}" for k in range(n)]
        + ["  fell"]
    )
    print(" ".join(header))
    for r in results:
        fell = f"step {r.fall_step}" if r.fell else "no"
        cells = (
            [f"{x:{w}.6g}" for x, w in zip(r.factors, widths, strict=True)]
            + [f"{p:9.1f}" for p in r.periods]
            + [f"{w:10.5f}" + ("*" if b else " ") for w, b in zip(r.frequency, r.below_one_period, strict=True)]
            + [f"  {fell}"]
        )
        print(" ".join(cells))
    if any(r.below_one_period.any() for r in results):
        print("* fewer than one period seen: the frequency rests on a fraction of a period")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from osc_env import __version__

    parser = Parser(
        prog="oscid",
        description=USER_HELP,
        epilog=EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"oscid {__version__}", help="print the version")
    sub = parser.add_subparsers(dest="command", required=True, title="commands", metavar="COMMAND")
    p = sub.add_parser("sweep", help="run the experiment for a list of factor vectors and print one row each")
    p.add_argument(
        "factors",
        nargs="+",
        help="factor vectors: '1.1' for every factor, or '1.1,1.05,...' (one per factor of the env)",
    )
    p.add_argument("--env", default="OscId-1dof", help="env id (default OscId-1dof)")
    p.add_argument(
        "--env-option", action="append", type=env_option, metavar="KEY=VALUE", help="env option (JSON), repeatable"
    )
    p.add_argument(
        "--seed",
        type=int_at_least(0),
        default=0,
        help="seed of the env's reset (the robot drawn with randomize) and of the rows' noise (default 0)",
    )
    p.set_defaults(func=sweep)
    sub.add_parser("bench", help="the search benchmark (see `oscid bench --help`)", add_help=False)
    sub.add_parser(
        "identify",
        help="identify an arm's mass factors from its MJCF or URDF (see `oscid identify --help`)",
        add_help=False,
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "bench":
        from search.bench.cli import main as bench_main

        return bench_main(argv[1:])
    if argv and argv[0] == "identify":
        from oscid.identify import main as identify_main

        return identify_main(argv[1:])
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except CliError as exc:
        print(f"oscid: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())

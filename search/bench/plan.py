"""Plan a benchmark from its flags: check every name, option and size, and list the runs, before anything runs.

Everything a bad flag can be is refused here (one `BenchError` line, exit code 2),
so that `oscid bench` writes nothing until its plan is sound: unknown names, a
strategy whose pip extra is missing, sizes out of bounds, an option that changes
what an env id is, an unusable `--out`, an unreachable Ray cluster.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from search.bench.inputs import inputs_digest
from search.bench.record import RunSpec, factor_name_clash
from search.bench.store import BenchError, check_out
from search.registry import STRATEGIES, install_hint, load, missing_extra, names

DEFAULT_STRATEGIES = ("grid", "bisection", "cmaes", "random", "response-fit", "secant", "least-squares")
DEFAULT_ENVS = ("OscId-1dof", "OscId-2dof", "OscId-3dof")
DEFAULT_SEEDS = 3
DEFAULT_BUDGET = 100
DEFAULT_OUT = "results/bench.csv"


#: Upper bounds on the sizes a flag can ask for (memory and time grow with them).
MAX_SEEDS = 1000
MAX_BUDGET = 100_000
MAX_WORKERS = 1024
#: Seconds for a TCP connect to `--ray-address` (then `ray.init` gets `backends.RAY_INIT_TIMEOUT_S`).
RAY_CONNECT_TIMEOUT_S = 5.0


def split_names(flag: str, values: list[str] | None, default: tuple[str, ...]) -> list[str]:
    """Names given space or comma separated, duplicates dropped in order; the default when the flag is absent."""
    if values is None:
        return list(default)
    out = [v.strip() for item in values for v in item.split(",") if v.strip()]
    if not out:
        raise BenchError(f"{flag} is empty; give at least one name (default: {','.join(default)})")
    return list(dict.fromkeys(out))


@dataclass
class Plan:
    strategies: list[str]
    envs: list[str]
    specs: list[RunSpec]
    max_links: int
    arm_factors: list[str]  # the serial arms' factor (body) names, in env order
    out: Path
    factor_names: dict[str, list[str]] = field(default_factory=dict)  # each env's factor names, in its order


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


def _check_identity(env_id: str, options: dict[str, Any]) -> None:
    """Refuse an option that changes what the id is (`n_links` on OscId-1dof, `arm` on OscId-ur5e):
    its results would be filed under an id they do not belong to."""
    import gymnasium as gym

    spec = gym.registry[env_id]
    for key, fixed in (spec.kwargs or {}).items():
        if key in options and options[key] != fixed:
            same = [
                i
                for i, other in gym.registry.items()
                if other.entry_point == spec.entry_point and (other.kwargs or {}) == {**spec.kwargs, key: options[key]}
            ]
            hint = (
                f"choose {same[0]} instead"
                if same
                else f"no registered id has {key}={options[key]!r} (the benchmark files its runs by env id)"
            )
            raise BenchError(
                f"--env-option {key}={options[key]!r} changes what {env_id} is (its {key} is {fixed!r}); {hint}"
            )


def _arm_inputs(env_id: str, factor_names: list[str], options: dict[str, Any]) -> str:
    """An arm env's checks: its body names can be results columns (`record.factor_name_clash`); returns the
    digest of the files it reads (`inputs.inputs_digest`)."""
    for name in factor_names:
        clash = factor_name_clash(name)
        if clash:
            raise BenchError(
                f"env {env_id!r}: the arm's body {name!r} cannot name a results column ({clash}); "
                f"rename the body in the model (e.g. {'body_' + name!r})"
            )
    try:
        return inputs_digest(options)
    except (ValueError, OSError) as exc:
        raise BenchError(f"env {env_id!r}: cannot read the files of --env-option {options}: {exc}") from exc


def make_plan(args: argparse.Namespace) -> Plan:
    import gymnasium as gym

    import osc_env
    from osc_env.envs.arm import OscIdArmEnv
    from osc_env.envs.chain import OscIdEnv

    osc_env.register_envs()
    strategies = split_names("--strategies", args.strategies, DEFAULT_STRATEGIES)
    envs = split_names("--envs", args.envs, DEFAULT_ENVS)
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
    inputs: dict[str, str] = {}
    for e in envs:
        if e not in gym.registry:
            raise BenchError(f"unknown env {e!r}; registered OscId envs: {known_ids}")
        _check_identity(e, options)
        try:
            env = gym.make(e, **options)
        except (ValueError, TypeError) as exc:
            raise BenchError(f"env {e!r} rejects --env-option {options}: {exc}") from exc
        u = env.unwrapped
        inputs[e] = ""
        if isinstance(u, OscIdArmEnv):
            try:
                inputs[e] = _arm_inputs(e, list(u.factor_names), options)
            except BenchError:
                env.close()
                raise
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
        RunSpec(s, e, seed, args.budget, options, inputs[e])
        for e in envs
        for s in strategies
        if not applies[s, e]
        for seed in range(args.seeds)
    ]
    if not specs:
        raise BenchError(f"none of the strategies {strategies} applies to the envs {envs}")
    factor_names = {e: list(spaces[e].names) for e in envs}
    return Plan(strategies, envs, specs, max_links, arm_factors, out, factor_names)


def check_ray(address: str | None) -> None:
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

"""Train the learned searcher (`baselines/searcher.py`) on simulated sessions, compiled engine, batched.

Supervised, with the truth as the training signal only: every simulated
session records, before each experiment, the searcher's features and the
target log10 of each factor's distance from the reference to its cliff
(`searcher.distance_target`); the network learns two quantiles of that
target (pinball loss). Sessions are collected in rounds (data aggregation):
round 0 steps a random log10 distance down from the reference; every later
round runs the current network with exploration noise on the step (a
per-session boldness and a per-step jitter), so the histories it learns
from are those it will meet. All data are kept; each round retrains the
same network on all of it.

Batched: `robots_per_batch` robots are drawn at a time from the env's own
generator, seeded with `[seed, 1]` (never `reset(seed=...)`, so no training
robot is an evaluation robot `reset(seed=S + i)`), and on each robot
`sessions_per_robot` sessions run in lockstep, one compiled batch per robot
per step. Validation robots come from `[seed, 2]`. The torch part runs on one
thread, so the same seed gives the same file to the bit.

    python -m baselines.searcher_train --env OscIdSearch-1dof --session-length 12 \\
        --experiments 200000 --seed 0 --out baselines/searchers/oscidsearch_1dof.npz
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import osc_env
from baselines.searcher import History, QuantileNet, distance_target, feature_size, propose
from osc_env.envs.search import OscIdSearchEnv, result_entries

PROG = "python -m baselines.searcher_train"


def _flag(default: float, low: float, text: str) -> Any:
    """A `Settings` field the command line sets: `--name-of-field`, a number >= `low` (an int when `default` is)."""
    return field(default=default, metadata={"low": low, "help": text})


@dataclass
class Settings:
    """What a training run does (all of it goes into the file's meta); `_flag` fields are the command's flags."""

    env_id: str = "OscIdSearch-1dof"
    session_length: int = _flag(12, 1, "experiments per session, K")
    steps: int = 5000
    experiments: int = _flag(
        200_000,
        1,
        "training experiments of the whole run, all rounds together (each round rounds its share up to whole "
        "robots of sessions_per_robot x K experiments)",
    )
    seed: int = _flag(0, 0, "training seed")
    rounds: int = _flag(8, 1, "collection rounds")
    step_quantile: float = _flag(0.2, 0.0, "quantile of the cliff distance each step goes to, in (0, 0.5)")
    standoff: float = _flag(0.0, 0.0, "relative distance above the cliff the searcher aims at")
    reference: str = "lowest-frequency"
    hidden: list[int] = field(default_factory=lambda: [128, 128])
    sessions_per_robot: int = 8
    robots_per_batch: int = 32
    epochs: int = _flag(4, 1, "epochs per round")
    lr: float = 1e-3
    boldness: float = 0.3
    jitter: float = 0.15
    validation_robots: int = 16


class SessionBatch:
    """Sessions on a batch of robots in lockstep; collects (features, target) and the final errors."""

    def __init__(
        self, env: OscIdSearchEnv, robots: int, per_robot: int, standoff: float = 0.0, rule: str = "lowest-frequency"
    ) -> None:
        self.env, self.per_robot = env, per_robot
        self.env_standoff = standoff
        self.plants = []  # (experiment, optimum, full factors of all-ones) per robot
        n = env.n_links
        for _ in range(robots):
            env.reset()
            assert env.experiment is not None
            # full_factors(f) = [f / optimum, coriolis ratios] = this vector times [f, 1 ... 1]
            self.plants.append((env.experiment, env.optimum.copy(), env.full_factors(np.ones(n))))
        n, k = env.n_links, env.session_length
        self.histories = [History(n, env.low, env.high, k, rule) for _ in range(robots * per_robot)]

    def run(self, net: QuantileNet | None, rng: np.random.Generator, bold: float, jitter: float) -> tuple:
        """All K steps; returns features (S*K, F), targets (S*K, n), final errors (S,), falls (S,)."""
        env, n = self.env, self.env.n_links
        s_count = len(self.histories)
        offsets = rng.uniform(-bold, bold, (s_count, 1)) if bold > 0 else np.zeros((s_count, 1))
        optimum = np.repeat(np.array([p[1] for p in self.plants]), self.per_robot, axis=0)
        xs, ts = [], []
        qi = None if net is None else net.quantiles.index(float(net.meta["step_quantile"]))
        for _ in range(env.session_length):
            x = np.stack([h.features() for h in self.histories])
            ref = np.stack([h.reference for h in self.histories])
            xs.append(x)
            ts.append(distance_target(ref, optimum, self.env_standoff))
            if net is None:
                logd = rng.uniform(-4.0, 0.0, (s_count, n))
            else:
                logd = net(x)[:, :, qi] + offsets + (rng.normal(0.0, jitter, (s_count, n)) if jitter > 0 else 0.0)
            action = propose(ref, logd, env.low, env.high)
            for i, (exp, _, unit) in enumerate(self.plants):
                rows = slice(i * self.per_robot, (i + 1) * self.per_robot)
                tail = np.ones((self.per_robot, len(unit) - n))
                results = exp.run_batch(unit * np.concatenate([action[rows], tail], axis=1))
                for h, a, r in zip(self.histories[rows], action[rows], results, strict=True):
                    entries = np.clip(result_entries(r, env.config.steps), -1.0, 1.0).astype(np.float32)
                    h.add(a, entries)
        final = np.stack([h.reference for h in self.histories])
        errors = np.max(np.abs(final / optimum - 1.0), axis=1)
        falls = np.array([sum(e[0] > 0.5 for e in h.entries) for h in self.histories])
        return np.concatenate(xs), np.concatenate(ts), errors, falls


def make_train_env(settings: Settings, stream: int) -> OscIdSearchEnv:
    """The search env on the compiled engine, its robots drawn from the generator `[seed, stream]`."""
    kwargs: dict[str, Any] = {"session_length": settings.session_length, "steps": settings.steps, "engine": "compiled"}
    env: OscIdSearchEnv = gym.make(settings.env_id, **kwargs).unwrapped  # type: ignore[assignment]
    env.np_random = np.random.default_rng([settings.seed, stream])
    return env


def _fit(
    model: Any, opt: Any, quantiles: list[float], data: tuple[np.ndarray, np.ndarray], settings: Settings, gen: Any
) -> float:
    """Some epochs of Adam on the pinball loss of all quantiles; returns the last epoch's mean loss."""
    import torch

    x = torch.as_tensor(data[0], dtype=torch.float32)
    y = torch.as_tensor((data[1] + 3.0) / 3.0, dtype=torch.float32)
    q = torch.as_tensor(quantiles, dtype=torch.float32)
    total = 0.0
    for _ in range(settings.epochs):
        perm = torch.randperm(len(x), generator=gen)
        total, count = 0.0, 0
        for start in range(0, len(x), 256):
            idx = perm[start : start + 256]
            pred = model(x[idx]).reshape(len(idx), -1, len(q))
            err = y[idx].unsqueeze(-1) - pred
            loss = torch.mean(torch.maximum(q * err, (q - 1.0) * err))
            opt.zero_grad()
            loss.backward()
            opt.step()
            total, count = total + float(loss.detach()) * len(idx), count + len(idx)
        total /= max(count, 1)
    return total


def _export(model: Any, settings: Settings, meta: dict[str, Any]) -> QuantileNet:
    weights = []
    for layer in model:
        if hasattr(layer, "weight"):
            weights += [layer.weight.detach().double().numpy().T.copy(), layer.bias.detach().double().numpy().copy()]
    return QuantileNet([w.astype(np.float32) for w in weights], meta)


def train(settings: Settings, *, progress: bool = True) -> QuantileNet:
    """Train a searcher; returns it with its meta (settings, training curve, wall time).

    `settings.experiments` is the budget of the whole run: round r collects its share, experiments / rounds,
    rounded up to whole robots (`sessions_per_robot` sessions of K experiments each), so the run trains at
    most `rounds` robots' sessions more than asked.

    Raises:
        ValueError: the budget is smaller than one robot's sessions per round (the run would train more than
            asked by a factor, not a rounding).
    """
    session = settings.session_length * settings.sessions_per_robot  # experiments per robot
    if settings.experiments < settings.rounds * session:
        raise ValueError(
            f"--experiments {settings.experiments} is less than {settings.rounds} rounds x one robot's "
            f"{settings.sessions_per_robot} sessions of {settings.session_length} experiments "
            f"({settings.rounds * session}); give --experiments >= {settings.rounds * session} or fewer --rounds"
        )
    import torch
    from tqdm import tqdm

    torch.set_num_threads(1)
    torch.manual_seed(settings.seed)
    gen = torch.Generator().manual_seed(settings.seed)
    n = osc_env.SEARCH_ENV_IDS[settings.env_id]
    k = settings.session_length
    sizes = [feature_size(n), *settings.hidden]
    layers: list[Any] = []
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [torch.nn.Linear(a, b), torch.nn.ReLU()]
    model = torch.nn.Sequential(*layers, torch.nn.Linear(sizes[-1], n * 2))
    quantiles = [settings.step_quantile, 0.5]
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr)
    meta: dict[str, Any] = {
        "env_id": settings.env_id,
        "n_links": n,
        "session_length": k,
        "quantiles": quantiles,
        "step_quantile": settings.step_quantile,
        "standoff": settings.standoff,
        "reference": settings.reference,
        "settings": settings.__dict__,
        "curve": [],
    }
    rng = np.random.default_rng([settings.seed, 3])
    train_env, val_env = make_train_env(settings, 1), make_train_env(settings, 2)
    val = SessionBatch(val_env, settings.validation_robots, 1, rule=settings.reference)
    per_round = settings.experiments // settings.rounds
    xs: list[np.ndarray] = []
    ts: list[np.ndarray] = []
    net: QuantileNet | None = None
    done, start = 0, time.time()
    total = settings.rounds * math.ceil(per_round / session) * session  # what the rounds below run
    bar = tqdm(total=total, unit="exp", disable=not progress, file=sys.stderr, dynamic_ncols=True)
    for rnd in range(settings.rounds):
        collected = 0
        while collected < per_round:
            robots = max(
                1,
                min(settings.robots_per_batch, math.ceil((per_round - collected) / (k * settings.sessions_per_robot))),
            )
            batch = SessionBatch(train_env, robots, settings.sessions_per_robot, settings.standoff, settings.reference)
            x, t, _, _ = batch.run(net, rng, *((settings.boldness, settings.jitter) if net is not None else (0.0, 0.0)))
            xs.append(x)
            ts.append(t)
            step = robots * settings.sessions_per_robot * k
            collected += step
            bar.update(step)
        done += collected
        loss = _fit(model, opt, quantiles, (np.concatenate(xs), np.concatenate(ts)), settings, gen)
        net = _export(model, settings, meta)
        val.histories = [History(n, val_env.low, val_env.high, k, settings.reference) for _ in val.histories]
        _, _, err, falls = val.run(net, rng, 0.0, 0.0)
        point = {
            "round": rnd,
            "experiments": done,
            "loss": round(loss, 5),
            "median_error": float(np.median(err)),
            "falls_per_session": float(np.mean(falls)),
            "seconds": round(time.time() - start, 1),
        }
        meta["curve"].append(point)
        bar.set_postfix(
            round=rnd, val_median=f"{point['median_error']:.2e}", val_falls=f"{point['falls_per_session']:.2f}"
        )
    bar.close()
    meta["train_seconds"] = round(time.time() - start, 1)
    meta["train_experiments"] = done
    assert net is not None
    return QuantileNet(net.weights, meta)


def build_parser() -> argparse.ArgumentParser:
    from oscid.options import Parser, finite_at_least, int_at_least

    d = Settings()
    p = Parser(prog=PROG, description="train the learned searcher on simulated sessions (compiled engine)")
    p.add_argument("--env", default=d.env_id, help=f"learn-to-search env id (default {d.env_id})")
    for f in fields(Settings):
        if "help" in f.metadata:
            low, default = f.metadata["low"], getattr(d, f.name)
            kind = int_at_least(low) if isinstance(default, int) else finite_at_least(low)
            p.add_argument(
                f"--{f.name.replace('_', '-')}",
                type=kind,
                default=default,
                help=f"{f.metadata['help']} (default {default})",
            )
    p.add_argument(
        "--reference",
        choices=("lowest-frequency", "last-standing"),
        default=d.reference,
        help=f"the standing experiment steps start from and the answer (default {d.reference})",
    )
    p.add_argument("--out", required=True, help="path of the searcher file (.npz); its folder must exist")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _main(argv: list[str] | None) -> int:
    from oscid.options import CliError, check_out_folder

    args = build_parser().parse_args(argv)
    if args.env not in osc_env.SEARCH_ENV_IDS:
        raise CliError(f"--env must be one of {sorted(osc_env.SEARCH_ENV_IDS)}, got {args.env!r}")
    if not 0.0 < args.step_quantile < 0.5:
        raise CliError(f"--step-quantile must be in (0, 0.5), got {args.step_quantile!r}")
    out = Path(args.out)
    check_out_folder("--out", args.out)
    names = {f.name for f in fields(Settings)}
    settings = Settings(env_id=args.env, **{k: v for k, v in vars(args).items() if k in names})
    net = train(settings, progress=not args.no_progress)
    net.meta["command"] = " ".join([PROG, *(sys.argv[1:] if argv is None else argv)])
    net.save(out)
    last = net.meta["curve"][-1]
    print(
        json.dumps(
            {
                "out": str(out),
                "train_experiments": net.meta["train_experiments"],
                "train_seconds": net.meta["train_seconds"],
                "validation": last,
            }
        )
    )
    return 0


def main(argv: list[str] | None = None) -> int:
    """Command line: train and write a searcher file (exit 2 on bad input)."""
    from oscid.options import run_cli

    return run_cli(PROG, _main, argv)


if __name__ == "__main__":
    raise SystemExit(main())

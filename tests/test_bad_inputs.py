"""Bad input everywhere gives a clear error naming the value (exit code 2 on the command line)."""

import re

import gymnasium as gym
import numpy as np
import pytest

import osc_env  # noqa: F401
from osc_env.cli import main as oscid
from osc_env.experiment import Experiment, ExperimentConfig
from osc_env.robot import ChainParams

ENV_CASES = [
    ({"masses": [1.0, -1.0, 1.0]}, r"masses must be positive, got \[1.0, -1.0, 1.0\]"),
    ({"lengths": [1.0, 0.0, 1.0]}, r"lengths must be positive, got \[1.0, 0.0, 1.0\]"),
    ({"lengths": -2}, r"lengths must be positive, got \[-2.0, -2.0, -2.0\]"),
    ({"n_links": 0}, "n_links must be an integer >= 1, got 0"),
    ({"n_links": "3"}, "n_links must be an integer >= 1, got '3'"),
    ({"n_links": 2.0}, "n_links must be an integer >= 1, got 2.0"),
    ({"masses": "heavy"}, "masses must be a number or a sequence of 3 numbers, got 'heavy'"),
    ({"coms": [0.5, 0.5]}, r"coms must have 3 entries \(one per link\), got shape \(2,\)"),
    ({"inertias": [0.1, float("inf"), 0.1]}, r"inertias must be finite, got \[0.1, inf, 0.1\]"),
    ({"colour": "red"}, r"unknown option\(s\) \['colour'\]"),
    ({"steps": "many"}, "steps must be an integer >= 1, got 'many'"),
    ({"timestep": -0.01}, "timestep must be a finite number > 0 s, got -0.01"),
    ({"integrator": "rk45"}, "unknown integrator 'rk45'"),
    ({"fall_window": 0}, r"fall_window must be in \(0, pi\] rad, got 0"),
    ({"damping": -1.0}, "damping must be a finite number >= 0 N m s/rad, got -1.0"),
    ({"frictionloss": float("nan")}, "frictionloss must be a finite number >= 0 N m, got nan"),
    ({"torque_limit": 0.0}, r"torque_limit must be a finite number > 0 N m \(or None\), got 0.0"),
    ({"angle_noise": -1e-3}, "angle_noise must be a finite number >= 0 rad, got -0.001"),
    ({"delay": 1.5}, "delay must be an integer >= 0 steps, got 1.5"),
    ({"randomize": 0.7}, r"randomize must be a relative spread in \[0, 0.5\), got 0.7"),
    ({"push": [0.01, "x", 0]}, "push must be 3 joint velocities"),
    ({"tip_impulse": [1.0]}, r"impulse_xz must be 2 finite numbers \(x, z\), got \[1.0\]"),
    ({"fall_penalty": -5}, "fall_penalty must be a positive finite number, got -5"),
    ({"width": 5000}, r"width and height must be in \[1, 1024\] pixels, got 5000 x 480"),
]


@pytest.mark.parametrize("kwargs, message", ENV_CASES)
def test_bad_env_options(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        gym.make("OscId-3dof", **kwargs)


ACTION_CASES = [
    (np.ones(4), r"action must have shape \(5,\) \(f_g1, f_g2, f_g3, f_c2, f_c3\), got shape \(4,\)"),
    (np.ones((5, 1)), r"got shape \(5, 1\)"),
    ([1.1, 1.1, 1.1, 1.0, float("nan")], r"action must be finite, got \[1.1, 1.1, 1.1, 1.0, nan\]"),
    ([1.1, -np.inf, 1.1, 1.0, 1.0], "action must be finite"),
    ([1.1, 1.1, 0.4, 1.0, 1.0], r"action outside the box \[0.5, 2.5\]: \{'f_g3': 0.4\}"),
    ([2.6, 1.1, 1.1, 1.0, 2.7], r"\{'f_g1': 2.6, 'f_c3': 2.7\}"),
    (None, r"action must have shape \(5,\) .*got shape \(\)"),
    ({"f_g1": 1.0}, "action must be 5 mass factors"),
]


@pytest.mark.parametrize("action, message", ACTION_CASES)
def test_bad_actions(action: object, message: str) -> None:
    env = gym.make("OscId-3dof", steps=100)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.unwrapped.step(action)


def test_bad_experiment_calls() -> None:
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=50))
    cases = [
        (lambda: exp.run([1.1, 1.1]), r"factors must have shape \(3,\)"),
        (lambda: exp.run([1.1, 1.1, 1.0], push=[np.nan, 0.0]), r"push must be finite, got \[nan, 0.0\]"),
        (lambda: exp.run([1.1, 1.1, 1.0], seed=-1), "seed must be a non-negative integer, got -1"),
        (lambda: exp.run_batch(np.ones((0, 3))), r"factors must have shape \(N, 3\) with N >= 1, got shape \(0, 3\)"),
        (lambda: exp.run_batch(np.ones((2, 3)), pushes=np.zeros((3, 2))), r"pushes must have shape \(2, 2\)"),
        (lambda: exp.run_batch(np.ones((2, 3)), nthread=-1), "nthread must be a non-negative integer or None, got -1"),
        (lambda: exp.run_batch(np.ones((2, 3)), seeds=[1]), r"seeds must have 2 entries"),
    ]
    for call, message in cases:
        with pytest.raises(ValueError, match=message):
            call()


CLI_CASES = [
    (["sweep", "--env", "OscId-9dof", "1.1"], "unknown env 'OscId-9dof'"),
    (["sweep", "--env", "OscId-2dof", "1.1,1.2"], "factor vector '1.1,1.2' has 2 entries; this env takes 3"),
    (["sweep", "1.1,abc"], "factor vector '1.1,abc' is not a comma-separated list of numbers"),
    (["sweep", "7"], r"action outside the box \[0.5, 2.5\]: \{'f_g1': 7.0\}"),
    (["sweep", "--env-option", "steps", "1.1"], "expected KEY=VALUE, got 'steps'"),
    (["sweep"], "the following arguments are required: factors"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
    (["sweep", "--env-option", "masses=-1", "1.1"], r"masses must be positive, got \[-1.0\]"),
    (["sweep", "--env-option", "wobble=1", "1.1"], r"unknown option\(s\) \['wobble'\]"),
]


@pytest.mark.parametrize("argv, message", CLI_CASES)
def test_bad_cli_input_is_one_line_and_exit_code_2(argv: list, message: str, capsys) -> None:
    assert oscid(argv) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("oscid: error: ")
    assert re.search(message, lines[0]), lines[0]


RESULTS_FILE_CASES = [
    (b"a,b,c\n1,2,3\n", r"exists and is not a benchmark results file \(header \['a', 'b', 'c'\]"),
    (b"\x00\x01garbage\xff\n", r"exists and is not a benchmark results file \(not UTF-8 text\)"),
    (b'{"strategy": "grid"}\n', "exists and is not a benchmark results file"),
]


@pytest.mark.parametrize("content, message", RESULTS_FILE_CASES)
def test_foreign_or_corrupted_results_file_is_refused_untouched(tmp_path, content: bytes, message: str, capsys) -> None:
    from search.bench import main as bench

    out = tmp_path / "results.csv"
    out.write_bytes(content)
    code = bench(["--envs", "OscId-1dof", "--strategies", "random", "--seeds", "1", "--budget", "2", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and re.search(message, err[0]), err
    assert out.read_bytes() == content
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.csv"]  # nothing written beside it


BENCH_FLAG_CASES = [
    (["--strategies", "simulated-annealing"], "unknown strategy 'simulated-annealing'"),
    (["--envs", "CartPole-v1"], "is not a one-experiment OscId env|unknown env"),
    (["--budget", "0"], "--budget must be >= 1, got 0"),
    (["--seeds", "0"], "--seeds must be >= 1, got 0"),
    (["--backend", "dask"], "invalid choice: 'dask'"),
    (["--env-option", "masses=-1"], "masses must be positive"),
    (["--noise", "-1"], "--noise must be a finite level >= 0, got -1.0"),
    (["--noise", "1e-4", "--env-option", "rate_noise=0.1"], r"--noise sets \['rate_noise'\]"),
]


@pytest.mark.parametrize("argv, message", BENCH_FLAG_CASES)
def test_bad_bench_flags(tmp_path, argv: list, message: str, capsys) -> None:
    from search.bench import main as bench

    out = tmp_path / "b.csv"
    assert bench([*argv, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("oscid bench: error: ") and re.search(message, err[0]), err
    assert not out.exists()


BASELINE_CLI_CASES = [
    ("baselines.rl", [], "the following arguments are required: --algo"),
    ("baselines.rl", ["--algo", "dqn"], r"argument --algo: invalid choice: 'dqn'"),
    ("baselines.rl", ["--algo", "ppo", "--budget", "0"], "argument --budget: expected an integer >= 1, got 0"),
    ("baselines.rl", ["--algo", "ppo", "--budget", "many"], "argument --budget: expected an integer >= 1, got 'many'"),
    ("baselines.rl", ["--algo", "ppo", "--seed", "-3"], "argument --seed: expected an integer >= 0, got -3"),
    ("baselines.rl", ["--algo", "ppo", "--n-envs", "0"], "argument --n-envs: expected an integer >= 1, got 0"),
    ("baselines.rl", ["--algo", "ppo", "--steps", "1e9"], "argument --steps: expected an integer >= 1, got '1e9'"),
    ("baselines.rl", ["--algo", "ppo", "--env", "CartPole-v1"], "--env must be a one-experiment OscId env"),
    ("baselines.rl", ["--algo", "ppo", "--env", "OscIdSearch-1dof"], "--env must be a one-experiment OscId env"),
    ("baselines.rl", ["--algo", "ppo", "--verbose", "7"], r"argument --verbose: invalid choice: 7"),
    ("baselines.rl", ["--algo", "ppo", "--save", "/no/such/dir/m"], "--save '/no/such/dir/m': folder '/no/such/dir'"),
    ("baselines.rl", ["--algo", "ppo", "--frobnicate"], "unrecognized arguments: --frobnicate"),
    ("baselines.learn_to_search", ["--env", "OscId-1dof"], r"--env must be one of \['OscIdSearch-1dof'"),
    ("baselines.learn_to_search", ["--session-length", "0"], "argument --session-length: expected an integer >= 1"),
    ("baselines.learn_to_search", ["--fall-cost", "nan"], "argument --fall-cost: expected a finite number >= 0"),
    ("baselines.learn_to_search", ["--fall-cost", "-1"], "argument --fall-cost: expected a finite number >= 0"),
    ("baselines.learn_to_search", ["--train-experiments", "x"], "argument --train-experiments: expected an integer"),
    ("baselines.learn_to_search", ["--eval-robots", "0"], "argument --eval-robots: expected an integer >= 1, got 0"),
    ("baselines.learn_to_search", ["--steps", "0"], "argument --steps: expected an integer >= 1, got 0"),
    ("baselines.learn_to_search", ["--save", "/no/such/dir/m"], "--save '/no/such/dir/m': folder '/no/such/dir'"),
]


@pytest.mark.parametrize("module, argv, message", BASELINE_CLI_CASES)
def test_bad_baseline_flags_are_one_line_and_exit_code_2(tmp_path, monkeypatch, module, argv, message, capsys) -> None:
    import importlib

    monkeypatch.chdir(tmp_path)
    main = importlib.import_module(module).main
    assert main(argv) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"python -m {module}: error: "), lines
    assert re.search(message, lines[0]), lines[0]
    assert out == "" and list(tmp_path.iterdir()) == []  # nothing trained, nothing written


def test_every_flag_of_every_command_line_has_help_text() -> None:
    import argparse

    from baselines import learn_to_search, rl
    from osc_env.cli import build_parser

    parsers = [rl.build_parser(), learn_to_search.build_parser(), build_parser()]
    for p in list(parsers):
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                parsers.extend(action.choices.values())
    try:
        from search.bench import build_parser as bench_parser
    except ImportError:  # the bench package names it in its cli module
        from search.bench.cli import build_parser as bench_parser
    parsers.append(bench_parser())
    missing = [
        f"{p.prog} {'/'.join(a.option_strings) or a.dest}"
        for p in parsers
        for a in p._actions
        if not isinstance(a, argparse._SubParsersAction) and not (a.help and a.help.strip())
    ]
    assert missing == []


def test_version() -> None:
    import subprocess
    import sys

    assert re.fullmatch(r"\d+\.\d+\.\d+", osc_env.__version__)
    with pytest.raises(SystemExit) as done:
        oscid(["--version"])
    assert done.value.code == 0
    proc = subprocess.run([sys.executable, "-m", "osc_env.cli", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == f"oscid {osc_env.__version__}"

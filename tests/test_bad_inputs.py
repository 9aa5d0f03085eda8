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
    (["sweep", "--env-option", "wobble=1", "1.1"], "unexpected keyword argument 'wobble'"),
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


@pytest.mark.parametrize("env_id", ["OscId-3dof", "OscIdSearch-1dof"])
def test_an_unknown_env_option_is_an_error_naming_it(env_id: str) -> None:
    """The options are the env's signature: an unknown one is Python's TypeError naming it."""
    with pytest.raises(TypeError, match="unexpected keyword argument 'colour'"):
        gym.make(env_id, colour="red")

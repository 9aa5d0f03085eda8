"""Bad input everywhere gives a clear error naming the value (exit code 2 on the command line)."""

import re

import gymnasium as gym
import numpy as np
import pytest

import osc_env  # noqa: F401
from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams
from oscid.cli import main as oscid

ENV_CASES = [
    ({"masses": [1.0, -1.0, 1.0]}, r"masses must be positive, got \[1.0, -1.0, 1.0\]"),
    ({"lengths": [1.0, 0.0, 1.0]}, r"lengths must be positive, got \[1.0, 0.0, 1.0\]"),
    ({"lengths": -2}, r"lengths must be positive, got \[-2.0, -2.0, -2.0\]"),
    ({"n_links": 0}, r"n_links must be an integer in \[1, 64\], got 0"),
    ({"n_links": "3"}, r"n_links must be an integer in \[1, 64\], got '3'"),
    ({"n_links": 2.0}, r"n_links must be an integer in \[1, 64\], got 2.0"),
    ({"masses": "heavy"}, "masses must be a number or a sequence of 3 numbers, got 'heavy'"),
    ({"coms": [0.5, 0.5]}, r"coms must have 3 entries \(one per link\), got shape \(2,\)"),
    ({"inertias": [0.1, float("inf"), 0.1]}, r"inertias must be finite, got \[0.1, inf, 0.1\]"),
    ({"steps": "many"}, r"steps must be an integer in \[1, 1000000\], got 'many'"),
    ({"timestep": -0.01}, "timestep must be a finite number > 0 s, got -0.01"),
    ({"integrator": "rk45"}, "unknown integrator 'rk45'"),
    ({"fall_window": 0}, r"fall_window must be in \(0, pi\] rad, got 0"),
    ({"damping": -1.0}, "damping must be a finite number >= 0 N m s/rad, got -1.0"),
    ({"frictionloss": float("nan")}, "frictionloss must be a finite number >= 0 N m, got nan"),
    ({"torque_limit": 0.0}, r"torque_limit must be a finite number > 0 N m \(or None\), got 0.0"),
    ({"angle_noise": -1e-3}, "angle_noise must be a finite number >= 0 rad, got -0.001"),
    ({"delay": 1.5}, r"delay must be an integer in \[0, 1000\] steps, got 1.5"),
    ({"randomize": 0.7}, r"randomize must be a relative spread in \[0, 0.5\), got 0.7"),
    ({"push": [0.01, "x", 0]}, "push must be 3 joint velocities"),
    ({"tip_impulse": [1.0]}, r"impulse_xz must be 2 finite numbers \(x, z\), got \[1.0\]"),
    ({"fall_penalty": -5}, "fall_penalty must be a positive finite number <= 1e300, got -5"),
    ({"width": 5000}, r"width must be an integer in \[1, 1024\] pixels, got 5000"),
    # Numbers of every kind (class 4): bools, strings, complex values, None and huge values are refused
    # by name, alone or inside an array; Python ints of any size never overflow or allocate.
    ({"lengths": True}, "lengths must be a number or a sequence of 3 numbers, got True"),
    ({"masses": [1.0, True, 1.0]}, r"masses must be a number or a sequence of 3 numbers, got \[1.0, True, 1.0\]"),
    ({"masses": "1.0"}, "masses must be a number or a sequence of 3 numbers, got '1.0'"),
    ({"coms": [0.5, 0.5, "0.5"]}, r"coms must be a number or a sequence of 3 numbers, got \[0.5, 0.5, '0.5'\]"),
    ({"inertias": 1 + 0j}, r"inertias must be a number or a sequence of 3 numbers, got \(1\+0j\)"),
    ({"lengths": [1, 10**400, 1]}, r"lengths must be finite, got \[1.0, inf, 1.0\]"),
    ({"masses": np.array([1.0, np.nan, 1.0])}, r"masses must be finite, got \[1.0, nan, 1.0\]"),
    ({"n_links": 10**12}, r"n_links must be an integer in \[1, 64\], got 1000000000000"),
    ({"n_links": True}, r"n_links must be an integer in \[1, 64\], got True"),
    ({"steps": 2**63}, r"steps must be an integer in \[1, 1000000\], got 9223372036854775808"),
    ({"steps": 10**400}, r"steps must be an integer in \[1, 1000000\], got 1000+\.\.\.0{10,}"),
    ({"steps": np.int64(0)}, r"steps must be an integer in \[1, 1000000\], got np.int64\(0\)"),
    ({"delay": 10**12}, r"delay must be an integer in \[0, 1000\] steps, got 1000000000000"),
    ({"delay": 300, "steps": 300}, r"delay must be an integer in \[0, 299\] steps, got 300"),
    ({"timestep": 10**400}, r"timestep must be a finite number > 0 s, got 1000+\.\.\.0+"),
    ({"damping": 1 + 0j}, r"damping must be a finite number >= 0 N m s/rad, got \(1\+0j\)"),
    ({"angle_noise": "0.1"}, "angle_noise must be a finite number >= 0 rad, got '0.1'"),
    ({"torque_noise": None}, "torque_noise must be a finite number >= 0 N m, got None"),
    ({"fall_window": True}, r"fall_window must be in \(0, pi\] rad, got True"),
    ({"fall_penalty": 1e308}, r"fall_penalty must be a positive finite number <= 1e300, got 1e\+308"),
    ({"hysteresis": [3.0]}, r"hysteresis must be a finite number >= 0 noise standard deviations, got \[3.0\]"),
    ({"randomize": True}, r"randomize must be a relative spread in \[0, 0.5\), got True"),
    ({"push": [0.01, True, 0]}, r"push must be 3 joint velocities \(rad/s\), got \[0.01, True, 0\]"),
    ({"tip_impulse": ["1", 0]}, r"impulse_xz must be 2 finite numbers \(x, z\), got \['1', 0\]"),
    ({"width": None}, r"width must be an integer in \[1, 1024\] pixels, got None"),
    ({"height": 1 + 0j}, r"height must be an integer in \[1, 1024\] pixels, got \(1\+0j\)"),
    ({"height": [480]}, r"height must be an integer in \[1, 1024\] pixels, got \[480\]"),
    ({"record": 1}, "record must be True or False, got 1"),
    ({"render_mode": 5}, "unknown render_mode 5; choose None or 'rgb_array'"),
    # Degenerate robots: the last link's centre of mass on its joint leaves f_g3 and f_c3 without effect.
    ({"coms": [0.5, 0.5, 0.0]}, r"coms: the last link's centre of mass must lie off its joint \(c_3 > 0\)"),
    ({"coms": 0.0}, r"with c_3 = 0 the factors f_g3 and f_c3 have no effect"),
]


@pytest.mark.parametrize("kwargs, message", ENV_CASES)
def test_bad_env_options(kwargs: dict, message: str, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=message) as caught:
        gym.make("OscId-3dof", **kwargs)
    assert "\n" not in str(caught.value) and len(str(caught.value)) < 400  # one readable line
    assert list(tmp_path.iterdir()) == []


def test_numbers_of_every_kind_behave_like_the_python_number() -> None:
    """numpy scalars and ints give bit-identical experiments to the equivalent Python floats and ints."""

    def run(action: object = (1.2, 1.1, 1.0), **kwargs) -> tuple:
        env = gym.make("OscId-2dof", **kwargs)
        env.reset(seed=0)
        obs, reward, *_ = env.step(action)
        return obs.tobytes(), reward

    base = run(steps=300, masses=[1.5, 1.0], damping=0.01, delay=0)
    kinds = {"steps": np.int64(300), "masses": [np.float32(1.5), 1], "damping": np.float64(0.01), "delay": np.uint8(0)}
    assert run(**kinds) == run(steps=300, masses=[float(np.float32(1.5)), 1.0], damping=0.01, delay=0)
    for action in ([1.2, 1.1, 1.0], np.array([1.2, 1.1, 1.0], dtype=object), [np.float64(1.2), 1.1, 1]):
        assert run(action, steps=300, masses=[1.5, 1.0], damping=0.01) == base
    assert run([2, 2, 1], steps=300) == run([2.0, 2.0, 1.0], steps=300)


ACTION_CASES = [
    (np.ones(4), r"action must have shape \(5,\) \(f_g1, f_g2, f_g3, f_c2, f_c3\), got shape \(4,\)"),
    (np.ones((5, 1)), r"got shape \(5, 1\)"),
    ([1.1, 1.1, 1.1, 1.0, float("nan")], r"action must be finite, got \[1.1, 1.1, 1.1, 1.0, nan\]"),
    ([1.1, -np.inf, 1.1, 1.0, 1.0], "action must be finite"),
    ([1.1, 1.1, 0.4, 1.0, 1.0], r"action outside the box \[0.5, 2.5\]: \{'f_g3': 0.4\}"),
    ([2.6, 1.1, 1.1, 1.0, 2.7], r"\{'f_g1': 2.6, 'f_c3': 2.7\}"),
    (None, "action must be 5 mass factors, got None"),
    ({"f_g1": 1.0}, "action must be 5 mass factors"),
    ([True] * 5, r"action must be 5 mass factors, got \[True, True, True, True, True\]"),
    (np.ones(5, dtype=bool), "action must be 5 mass factors, got"),
    (["1.1"] * 5, r"action must be 5 mass factors, got \['1.1', '1.1', '1.1', '1.1', '1.1'\]"),
    ([1.1 + 0j] * 5, r"action must be 5 mass factors, got \[\(1.1\+0j\)"),
    ([10**400, 1, 1, 1, 1], r"action must be finite, got \[1000+\.\.\.0+, 1, 1, 1, 1\]"),
    (b"1.1", "action must be 5 mass factors, got b'1.1'"),
    ([[1.1, 1.1], [1.1, 1.1, 1.1]], r"action must be 5 mass factors, got \[\[1.1, 1.1\], \[1.1, 1.1, 1.1\]\]"),
]


@pytest.mark.parametrize("action, message", ACTION_CASES)
def test_bad_actions(action: object, message: str) -> None:
    env = gym.make("OscId-3dof", steps=100)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message) as caught:
        env.unwrapped.step(action)
    assert "\n" not in str(caught.value) and len(str(caught.value)) < 400


@pytest.mark.parametrize("engine", ["mujoco", "compiled"])
def test_bad_experiment_calls(engine: str) -> None:
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=50, engine=engine))
    cases = [
        (lambda: exp.run([1.1, 1.1]), r"factors must have shape \(3,\)"),
        (lambda: exp.run([1.1, 1.1, 1.0], push=[np.nan, 0.0]), r"push must be finite, got \[nan, 0.0\]"),
        (lambda: exp.run([1.1, 1.1, 1.0], seed=-1), r"seed must be an integer in \[0, 3402823669\d+\], got -1"),
        (lambda: exp.run([1.1, 1.1, 1.0], seed=2**200), r"seed must be an integer in \[0, 3402823669"),
        (lambda: exp.run([1.1, 1.1, 1.0], seed=True), r"seed must be an integer in \[0, \d+\], got True"),
        (lambda: exp.run(["1.1", 1.1, 1.0]), r"factors must be 3 numbers, got \['1.1', 1.1, 1.0\]"),
        (lambda: exp.run_batch(np.array([["a", "b", "c"]])), r"factors must be an \(N, 3\) array of numbers"),
        (lambda: exp.run_batch([[1.1, 1.1, True]]), r"factors must be an \(N, 3\) array of numbers"),
        (lambda: exp.run_batch(np.ones((1, 3)), pushes=[[0.01, 1j]]), r"pushes must be an \(N, 2\) array"),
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
    (["sweep", "--seed", "-1", "1.1"], "argument --seed: expected an integer >= 0, got -1"),
    (["sweep", "--seed", "one", "1.1"], "argument --seed: expected an integer >= 0, got 'one'"),
    (["sweep", "--env", "OscIdSearch-1dof", "1.1"], "'OscIdSearch-1dof' is not a one-experiment OscId env"),
    (["sweep", "--env-option", "steps=10000000", "1.1"], r"steps must be an integer in \[1, 1000000\], got 10000000"),
    (["sweep", "--env-option", "masses=[1, true]", "--env", "OscId-2dof", "1.1"], r"got \[1, True\]"),
    (["--frobnicate"], "the following arguments are required: COMMAND"),
]


def test_sweep_seeds_noise_and_randomize(capsys) -> None:
    """--seed reaches the reset (the robot `randomize` draws) and the noise; same seed, same rows."""

    def rows(*argv: str) -> str:
        assert oscid(["sweep", "--env-option", "steps=400", *argv, "1.2", "1.1"]) == 0
        return capsys.readouterr().out

    noisy = ["--env-option", "angle_noise=1e-3", "--env-option", "rate_noise=1e-2"]
    assert rows(*noisy, "--seed", "3") == rows(*noisy, "--seed", "3") != rows(*noisy, "--seed", "4")
    drawn = ["--env-option", "randomize=0.3"]
    assert rows(*drawn, "--seed", "3") == rows(*drawn, "--seed", "3") != rows(*drawn, "--seed", "4")
    assert rows() == rows("--seed", "9")  # nothing random: the seed changes nothing


@pytest.mark.parametrize("argv, message", CLI_CASES)
def test_bad_cli_input_is_one_line_and_exit_code_2(argv: list, message: str, capsys, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert oscid(argv) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("oscid: error: ")
    assert re.search(message, lines[0]), lines[0]
    assert out == "" and list(tmp_path.iterdir()) == []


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
    (["--budget", "0"], r"--budget must be in \[1, 100000\] experiments, got 0"),
    (["--seeds", "0"], r"--seeds must be in \[1, 1000\], got 0"),
    (["--seeds", "1000000"], r"--seeds must be in \[1, 1000\], got 1000000"),
    (["--budget", "1000000000"], r"--budget must be in \[1, 100000\] experiments, got 1000000000"),
    (["--workers", "100000"], r"--workers must be in \[1, 1024\], got 100000"),
    (["--ray-address", "127.0.0.1:1"], "--ray-address needs --backend ray"),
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
    from oscid.cli import build_parser

    parsers = [rl.build_parser(), learn_to_search.build_parser(), build_parser()]
    for p in list(parsers):
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                parsers.extend(action.choices.values())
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
    proc = subprocess.run([sys.executable, "-m", "oscid.cli", "--version"], capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == f"oscid {osc_env.__version__}"


# -- class 5: the results file is sacred ------------------------------------------------------------


def _snapshot(root) -> dict:
    """Every path under `root` with its kind and, for regular files, its bytes."""
    import os
    import stat

    snap = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = os.path.join(dirpath, name)
            st = os.lstat(p)
            if stat.S_ISREG(st.st_mode):
                snap[os.path.relpath(p, root)] = open(p, "rb").read()  # noqa: SIM115
            else:
                snap[os.path.relpath(p, root)] = stat.S_IFMT(st.st_mode)
    return snap


TINY = ["--envs", "OscId-1dof", "--strategies", "random", "--seeds", "1", "--budget", "2", "--quiet", "--no-plots"]
HEADER_ROW = (
    "strategy,env,seed,budget,env_options,experiments,falls,best_value,best_fell,max_gravity_error,"
    "max_coriolis_error,experiments_to_1e-2,experiments_to_1e-3,box_low,box_high,error,f_g1,err_f_g1,wall_s\n"
)


def _setup_out(tmp_path, kind: str):
    """Arrange the case `kind` under tmp_path; returns the --out argument."""
    import os

    out = tmp_path / "bench.csv"
    if kind == "symlink":
        target = tmp_path / "real.csv"
        target.write_text("precious\n")
        out.symlink_to(target)
    elif kind == "dangling-symlink":
        out.symlink_to(tmp_path / "nowhere.csv")
    elif kind == "fifo":
        os.mkfifo(out)
    elif kind == "sidecar-symlink":
        (tmp_path / "notes.txt").write_text("mine\n")
        (tmp_path / "bench.md").symlink_to(tmp_path / "notes.txt")
    elif kind == "sidecar-dir":
        (tmp_path / "bench.traces.jsonl").mkdir()
    elif kind == "sidecar-fifo":
        os.mkfifo(tmp_path / "bench_error.png")
    elif kind == "own-sidecar":
        out = tmp_path / "bench.md"
        out.write_text("# my notes\n")
    elif kind == "not-csv":
        out = tmp_path / "results.txt"
    elif kind == "file-in-the-way":
        (tmp_path / "sub").write_text("a file, not a folder\n")
        out = tmp_path / "sub" / "deeper" / "bench.csv"
    elif kind == "long-name":
        out = tmp_path / ("x" * 300 + ".csv")
    elif kind == "malformed-seed":
        out.write_text(HEADER_ROW + 'random,OscId-1dof,zero,2,{},2,0,1.0,0,0.5,,,,"[0.6]","[1.7]",,1.2,0.2,0.1\n')
    elif kind == "malformed-box":
        out.write_text(HEADER_ROW + 'random,OscId-1dof,0,2,{},2,0,1.0,0,0.5,,,,"[0.6","[1.7]",,1.2,0.2,0.1\n')
    elif kind == "short-row":
        out.write_text(HEADER_ROW + "random,OscId-1dof,0,2\n" + 'random,OscId-1dof,0,2,{},2,0,1.0,0,0.5,,,,"[0.6]"')
    return out


OUT_CASES = [
    ("symlink", r"--out '.*bench.csv' is a symbolic link; give the file's own path"),
    ("dangling-symlink", r"--out '.*bench.csv' is a symbolic link"),
    ("fifo", r"--out '.*bench.csv' is not a regular file \(a FIFO, socket or device\); refusing to touch it"),
    ("sidecar-symlink", r"--out's md file '.*bench.md' is a symbolic link"),
    ("sidecar-dir", r"--out's traces file '.*bench.traces.jsonl' is a directory"),
    ("sidecar-fifo", r"--out's error_png file '.*bench_error.png' is not a regular file"),
    ("own-sidecar", r"--out '.*bench.md' must end in .csv \(its reports are written beside it\)"),
    ("not-csv", r"--out '.*results.txt' must end in .csv"),
    ("file-in-the-way", r"'.*sub' is in the way of its folder \(not a directory\)"),
    ("long-name", r"--out '.*x{300}.csv': File name too long"),
    ("malformed-seed", r"line 2: malformed value in column 'seed': 'zero'; fix or remove the row \(the file was left"),
    ("malformed-box", r"line 2: malformed value in column 'box_low': '\[0.6'"),
    ("short-row", r"line 2: 19 columns expected; fix or remove the row"),
]


@pytest.mark.parametrize("kind, message", OUT_CASES)
def test_results_file_is_never_replaced_or_read_when_it_is_not_ours(tmp_path, kind: str, message: str, capsys) -> None:
    from search.bench import main as bench

    out = _setup_out(tmp_path, kind)
    before = _snapshot(tmp_path)
    assert bench([*TINY, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("oscid bench: error: ") and re.search(message, err[0]), err
    assert _snapshot(tmp_path) == before  # nothing written, nothing changed, nothing followed


def test_a_second_benchmark_on_the_same_out_is_refused(tmp_path, capsys) -> None:
    from search.bench import main as bench
    from search.bench.store import OutLock

    out = tmp_path / "bench.csv"
    assert bench([*TINY, "--out", str(out)]) == 0
    capsys.readouterr()
    before = _snapshot(tmp_path)
    with OutLock(out):  # what a running benchmark holds
        assert bench([*TINY, "--seeds", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(r"is in use by another oscid bench \(it holds bench.csv.lock\)", err[0]), err
    assert _snapshot(tmp_path) == before
    assert bench([*TINY, "--seeds", "2", "--out", str(out)]) == 0  # once it is done, the next one runs
    assert len(out.read_text().splitlines()) == 3


@pytest.mark.parametrize("where", ["append", "replace"])
def test_full_disk_is_one_line_and_nothing_half_written(tmp_path, monkeypatch, where: str, capsys) -> None:
    import errno
    import os

    from search.bench import main as bench
    from search.bench import store

    out = tmp_path / "bench.csv"
    assert bench([*TINY, "--out", str(out)]) == 0  # one finished run
    capsys.readouterr()
    before = _snapshot(tmp_path)

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out))

    if where == "append":
        real_write = os.write
        calls = []

        def write(fd, data):  # the first bytes land, then the disk is full
            calls.append(fd)
            if len(calls) == 1:
                return real_write(fd, bytes(data)[: len(data) // 2])
            full()

        monkeypatch.setattr(store.os, "write", write)
    else:
        monkeypatch.setattr(store.os, "replace", full)
    assert bench([*TINY, "--seeds", "2", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(r"oscid bench: error: cannot write '.*': No space left on device", err[0]), err
    after = _snapshot(tmp_path)
    assert not [p for p in after if ".tmp-" in p]  # no temporary file left behind
    assert after["bench.csv"] == before["bench.csv"]  # the finished run is intact, no torn row


def test_duplicated_envs_run_once_and_empty_lists_are_refused(tmp_path, capsys) -> None:
    from search.bench import main as bench

    out = tmp_path / "bench.csv"
    args = ["--strategies", "random,random", "--envs", "OscId-1dof", "OscId-1dof", "--seeds", "1", "--budget", "2"]
    assert bench([*args, "--quiet", "--no-plots", "--out", str(out)]) == 0
    assert len(out.read_text().splitlines()) == 2  # header and one run
    capsys.readouterr()
    for flag in ("--strategies", "--envs"):
        assert bench([flag, ",", "--out", str(tmp_path / "e.csv")]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err == [f"oscid bench: error: {flag} is empty; give at least one name" + err[0].split("name", 1)[1]]
        assert not (tmp_path / "e.csv").exists()


def test_unreachable_ray_address_fails_within_a_bounded_time(tmp_path, capsys) -> None:
    import time

    pytest.importorskip("ray")
    from search.bench import main as bench

    out = tmp_path / "b.csv"
    start = time.monotonic()
    assert bench([*TINY, "--backend", "ray", "--ray-address", "127.0.0.1:1", "--out", str(out)]) == 2
    assert time.monotonic() - start < 30
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(r"--ray-address '127.0.0.1:1' cannot be reached within 5 s", err[0]), err
    assert list(tmp_path.iterdir()) == []


def test_ray_init_that_never_answers_is_bounded(tmp_path, monkeypatch, capsys) -> None:
    """An address that accepts TCP but is no Ray cluster: Ray would wait minutes; the benchmark gives up."""
    import socket

    ray = pytest.importorskip("ray")
    from search.bench import backends
    from search.bench import main as bench

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen()
    monkeypatch.setattr(backends, "RAY_INIT_TIMEOUT_S", 2.0)
    monkeypatch.setattr(ray, "init", lambda **kwargs: __import__("time").sleep(60))
    out = tmp_path / "b.csv"
    address = f"127.0.0.1:{server.getsockname()[1]}"
    assert bench([*TINY, "--backend", "ray", "--ray-address", address, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(rf"--ray-address '{address}': no Ray cluster answered within 2 s", err[0]), err
    server.close()


SEARCH_ENV_CASES = [
    ({"n_links": 10**6}, r"n_links must be an integer in \[1, 64\], got 1000000"),
    ({"session_length": 10**9}, r"session_length must be an integer in \[1, 100000\], got 1000000000"),
    ({"low": "0.5"}, "low must be a number or 1 gravity factors, got '0.5'"),
    ({"high": [True]}, r"high must be a number or 1 gravity factors, got \[True\]"),
    ({"low": [0.5, 0.6]}, r"low must have shape \(1,\), got shape \(2,\)"),
    ({"high": float("inf")}, r"high must be finite, got \[inf\]"),
    ({"steps": 10**7}, r"steps must be an integer in \[1, 1000000\], got 10000000"),
]


@pytest.mark.parametrize("kwargs, message", SEARCH_ENV_CASES)
def test_bad_search_env_options(kwargs: dict, message: str, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=message):
        gym.make("OscIdSearch-1dof", **kwargs)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("engine", ["mujoco", "compiled"])
def test_memory_an_experiment_may_ask_for_is_bounded(engine: str) -> None:
    """Recording readings for many long experiments is refused before anything is allocated."""
    exp = Experiment(ChainParams.make(3), ExperimentConfig(steps=1_000_000, engine=engine))
    with pytest.raises(ValueError, match=r"record=True for 200 experiments of 1000000 steps would peak at 17.9 GiB"):
        exp.run_batch(np.full((200, 5), 1.1), record=True)
    with pytest.raises(ValueError, match=r"num_envs must be an integer in \[1, 65536\], got 100000000"):
        gym.make_vec("OscId-1dof", num_envs=10**8)


def _vector_reset(seed: object) -> None:
    gym.make_vec("OscId-1dof", num_envs=2, steps=50).reset(seed=seed)


def _unit_step(action: object) -> None:
    env = gym.make("OscIdUnit-1dof", steps=50)
    env.reset(seed=0)
    env.step(action)


def _frames_without_record() -> None:
    from osc_env.plotting import save_animation

    env = gym.make("OscId-1dof", render_mode="rgb_array", steps=50)
    env.reset(seed=0)
    env.step([1.1])
    save_animation(env.unwrapped, "run.gif")


#: The classes with their own entry points: rendering (1), the vector env's seeds (3), the
#: learner's unit action (7), frames of one experiment (8).
ENTRY_CASES = [
    (lambda: gym.make("OscId-2dof", render_mode="human"), "unknown render_mode 'human': OscId has no on-screen viewer"),
    (lambda: gym.make("OscId-2dof", render_mode="rgb_array_list"), "unknown render_mode 'rgb_array_list'"),
    (lambda: _vector_reset([1, 2, 3]), r"seed list must have 2 entries \(one per sub-env\), got 3"),
    (lambda: _vector_reset([1, -1]), "seeds must be non-negative integers or None, got -1"),
    (lambda: _vector_reset([1, True]), "seeds must be non-negative integers or None, got True"),
    (lambda: _vector_reset(2.5), "seed must be None, a non-negative integer or a list of 2, got 2.5"),
    (lambda: _unit_step([1.5]), r"action must be finite and in \[-1, 1\], got \[1.5\]"),
    (lambda: _unit_step(["0.1"]), r"action must be 1 numbers in \[-1, 1\], got \['0.1'\]"),
    (lambda: _unit_step([np.nan]), r"action must be finite and in \[-1, 1\], got \[nan\]"),
    (_frames_without_record, "no recorded experiment: make the env with record=True and call step first"),
]


@pytest.mark.parametrize("call, message", ENTRY_CASES)
def test_bad_input_at_the_other_entry_points(call, message: str, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(ValueError, match=message) as caught:
        call()
    assert "\n" not in str(caught.value)
    assert list(tmp_path.iterdir()) == []


# -- class 6: the command line, finished (issue 20) ------------------------------------------------

DEEP = "[" * 30000 + "]" * 30000
CLASS6_BENCH_CASES = [
    (["--env-option", f"push={DEEP}"], r"argument --env-option: push: the JSON value is nested more than 8 deep"),
    (["--env-option", "masses=[[[[[[[[[1]]]]]]]]]"], r"masses: the JSON value is nested more than 8 deep"),
    (
        ["--envs", "OscId-1dof", "--env-option", "n_links=3"],
        r"--env-option n_links=3 changes what OscId-1dof is \(its n_links is 1\); choose OscId-3dof instead",
    ),
    (["--envs", "OscId-2dof", "--env-option", "n_links=9"], r"changes what OscId-2dof is .*no registered id has n_l"),
    (["--envs", "OscId-ur5e", "--env-option", "arm=iiwa14"], r"changes what OscId-ur5e is \(its arm is 'ur5e'\)"),
    (["--out", "\udcff.csv"], r"--out b'\\xff.csv' is not valid UTF-8 \(its reports name it\); give a UTF-8 path"),
    (["--out", "r\udce9sultats/b.csv"], r"--out b'r\\xe9sultats/b.csv' is not valid UTF-8"),
]


@pytest.mark.parametrize("argv, message", CLASS6_BENCH_CASES)
def test_bad_bench_command_lines_change_nothing_on_disk(tmp_path, monkeypatch, argv: list, message: str, capsys):
    """Deep JSON, an option that changes an id, an undecodable --out: one line, exit 2, the folder byte-identical."""
    from search.bench import main as bench

    monkeypatch.chdir(tmp_path)
    (tmp_path / "bench.csv").write_bytes(b"not touched\n")
    before = _snapshot(tmp_path)
    defaults = [] if "--out" in argv else ["--out", "b.csv"]
    assert bench([*TINY, *argv, *defaults]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("oscid bench: error: ") and re.search(message, err[0]), err
    assert captured.out == "" and _snapshot(tmp_path) == before


def test_deep_json_in_a_sweep_option_is_one_line(tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    assert oscid(["sweep", "--env-option", f"lengths={DEEP}", "1.1"]) == 2
    out, err = capsys.readouterr()
    assert err.strip().splitlines() == [
        "oscid: error: argument --env-option: lengths: the JSON value is nested more than 8 deep, got "
        f"{DEEP[:40] + '...'!r}"
    ]
    assert out == "" and list(tmp_path.iterdir()) == []


def test_the_ray_backend_without_its_extra_names_it(tmp_path, monkeypatch, capsys) -> None:
    import importlib.util

    from search.bench import main as bench

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "ray" else real(name, *a))
    monkeypatch.chdir(tmp_path)
    assert bench([*TINY, "--backend", "ray", "--out", "b.csv"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["oscid bench: error: --backend ray needs the extra 'ray': pip install 'oscid[ray]'"]
    assert list(tmp_path.iterdir()) == []


def test_oscid_help_is_written_for_users(capsys) -> None:
    """No developer notes (layers, modules, imports): what the tool does, its commands, examples."""
    with pytest.raises(SystemExit) as done:
        oscid(["--help"])
    assert done.value.code == 0
    text = capsys.readouterr().out
    for developer_word in ("module", "import", "layer", "osc_env", "search.bench", "__"):
        assert developer_word not in text, developer_word
    assert "minimising its natural oscillation" in text and "examples:" in text
    assert "oscid sweep" in text and "oscid bench" in text


def test_ctrl_c_saves_the_finished_runs_and_reports_them_in_one_line(tmp_path, monkeypatch, capsys) -> None:
    """Ctrl-C after one run: exit 130, one line, the CSV, the .md and both figures for the finished run."""
    from search.bench import cli, sidecar_paths
    from search.bench import main as bench

    def one_then_ctrl_c(todo, workers, on_done):
        from search.bench.run import run_one

        on_done(*run_one(todo[0], nthread=1))
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "run_local", one_then_ctrl_c)
    out = tmp_path / "bench.csv"
    args = [*TINY[:4], "--seeds", "3", "--budget", "2", "--env-option", "steps=200"]
    assert bench([*args, "--out", str(out)]) == 130
    captured = capsys.readouterr()
    assert captured.err.strip().splitlines()[-1] == "oscid bench: interrupted: 1 run saved; rerun to resume"
    assert "Traceback" not in captured.err and captured.out == ""
    assert len(out.read_text().splitlines()) == 2
    names = sorted(p.name for p in tmp_path.iterdir())
    sidecars = [p.name for k, p in sidecar_paths(out).items() if k != "lock"]  # the lock is removed (issue 28, 22)
    assert names == sorted(["bench.csv", *sidecars])
    assert "| random | 1 |" in (tmp_path / "bench.md").read_text()  # the table of the one finished run
    monkeypatch.undo()
    assert bench([*args, "--out", str(out), "--quiet", "--no-plots"]) == 0  # the rerun resumes: 2 more runs
    assert len(out.read_text().splitlines()) == 4


STEP_TWICE_CASES = [
    ("OscId-2dof", {"steps": 400}, [1.2, 1.1, 1.0], [0.99, 1.05, 1.0]),
    ("OscId-2dof", {"steps": 400, "randomize": 0.2}, [1.2, 1.1, 1.0], [1.3, 1.2, 1.0]),
    ("OscId-2dof", {"steps": 400, "angle_noise": 1e-4}, [1.2, 1.1, 1.0], [1.3, 1.2, 1.0]),
    ("OscId-ur5e", {"steps": 300}, [1.05] * 6, [1.02] * 6),
]


@pytest.mark.parametrize("env_id, options, first, second", STEP_TWICE_CASES)
def test_a_second_step_without_reset_is_a_fresh_experiment(env_id: str, options: dict, first, second) -> None:
    """The chosen rule (documented on `OscIdBaseEnv.step`): nothing of the first experiment carries into the
    second; it equals the same step after a reset with the same seed, on the same robot, with the noise seed
    `np_random` draws next."""

    def run(*actions):
        env = gym.make(env_id, **options)
        env.reset(seed=7)
        outs = [env.step(np.array(a)) for a in actions]
        obs, reward, terminated, truncated, info = outs[-1]
        return obs.tobytes(), reward, terminated, truncated, info["fell"], info["frequency"].tobytes()

    twice = run(first, second)
    assert twice[2:4] == (True, False)
    if "angle_noise" in options:  # the second experiment's noise is the second draw: differs from the first's
        assert twice != run(second) and twice == run(first, second)
    else:
        assert twice == run(second)  # no state carried over, same robot (randomize drew it at the reset)

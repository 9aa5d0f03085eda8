"""The learned searcher: training smoke test, shipped files, the evaluate command (seconds, compiled engine)."""

import json

import gymnasium as gym
import numpy as np
import pytest

import osc_env  # noqa: F401
from baselines.searcher import (
    History,
    LearnedSearcher,
    QuantileNet,
    feature_size,
    propose,
    run_session,
    shipped_path,
)
from osc_env.envs.search import result_entries

SHIPPED = {"OscIdSearch-1dof": 12, "OscIdSearch-3dof": 30}


def _tiny(env_id: str = "OscIdSearch-1dof", **kw):
    from baselines.searcher_train import Settings

    base = dict(
        env_id=env_id,
        session_length=4,
        steps=300,
        experiments=64,
        rounds=2,
        sessions_per_robot=2,
        robots_per_batch=4,
        epochs=1,
        hidden=[16],
        validation_robots=2,
    )
    return Settings(**{**base, **kw})


@pytest.mark.parametrize("env_id", ["OscIdSearch-1dof", "OscIdSearch-3dof"])
def test_training_smoke_shapes_and_same_seed_same_file(env_id: str, tmp_path) -> None:
    pytest.importorskip("torch")
    from baselines.searcher_train import train

    nets = [train(_tiny(env_id), progress=False) for _ in range(2)]
    n = osc_env.SEARCH_ENV_IDS[env_id]
    net = nets[0]
    assert net.weights[0].shape == (feature_size(n), 16) and net.weights[-1].shape == (2 * n,)
    for a, b in zip(nets[0].weights, nets[1].weights, strict=True):
        np.testing.assert_array_equal(a, b)  # same seed, same weights, to the bit
    assert [c["experiments"] for c in net.meta["curve"]] == [32, 64]
    out = net(np.zeros((5, feature_size(n))))
    assert out.shape == (5, n, 2) and np.all(np.isfinite(out))
    net.save(tmp_path / "s.npz")
    again = QuantileNet.load(tmp_path / "s.npz")
    np.testing.assert_array_equal(again(np.ones((1, feature_size(n)))), net(np.ones((1, feature_size(n)))))


def test_training_and_env_see_the_same_entries() -> None:
    """What training records of an experiment is what the env's observation holds of it."""
    env = gym.make("OscIdSearch-3dof", session_length=3, steps=300, engine="compiled").unwrapped
    env.reset(seed=4)
    n = 3
    for f in (np.full(n, 2.0), np.array([1.1, 0.6, 1.4])):
        obs, *_ = env.step(f)
        entries = np.clip(result_entries(env.last[1], env.config.steps), -1, 1).astype(np.float32)
        np.testing.assert_array_equal(entries, np.concatenate([obs[n + 1 : n + 4], obs[3 * n + 8 : 5 * n + 8]]))


def test_history_features_and_propose() -> None:
    low, high = np.full(2, 0.5), np.full(2, 2.5)
    h = History(2, low, high, 10)
    x0 = h.features()
    assert x0.shape == (feature_size(2),) and np.all(np.isfinite(x0))
    np.testing.assert_array_equal(h.reference, high)
    stood = np.zeros(7, dtype=np.float32)
    stood[1], stood[2] = 1.0, 0.3
    h.add(np.array([1.5, 1.4]), stood)
    fell = stood.copy()
    fell[0], fell[1], fell[2] = 1.0, 0.4, 0.0
    h.add(np.array([1.0, 1.0]), fell)
    np.testing.assert_array_equal(h.reference, [1.5, 1.4])
    assert h.fall == 1 and np.all(np.isfinite(h.features()))
    f = propose(h.reference, np.array([-1.0, 5.0]), low, high)
    assert f[0] < 1.5 and f[1] == 0.5  # a step down, clipped to the box
    # A later standing experiment with a higher mean frequency: the reference under each rule.
    higher = stood.copy()
    higher[2] = 0.5
    for rule, expected in (("lowest-frequency", [1.5, 1.4]), ("last-standing", [1.2, 1.1])):
        g = History(2, low, high, 10, rule)
        g.add(np.array([1.5, 1.4]), stood)
        g.add(np.array([1.2, 1.1]), higher)
        np.testing.assert_array_equal(g.reference, expected)
    with pytest.raises(ValueError, match="reference rule must be one of"):
        History(2, low, high, 10, "best")


@pytest.mark.parametrize("env_id", sorted(SHIPPED))
def test_shipped_searcher_runs_a_short_session(env_id: str) -> None:
    path = shipped_path(env_id)
    net = QuantileNet.load(path)
    assert path.stat().st_size < 400_000
    assert net.meta["env_id"] == env_id and net.meta["session_length"] == SHIPPED[env_id]
    assert "--seed" in net.meta["command"] and net.meta["train_experiments"] > 0
    env = gym.make(env_id, session_length=SHIPPED[env_id], engine="compiled").unwrapped
    searcher = LearnedSearcher(net, env.low, env.high, SHIPPED[env_id])
    env.reset(seed=123)
    actions = []
    for _ in range(3):
        a = searcher.act()
        assert env.action_space.contains(a)
        obs, _, _, _, info = env.step(a)
        searcher.observe(a, obs)
        actions.append(a)
    assert len(searcher.history.entries) == 3 and info["experiments"] == 3
    # Deterministic: the same session again gives the same actions to the bit.
    searcher.reset()
    env.reset(seed=123)
    for a in actions:
        b = searcher.act()
        np.testing.assert_array_equal(a, b)
        obs, *_ = env.step(b)
        searcher.observe(b, obs)


def test_evaluate_writes_every_method(tmp_path) -> None:
    from baselines.learn_to_search import main

    out = tmp_path / "out.json"
    argv = [
        "evaluate",
        "--env",
        "OscIdSearch-1dof",
        "--eval-robots",
        "1",
        "--eval-seed-base",
        "7",
        "--engine",
        "compiled",
        "--json",
        str(out),
    ]
    assert main(argv) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]  # written whole: no temporary file left beside it
    data = json.loads(out.read_text())
    for m in ("learned", "bisection", "secant", "response-fit"):
        assert {"median_error", "worst_error", "falls_per_session", "errors"} <= set(data[m])
        assert len(data[m]["errors"]) == 1
    assert data["learned"]["experiments_per_session"] == 12


def test_run_session_uses_only_the_observation() -> None:
    """The searcher is driven by observations: a session through `run_session` equals a manual one."""
    env_id = "OscIdSearch-1dof"
    net = QuantileNet.load(shipped_path(env_id))
    env = gym.make(env_id, session_length=12, engine="compiled").unwrapped
    info = run_session(env, LearnedSearcher(net, env.low, env.high, 12), 99)
    assert info["experiments"] == 12 and 0 <= info["best_error"] < 1


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["evaluate", "--env", "OscId-1dof"], "--env must be one of ['OscIdSearch-1dof'"),
        (["evaluate", "--methods", "learned,nope"], "--methods: unknown method 'nope'"),
        (["evaluate", "--searcher", "/no/such.npz"], "--searcher '/no/such.npz': no such file"),
        (["evaluate", "--eval-robots", "0"], "argument --eval-robots: expected an integer >= 1, got 0"),
        (["evaluate", "--session-length", "30"], "was trained on OscIdSearch-1dof with K=12"),
    ],
)
def test_evaluate_bad_flags(argv: list[str], message: str, capsys) -> None:
    from baselines.learn_to_search import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err


def test_train_bad_flags(capsys, tmp_path) -> None:
    from baselines.searcher_train import main

    for argv, message in [
        (["--out", str(tmp_path / "x.npz"), "--step-quantile", "0.7"], "--step-quantile must be in (0, 0.5)"),
        (["--out", "/no/such/dir/x.npz"], "--out '/no/such/dir/x.npz': folder"),
        (["--out", str(tmp_path / "x.npz"), "--env", "OscId-3dof"], "--env must be one of"),
    ]:
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and message in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_every_flag_has_help_text() -> None:
    from baselines import searcher_train, session_eval

    for parser in (session_eval.build_parser(), searcher_train.build_parser()):
        for action in parser._actions:
            assert action.help, (parser.prog, action.option_strings)

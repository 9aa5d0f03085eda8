"""One experiment interface: the chain and the arms are two plants of one protocol behind one base env.

Every OscId id with one experiment per episode is taken from Gymnasium's
registry (not from a hand-written list), and the arm's realism options are
checked against an independent loop over MuJoCo's own inverse dynamics.
"""

from __future__ import annotations

import inspect
import tracemalloc
from collections import deque

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import oscid_ids, scaled_model

from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.experiment import ArmExperiment
from osc_env.chain.experiment import Experiment
from osc_env.chain.robot import ChainParams
from osc_env.envs.arm import OscIdArmEnv
from osc_env.envs.base import EnvOptions, OscIdBaseEnv
from osc_env.envs.chain import OscIdEnv
from osc_env.plant.config import ExperimentConfig
from osc_env.plant.protocol import PlantExperiment, record_peak_bytes

#: The ids with one experiment per episode that build without arguments (OscId-arm needs a model), as registered.
ONE_EXPERIMENT_IDS = [i for i in oscid_ids("osc_env.envs.chain", "osc_env.envs.arm") if i != "OscId-arm"]
ALL_OSCID_IDS = oscid_ids("osc_env.envs.chain", "osc_env.envs.arm", "osc_env.envs.search", "osc_env.envs.wrappers")


def test_the_registry_holds_chains_and_arms() -> None:
    assert {"OscId-1dof", "OscId-3dof", "OscId-ur5e", "OscId-iiwa14"} <= set(ONE_EXPERIMENT_IDS)
    assert ALL_OSCID_IDS == sorted(i for i in gym.registry if i.startswith("OscId"))  # no id left out


def test_both_envs_share_one_base_and_both_plants_one_protocol() -> None:
    assert issubclass(OscIdEnv, OscIdBaseEnv) and issubclass(OscIdArmEnv, OscIdBaseEnv)
    assert issubclass(Experiment, PlantExperiment) and issubclass(ArmExperiment, PlantExperiment)


@pytest.mark.parametrize("cls", [OscIdEnv, OscIdArmEnv])
def test_explicit_signatures_without_kwargs(cls: type) -> None:
    kinds = {p.kind for p in inspect.signature(cls).parameters.values()}
    assert inspect.Parameter.VAR_KEYWORD not in kinds and inspect.Parameter.VAR_POSITIONAL not in kinds


@pytest.mark.parametrize("cls", [OscIdEnv, OscIdArmEnv])
def test_every_shared_option_is_in_the_signature_with_its_one_default(cls: type) -> None:
    params = inspect.signature(cls).parameters
    for holder in (ExperimentConfig(), EnvOptions()):
        for name, default in vars(holder).items():
            assert params[name].kind is inspect.Parameter.KEYWORD_ONLY and params[name].default == default, name
    first = next(iter(params))  # n_links, model: bound as Python binds a call, before any plant is built
    with pytest.raises(TypeError, match=rf"^{cls.__name__}.__init__\(\) multiple values for argument '{first}'$"):
        cls(None, **{first: None})


@pytest.mark.parametrize("env_id", ONE_EXPERIMENT_IDS)
def test_unknown_option_is_a_type_error(env_id: str) -> None:
    with pytest.raises(TypeError, match="no_such_option"):
        gym.make(env_id, no_such_option=1)


@pytest.mark.parametrize("env_id", ALL_OSCID_IDS)
def test_human_render_mode_is_refused_in_one_line_on_every_id(env_id: str) -> None:
    kwargs = {"model": make_arm_model(load_arm_params("ur5e"))} if env_id == "OscId-arm" else {}
    with pytest.raises(ValueError, match="unknown render_mode 'human'[:;] ") as caught:
        gym.make(env_id, render_mode="human", **kwargs)
    assert "\n" not in str(caught.value)


@pytest.fixture(scope="module")
def small_envs() -> dict[str, OscIdBaseEnv]:
    return {env_id: gym.make(env_id, steps=60).unwrapped for env_id in ONE_EXPERIMENT_IDS}


BAD_ACTIONS = {
    "bools": lambda d: [True] * d,
    "strings": lambda d: ["1.0"] * d,
    "int too large for a float": lambda d: [10**400] + [1.0] * (d - 1),
    "ragged": lambda d: [[1.0]] + [1.0] * (d - 1),
    "None": lambda d: None,
}


@pytest.mark.parametrize("env_id", ONE_EXPERIMENT_IDS)
@pytest.mark.parametrize("bad", sorted(BAD_ACTIONS))
def test_bad_actions_are_refused_alike(env_id: str, bad: str, small_envs: dict) -> None:
    env = small_envs[env_id]
    env.reset(seed=0)
    action = BAD_ACTIONS[bad](env.action_space.shape[0])
    with pytest.raises(ValueError, match="action must"):
        env.step(action)


ARM_BAD_OPTIONS = [
    ({"pose": ["0"] * 6}, "pose must be numbers, one per joint, got"),
    ({"push": [True] * 6}, "push must be numbers, one per joint, got"),
    ({"start": [1.0, None, 0, 0, 0, 0]}, "start must be numbers"),
    ({"width": "480"}, "width must be an integer in"),
    ({"width": 480.7}, "width must be an integer in"),
    ({"width": None}, "width must be an integer in"),
    ({"armature": "x"}, "armature must be a finite number >= 0"),
    ({"record": 1}, "record must be True or False"),
    ({"joint_limits": "ignore"}, "joint_limits must be one of"),
    ({"engine": "compiled", "integrator": "rk4"}, r"compiled engine reproduces integrators \[.euler"),
    ({"randomize": 0.5}, r"randomize must be a relative spread in \[0, 0.5\)"),
    ({"delay": 5000}, r"delay must be an integer in \[0, 999\]"),
    ({"push": [0.01] * 5}, r"push must have shape \(6,\)"),
]


@pytest.mark.parametrize("kwargs, match", ARM_BAD_OPTIONS)
def test_arm_options_are_checked_like_the_chains(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        gym.make("OscId-ur5e", steps=1000, **kwargs)


def test_arm_record_puts_the_readings_in_info_and_last_result() -> None:
    env = gym.make("OscId-ur5e", steps=120, record=True)
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.full(6, 1.05))
    assert not info["fell"] and info["fall_step"] == 0 and isinstance(info["fall_step"], int)
    assert info["qpos"].shape == (121, 6) and info["qvel"].shape == (121, 6)
    last = env.unwrapped.last_result
    assert last is not None and np.array_equal(last.qpos, info["qpos"])
    np.testing.assert_array_equal(info["qvel"][0], env.unwrapped.experiment.push)
    plain = gym.make("OscId-ur5e", steps=120)
    plain.reset(seed=0)
    _, reward_plain, _, _, info_plain = plain.step(np.full(6, 1.05))
    assert reward_plain == reward and "qpos" not in info_plain


def test_seeded_noise_and_randomised_arm_reward() -> None:
    """The same seed gives the same reward (to the bit), another seed another one."""
    options = {"rate_noise": 1e-3, "angle_noise": 1e-4, "torque_noise": 1e-2, "randomize": 0.05, "steps": 300}
    rewards = []
    truths = []
    for seed in (3, 3, 4):
        env = gym.make("OscId-iiwa14", **options)
        _, info = env.reset(seed=seed)
        truths.append(info["true_params"]["masses"])
        rewards.append(env.step(np.full(7, 1.1))[1])
    assert rewards[0] == rewards[1] and rewards[2] != rewards[0]
    assert truths[0] == truths[1] and truths[2] != truths[0]


def test_randomised_arm_keeps_the_optimum_at_one() -> None:
    """At f = 1 the compensation is the drawn arm's own bias: it only drifts, the reward is the best, 0."""
    env = gym.make("OscId-ur5e", randomize=0.1, steps=400)
    nominal = env.unwrapped.experiment.true_params()
    for seed in range(3):
        env.reset(seed=seed)
        truth = env.unwrapped.experiment.true_params()
        ratio = np.array(truth["masses"]) / np.array(nominal["masses"])
        assert np.all(np.abs(ratio - 1) <= 0.1) and not np.allclose(ratio, 1.0)
        _, reward, _, _, info = env.step(np.ones(6))
        assert reward == 0.0 and not info["fell"]
        np.testing.assert_allclose(info["linear_frequency"], 0.0, atol=1e-9)


def _reference_run(exp: ArmExperiment, f: np.ndarray, seed: int, steps_run: int) -> np.ndarray:
    """q - q* readings of one experiment from MuJoCo's inverse dynamics of the scaled model, at the readings."""
    cfg, m, ids, n = exp.config, exp.model, exp.arm.body_ids, exp.n
    q_star = exp.arm.pose.qpos
    est = scaled_model(m, ids, f)
    d, de = mujoco.MjData(m), mujoco.MjData(est)
    z = np.random.default_rng(seed).standard_normal((cfg.steps + 1, 2, n))
    zt = cfg.torque_noise * np.random.default_rng([seed, 1]).standard_normal((cfg.steps, n))

    def bias(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        de.qpos[:], de.qvel[:] = q, v
        mujoco.mj_forward(est, de)
        return np.array(de.qfrc_bias)

    pending = deque([bias(q_star, np.zeros(n))] * cfg.delay)
    d.qpos[:], d.qvel[:] = q_star, exp.push
    rq, rv = q_star + cfg.angle_noise * z[0, 0], exp.push + cfg.rate_noise * z[0, 1]
    qs = [rq - q_star]
    for k in range(1, steps_run + 1):
        tau = bias(rq, rv)
        if cfg.delay:
            pending.append(tau)
            tau = pending.popleft()
        tau = tau + zt[k - 1]
        if cfg.torque_limit is not None:
            tau = np.clip(tau, -cfg.torque_limit, cfg.torque_limit)
        d.qfrc_applied[:] = tau
        mujoco.mj_step(m, d)
        rq, rv = d.qpos + cfg.angle_noise * z[k, 0], d.qvel + cfg.rate_noise * z[k, 1]
        qs.append(rq - q_star)
    return np.array(qs)


@pytest.fixture(scope="module")
def realistic_ur5e() -> ArmExperiment:
    p = load_arm_params("ur5e")
    config = ExperimentConfig(
        steps=300, angle_noise=1e-4, rate_noise=1e-3, torque_noise=0.05, delay=3, torque_limit=30.0
    )
    return ArmExperiment(make_arm_model(p), config, pose=p["upright_pose"])


def test_arm_realism_equals_a_loop_over_mujocos_inverse_dynamics(realistic_ur5e: ArmExperiment) -> None:
    """Noise on the readings the controller sees, delay, actuator noise and the torque limit, all at once."""
    exp = realistic_ur5e
    factors = np.array([[1.0] * 6, [1.1, 1.2, 1.05, 0.95, 1.3, 1.0], [0.9] * 6])
    seeds = [7, 8, 9]
    for f, s, r in zip(factors, seeds, exp.run_batch(factors, seeds=seeds, record=True), strict=True):
        last = r.steps_run - (1 if r.fell else 0)
        np.testing.assert_allclose(r.qpos, _reference_run(exp, f, s, last), rtol=0, atol=1e-10)


def test_arm_batch_equals_single_runs_with_noise_across_chunks() -> None:
    """Noise drawn chunk by chunk in a batch of N equals the one-experiment runs (steps > one chunk)."""
    p = load_arm_params("iiwa14")
    config = ExperimentConfig(steps=600, angle_noise=1e-4, rate_noise=1e-3, torque_noise=1e-2, torque_limit=50.0)
    exp = ArmExperiment(make_arm_model(p), config, pose=p.get("upright_pose"), start=p.get("upright_start"))
    factors = np.vstack([np.full(7, 1.05), np.full(7, 1.2), np.full(7, 0.7), np.full(7, 1.4), np.ones(7)])
    seeds = [1, 2, 3, 4, 5]
    batch = exp.run_batch(factors, seeds=seeds, record=True, nthread=1)
    assert any(r.fell for r in batch) and not all(r.fell for r in batch)
    for f, s, r in zip(factors, seeds, batch, strict=True):
        one = exp.run(f, seed=s, record=True)
        assert one.same_measurement(r) and np.array_equal(one.qpos, r.qpos) and np.array_equal(one.qvel, r.qvel)
    with pytest.raises(ValueError, match="give a seed for the noise"):
        exp.run(np.ones(7))


@pytest.mark.parametrize("plant", ["chain", "arm"])
def test_record_bound_counts_the_peak(plant: str) -> None:
    """tracemalloc's peak of a recorded batch is within the bound `record_peak_bytes` gives (and near it)."""
    if plant == "chain":
        exp: PlantExperiment = Experiment(ChainParams.make(3), ExperimentConfig(steps=6000))
        factors = np.full((8, 5), 1.1)
    else:
        p = load_arm_params("ur5e")
        exp = ArmExperiment(make_arm_model(p), ExperimentConfig(steps=3000), pose=p["upright_pose"])
        factors = np.full((8, 6), 1.05)
    exp.run_batch(factors[:5], record=True)  # compile and warm every cache first
    tracemalloc.start()
    try:
        results = exp.run_batch(factors, record=True)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    bound = record_peak_bytes(len(factors), exp.config.steps, exp.n)
    readings = sum(r.qpos.nbytes + r.qvel.nbytes for r in results)
    assert readings <= bound / 2 + 1 and 0.9 * bound <= peak <= 1.15 * bound, (readings, peak, bound)


def test_vector_env_with_record_refused_at_make_time() -> None:
    with pytest.raises(ValueError, match=r"record=True for 64 experiments of 1000000 steps would peak at"):
        gym.make_vec("OscId-ur5e", num_envs=64, steps=10**6, record=True)


def test_arm_vector_env_equals_single_envs_with_per_env_seeds() -> None:
    options = {"steps": 200, "rate_noise": 1e-3, "angle_noise": 1e-4, "torque_noise": 1e-2}
    vec = gym.make_vec("OscId-ur5e", num_envs=3, **options)
    vec.reset(seed=[5, 6, 7])
    actions = np.array([np.full(6, 1.05), np.full(6, 1.2), np.full(6, 0.8)])
    _, rewards, terminated, _, infos = vec.step(actions)
    assert terminated.all()
    for i, seed in enumerate([5, 6, 7]):
        env = gym.make("OscId-ur5e", **options)
        env.reset(seed=seed)
        _, reward, _, _, info = env.step(actions[i])
        assert reward == rewards[i]
        np.testing.assert_array_equal(info["frequency"], infos["final_info"]["frequency"][i])


def test_sweep_runs_on_an_arm(capsys) -> None:
    from oscid.cli import main as oscid

    assert oscid(["sweep", "--env", "OscId-ur5e", "--env-option", "steps=120", "1.05", "1.0"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split()[:2] == ["shoulder_link", "upper_arm_link"] and len(lines) >= 3
    assert lines[1].split()[-1] == "no" and float(lines[1].split()[0]) == 1.05
    assert oscid(["sweep", "--env", "OscIdSearch-1dof", "1.0"]) == 2
    assert "'OscId-iiwa14'" in capsys.readouterr().err


def test_bench_noise_reaches_the_arm(tmp_path) -> None:
    """`--noise` applies to the arm ids as to the chains (the arm used to refuse noise)."""
    import csv
    import json

    from search.bench.cli import main as bench

    out = tmp_path / "b.csv"
    argv = ["--envs", "OscId-ur5e", "--noise", "1e-4", "--strategies", "grid", "--seeds", "1", "--budget", "2"]
    assert bench([*argv, "--env-option", "steps=200", "--out", str(out), "--quiet"]) == 0
    (row,) = list(csv.DictReader(out.open()))
    assert row["env"] == "OscId-ur5e" and row["error"] == "" and int(row["experiments"]) == 2
    assert json.loads(row["env_options"]) == {
        "angle_noise": 1e-4,
        "rate_noise": 1e-3,
        "torque_noise": 1e-2,
        "steps": 200,
    }

"""The compiled engine against the MuJoCo engine (the reference): same periods, same falls, same frequencies.

The compiled engine integrates the closed-form chain, so it differs from
MuJoCo by round-off only. Agreement means: periods and below-one-period flags
equal, fall steps equal, frequencies within 1e-9 relative, amplitudes within
1e-9. A disagreement is allowed only where it is shown to be a knife edge: the
MuJoCo engine itself changes its outcome when the factors move by 1e-9
relative. Knife edges are counted and printed, never hidden; the default
cases have none.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from osc_env.chain import kernel
from osc_env.chain.batch import MIN_BATCH
from osc_env.chain.experiment import Experiment, ExperimentConfig, ExperimentResult
from osc_env.chain.robot import ChainParams

REL_FREQ = 1e-9
ABS_AMP = 1e-9
KNIFE = 1e-9  # relative factor change that decides a knife edge


def random_robot(rng: np.random.Generator, n: int) -> ChainParams:
    return ChainParams.make(
        n,
        lengths=rng.uniform(0.4, 1.6, n),
        masses=rng.uniform(0.3, 3.0, n),
        coms=rng.uniform(0.05, 1.0, n) * rng.uniform(0.4, 1.6, n),
        inertias=rng.uniform(0.005, 0.5, n),
    )


def random_factors(rng: np.random.Generator, n: int, count: int) -> np.ndarray:
    """Standing and falling mixes: gravity factors around the cliff at 1, Coriolis factors anywhere."""
    return np.hstack([rng.uniform(0.9, 1.6, (count, n)), rng.uniform(0.3, 1.7, (count, n - 1))])


ROUNDOFF_AMP = 1e-12  # a joint that never moves past this is measuring round-off (e.g. joint 2 at f = 1)


def agree(a: ExperimentResult, b: ExperimentResult) -> str:
    """'ok' for the agreement the issue asks for (a: compiled, b: MuJoCo), 'roundoff' when it holds except
    on joints whose amplitude stays below ROUNDOFF_AMP in both engines (their crossings are round-off), else 'no'."""
    if (a.fell, a.fall_step, a.steps_run, a.fall_reason) != (b.fell, b.fall_step, b.steps_run, b.fall_reason):
        return "no"
    if not np.all(np.abs(a.amplitude - b.amplitude) <= ABS_AMP):
        return "no"
    scale = np.maximum(np.abs(b.frequency), 1e-300)
    same = (a.periods == b.periods) & (a.below_one_period == b.below_one_period)
    same &= np.abs(a.frequency - b.frequency) <= REL_FREQ * scale
    if same.all():
        return "ok"
    still = (a.amplitude < ROUNDOFF_AMP) & (b.amplitude < ROUNDOFF_AMP)
    return "roundoff" if np.all(same | still) else "no"


def knife_edge(exp: Experiment, f: np.ndarray, a: ExperimentResult, push: np.ndarray, seed: int | None) -> bool:
    """Whether the MuJoCo engine's own fall outcome moves when the factors move by KNIFE relative."""
    base = exp.run(f, push=push, seed=seed).fall_step
    for scale in (1 - KNIFE, 1 + KNIFE):
        if exp.run(f * scale, push=push, seed=seed).fall_step != base:
            return True
    return False


def compare(exp: Experiment, f: np.ndarray, *, pushes=None, seeds=None) -> tuple[int, int, int]:
    """Run both engines; returns (cases, knife edges, cases with a round-off-only joint).

    Fails on any disagreement that is neither a knife edge nor confined to joints that never moved.
    """
    got = exp.with_engine("compiled").run_batch(f, pushes=pushes, seeds=seeds)
    ref = exp.run_batch(f, pushes=pushes, seeds=seeds)
    knives = still = 0
    for i, (a, b) in enumerate(zip(got, ref, strict=True)):
        verdict = agree(a, b)
        if verdict == "ok":
            continue
        if verdict == "roundoff":
            still += 1
            continue
        seed = None if seeds is None else int(seeds[i])
        assert knife_edge(exp, f[i], a, b.push, seed), (
            f"case {i}: compiled {a.fall_step, a.periods, a.frequency} vs mujoco {b.fall_step, b.periods, b.frequency}"
        )
        knives += 1
    return len(got), knives, still


# 1 .. 6: the generated kernels; 7: the generic one. n = 4 .. 7 compile a kernel each (8-12 s on an empty numba
# cache), so they run under -m slow, keeping the default suite under 3 minutes on a fresh 2-core machine; the
# generic kernel is also checked to the bit against the generated ones below, by default.
@pytest.mark.parametrize("n", [1, 2, 3, *(pytest.param(n, marks=pytest.mark.slow) for n in (4, 5, 6, 7))])
def test_agrees_on_random_robots_and_factors(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    exp = Experiment(random_robot(rng, n), ExperimentConfig(steps=700))
    f = random_factors(rng, n, 12)
    f[0] = 1.0  # the optimum itself (the arm drifts; joints 2.. measure round-off), and one falling case
    f[1, 0] = 0.95
    cases, knives, still = compare(exp, f)
    falls = sum(r.fell for r in exp.run_batch(f))
    assert 0 < falls < cases  # both outcomes are exercised
    assert knives == 0
    assert still == 0  # the motion floor: the optimum's round-off joints measure nothing in either engine


OPTIONS = {
    "damping": dict(damping=0.05),
    "torque_limit": dict(torque_limit=4.0),
    "delay": dict(delay=3),
    "window": dict(fall_window=0.3),
    "implicitfast_damping": dict(integrator="implicitfast", damping=0.05),
    "angle_noise": dict(angle_noise=1e-4),
    "rate_noise": dict(rate_noise=1e-4),
    "torque_noise": dict(torque_noise=1e-3),
    "all_noise_no_band": dict(angle_noise=1e-4, rate_noise=1e-4, torque_noise=1e-3, hysteresis=0.0),
    "everything": dict(damping=0.02, torque_limit=6.0, delay=2, angle_noise=5e-5, rate_noise=5e-5, torque_noise=1e-3),
}


@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_agrees_with_every_option(name: str) -> None:
    rng = np.random.default_rng(7)
    n = 3
    cfg = ExperimentConfig(steps=600, **OPTIONS[name])
    exp = Experiment(random_robot(rng, n), cfg)
    f = random_factors(rng, n, 8)
    seeds = np.arange(8) + 11 if cfg.noisy else None
    pushes = rng.uniform(-0.05, 0.05, (8, n))
    cases, knives, still = compare(exp, f, pushes=pushes, seeds=seeds)
    assert (knives, still) == (0, 0)


@pytest.mark.parametrize("count", [3, 8])  # below and above `batch.MIN_BATCH`: experiment by experiment, one Meter
@pytest.mark.parametrize("noise", [0.0, 1e-4])
def test_agrees_with_per_experiment_bands(count: int, noise: float) -> None:
    """The crossing bands differ per experiment (`ExperimentConfig.bands`: the motion floor scales with each push;
    zero pushes and hysteresis 0 give zero bands, strict counting where the whole Meter has none)."""
    rng = np.random.default_rng(23)
    n = 3
    cfg = ExperimentConfig(steps=600, angle_noise=noise, rate_noise=noise, hysteresis=0.0 if noise else 3.0)
    exp = Experiment(random_robot(rng, n), cfg)
    f = random_factors(rng, n, count)
    f[0] = 1.0  # the optimum: the outer joints' round-off stays inside the floor in both engines
    pushes = rng.uniform(-1, 1, (count, n)) * 10.0 ** rng.uniform(-6, -1, (count, 1))
    pushes[1] = 0.0  # no push: a zero band (the arm rests, or only noise moves the readings)
    seeds = np.arange(count) + 5 if cfg.noisy else None
    band_q, band_v = cfg.bands(pushes.T)
    assert band_q[0, 1] == band_v[0, 1] == 0.0 and np.all(band_q[0, 2:] > 0) and np.all(band_v[0, 2:] > 0)
    assert len(np.unique(band_q)) >= count - 1  # the floor differs per experiment
    cases, knives, still = compare(exp, f, pushes=pushes, seeds=seeds)
    assert (cases, knives, still) == (count, 0, 0)


def test_trajectories_follow_mujoco() -> None:
    """The recorded readings stay within round-off of the MuJoCo engine's over the whole horizon."""
    exp = Experiment(ChainParams.make(3), ExperimentConfig(steps=400, damping=0.01, torque_limit=8.0))
    f = np.array([[1.2, 1.1, 1.3, 0.7, 1.4], [1.05, 1.5, 1.2, 1.3, 0.6]])
    pushes = np.array([[0.02, -0.01, 0.01], [0.01, 0.0, 0.0]])
    for a, b in zip(
        exp.with_engine("compiled").run_batch(f, pushes=pushes, record=True),
        exp.run_batch(f, pushes=pushes, record=True),
        strict=True,
    ):
        assert a.qpos is not None and b.qpos is not None and a.qvel is not None and b.qvel is not None
        assert a.qpos.shape == b.qpos.shape == (401, 3)
        np.testing.assert_allclose(a.qpos, b.qpos, rtol=0, atol=1e-12)
        np.testing.assert_allclose(a.qvel, b.qvel, rtol=0, atol=1e-12)


def test_single_equals_batch_row_to_the_bit() -> None:
    """`run` (one thread) and a parallel batch compute every simulation the same way."""
    rng = np.random.default_rng(3)
    exp = Experiment(random_robot(rng, 3), ExperimentConfig(steps=500, angle_noise=1e-4, delay=1))
    f = random_factors(rng, 3, 16)
    seeds = np.arange(16)
    batch = exp.with_engine("compiled").run_batch(f, seeds=seeds, nthread=0)
    for i in (0, 5, 15):
        assert exp.with_engine("compiled").run(f[i], seed=int(seeds[i])).same_measurement(batch[i])


@pytest.mark.parametrize("name", ["none", "damping", "delay", "everything"])
def test_generated_kernel_equals_generic_kernel_to_the_bit(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The kernel generated for n (scalar locals, shared trig) performs the generic kernel's operations exactly."""
    opts = {"none": {}, "damping": dict(damping=0.05), "delay": dict(delay=1, torque_limit=8.0)}
    opts["everything"] = dict(damping=0.02, delay=1, torque_limit=8.0, angle_noise=5e-5, rate_noise=5e-5)
    opts["everything"]["torque_noise"] = 1e-3
    rng = np.random.default_rng(31)
    exp = Experiment(random_robot(rng, 3), ExperimentConfig(steps=400, **opts[name]))
    f = random_factors(rng, 3, 10)
    seeds = np.arange(10) if exp.config.noisy else None
    pushes = rng.uniform(-0.05, 0.05, (10, 3))
    fast = exp.with_engine("compiled").run_batch(f, pushes=pushes, seeds=seeds, record=True)
    monkeypatch.setattr(kernel, "block_kernel", lambda n: kernel._generic_block)
    slow = exp.with_engine("compiled").run_batch(f, pushes=pushes, seeds=seeds, record=True)
    assert 0 < sum(r.fell for r in slow) < len(slow)
    for a, b in zip(fast, slow, strict=True):
        assert a.same_measurement(b) and np.array_equal(a.qpos, b.qpos) and np.array_equal(a.qvel, b.qvel)


def test_fall_reasons_are_the_same_in_every_engine(monkeypatch: pytest.MonkeyPatch) -> None:
    """A window fall and two kinds of non-finite fall (a rate MuJoCo warns of at the first step; at a 1e-7 s
    clock, Coriolis accelerations beyond 1e10 from a fast outer joint, its angles still inside the window) say
    the same reason at the same step in the MuJoCo single and batch paths and in the compiled engine's
    generated and generic kernels; a standing one says None."""
    chain = ChainParams.make(3)
    cases = {  # (config, factors, push on joints 1 and 3): the fall reason wanted in every engine
        "stands": (ExperimentConfig(steps=400), 1.05, (0.01, 0.0), None),
        "window": (ExperimentConfig(steps=400), 0.95, (0.01, 0.0), "window"),
        "fast_rate": (ExperimentConfig(steps=400), 1.0, (1e11, 0.0), "nonfinite"),
        "fast_outer_joint": (ExperimentConfig(steps=50, timestep=1e-7), 1.0, (0.0, 3e5), "nonfinite"),
        # (at f = 1 that push's spin is the drift of a perfectly compensated chain, no fall: issue 28 item 7)
        "outer_joint_tips": (ExperimentConfig(steps=400), 0.95, (0.0, 1e3), "window"),
        "outer_joint_spins": (ExperimentConfig(steps=400), 1.0, (0.0, 1e3), None),
    }
    for name, (cfg, factor, (p1, p3), want) in cases.items():
        exp = Experiment(chain, cfg)
        # MIN_BATCH rows: the MuJoCo batch runs on `mujoco.batch.Batch`, not one by one
        f, push = np.full((MIN_BATCH, 5), factor), np.tile([p1, 0.0, p3], (MIN_BATCH, 1))
        engines = {
            "single": [exp.run(f[0], push=push[0])],
            "batch": exp.run_batch(f, pushes=push),
            "compiled": exp.with_engine("compiled").run_batch(f, pushes=push),
        }
        with monkeypatch.context() as m:
            m.setattr(kernel, "block_kernel", lambda n: kernel._generic_block)
            engines["generic"] = exp.with_engine("compiled").run_batch(f, pushes=push)
        steps = {r.fall_step for results in engines.values() for r in results}
        assert len(steps) == 1, (name, steps)
        for engine, results in engines.items():
            assert {r.fall_reason for r in results} == {want}, (name, engine)
    for engine in ("mujoco", "compiled"):  # and the env's info says it
        env = gym.make("OscId-3dof", steps=400, engine=engine)
        env.reset(seed=0)
        assert env.step(np.full(5, 0.95))[4]["fall_reason"] == "window"
        assert env.step(np.full(5, 1.05))[4]["fall_reason"] is None


def test_refuses_what_it_does_not_reproduce() -> None:
    with pytest.raises(ValueError, match="frictionloss"):
        Experiment(ChainParams.make(2), ExperimentConfig(frictionloss=0.01)).with_engine("compiled")
    for integrator in ("rk4", "implicit"):
        with pytest.raises(ValueError, match="integrators"):
            Experiment(ChainParams.make(2), ExperimentConfig(integrator=integrator)).with_engine("compiled")


def test_bad_inputs_are_one_line_errors() -> None:
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=50))
    with pytest.raises(ValueError, match="shape"):
        exp.with_engine("compiled").run_batch(np.ones((4, 2)))
    with pytest.raises(ValueError, match="finite"):
        exp.with_engine("compiled").run([1.0, np.nan, 1.0])
    with pytest.raises(ValueError, match="nthread"):
        exp.with_engine("compiled").run_batch(np.ones((2, 3)), nthread=-1)
    noisy = Experiment(ChainParams.make(2), ExperimentConfig(steps=50, angle_noise=1e-3))
    with pytest.raises(ValueError, match="seed"):
        noisy.with_engine("compiled").run([1.1, 1.1, 1.0])


@pytest.mark.slow
def test_large_sweep_knife_edges_counted() -> None:
    """Many random robots, factors and options at the full horizon; prints the knife-edge count."""
    rng = np.random.default_rng(2026)
    total = knives = still = 0
    configs = [{}, {"damping": 0.03}, {"torque_limit": 5.0, "delay": 1}, {"angle_noise": 1e-4, "torque_noise": 1e-3}]
    for n in range(1, 7):
        for opts in configs:
            cfg = ExperimentConfig(**opts)
            exp = Experiment(random_robot(rng, n), cfg)
            count = 24
            f = random_factors(rng, n, count)
            seeds = np.arange(count) if cfg.noisy else None
            c, k, s = compare(exp, f, seeds=seeds)
            total += c
            knives += k
            still += s
    print(f"compiled vs mujoco: {total} experiments, {knives} knife edges, {still} with round-off-only joints")
    assert total == 6 * len(configs) * 24


# -- the engine option, from the config up to the benchmark ---------------------------------------------------


def test_engine_option_reaches_experiment_env_vector_env_and_objective() -> None:
    import gymnasium as gym

    import osc_env
    from search.objective import Objective

    osc_env.register_envs()
    cfg = ExperimentConfig(steps=600, engine="compiled")
    exp = Experiment(ChainParams.make(2), cfg)
    ref = Experiment(ChainParams.make(2), ExperimentConfig(steps=600))
    f = np.array([[1.2, 1.1, 0.8], [0.96, 1.3, 1.0], [1.4, 1.05, 1.2]])
    assert exp.run(f[0]).same_measurement(ref.with_engine("compiled").run(f[0]))
    for a, b in zip(exp.run_batch(f), ref.with_engine("compiled").run_batch(f), strict=True):
        assert a.same_measurement(b)
    env = gym.make("OscId-2dof", steps=600, engine="compiled")
    env.reset(seed=0)
    _, reward, *_, info = env.step(f[0])
    env_ref = gym.make("OscId-2dof", steps=600)
    env_ref.reset(seed=0)
    _, reward_ref, *_, info_ref = env_ref.step(f[0])
    assert np.array_equal(info["periods"], info_ref["periods"]) and info["fall_step"] == info_ref["fall_step"]
    assert abs(reward - reward_ref) <= 1e-9 * abs(reward_ref)
    envs = gym.make_vec("OscId-2dof", num_envs=3, steps=600, engine="compiled")
    envs.reset(seed=0)
    _, rewards, *_, infos = envs.step(f)
    assert [bool(x) for x in infos["final_info"]["fell"]] == [r.fell for r in ref.run_batch(f)]  # one step ends each
    obj = Objective("OscId-2dof", env_kwargs={"steps": 600, "engine": "compiled"})
    assert obj.experiment.config.engine == "compiled"
    out = obj.evaluate_batch(f)
    assert np.array_equal(out.fell, [r.fell for r in ref.run_batch(f)])
    assert obj.experiments == 3


def test_engine_option_refuses_what_compiled_does_not_cover() -> None:
    import gymnasium as gym

    import osc_env

    osc_env.register_envs()
    with pytest.raises(ValueError, match="unknown engine"):
        ExperimentConfig(engine="jax")
    with pytest.raises(ValueError, match="frictionloss"):
        gym.make("OscId-1dof", engine="compiled", frictionloss=0.01)
    with pytest.raises(ValueError, match="integrators"):
        ExperimentConfig(engine="compiled", integrator="rk4")


def test_bench_engine_is_recorded_in_env_options(tmp_path) -> None:
    import csv
    import json

    from search.bench import main as bench

    out = tmp_path / "compiled.csv"
    args = ["--envs", "OscId-1dof", "--strategies", "random", "--seeds", "1", "--budget", "3", "--quiet", "--no-plots"]
    assert bench([*args, "--engine", "compiled", "--out", str(out), "--env-option", "steps=300"]) == 0
    (row,) = list(csv.DictReader(out.open()))
    assert json.loads(row["env_options"]) == {"engine": "compiled", "steps": 300}
    assert bench([*args, "--engine", "compiled", "--env-option", "engine=mujoco", "--out", str(out)]) == 2


def test_extreme_link_lengths_are_refused_where_mujoco_loses_the_short_links_inertia() -> None:
    """At lengths [1e3, 1e-3] MuJoCo's own mass matrix is off, not the closed form; the compiled engine refuses it.

    M_22 upright is the last rod's inertia about its joint, I + m c^2, whatever the other link: computed exactly in
    rationals from the model's numbers, MuJoCo's value is 6e-6 off and the closed form's is exact to round-off.
    """
    from fractions import Fraction

    import gymnasium as gym
    import mujoco

    import osc_env

    osc_env.register_envs()
    params = ChainParams.make(2, lengths=[1e3, 1e-3])
    clock = 1 / 240  # the short link's fast mode needs it (1/60 s is refused as past the Euler limit, issue 28 item 5)
    exp = Experiment(params, ExperimentConfig(steps=300, timestep=clock))
    data = mujoco.MjData(exp.model)
    mujoco.mj_forward(exp.model, data)
    full = np.zeros((2, 2))
    mujoco.mj_fullM(exp.model, data, full)
    inertia, mass, com = (Fraction(float(x[1])) for x in (params.inertias, params.masses, params.coms))
    exact = inertia + mass * com**2
    assert abs(Fraction(float(full[1, 1])) / exact - 1) > 1e-6  # MuJoCo's round-off
    assert abs(Fraction(float(exp.lumped.mass_matrix_upright()[1, 1])) / exact - 1) < 1e-15
    message = r"cannot follow the MuJoCo engine on a chain of lengths \[1000.0, 0.001\].*6.4e-06.*engine='mujoco'"
    with pytest.raises(ValueError, match=message):
        exp.with_engine("compiled").run([1.2, 1.2, 1.0])
    with pytest.raises(ValueError, match=message):
        gym.make("OscId-2dof", lengths=[1e3, 1e-3], engine="compiled", timestep=clock)
    with pytest.raises(ValueError, match=message):
        Experiment(params, ExperimentConfig(engine="compiled", timestep=clock))
    # A ratio of 1e3 MuJoCo still holds (its mass matrix within 3e-11): the engines agree as everywhere.
    wide = Experiment(ChainParams.make(2, lengths=[1e3, 1.0]), ExperimentConfig(steps=2000))
    f = np.array([[1.05, 1.05, 1.0], [1.2, 1.2, 1.0], [1.5, 1.5, 1.3]])
    assert compare(wide, f) == (3, 0, 0)

"""Issue 28 (hardening, fourth round): fall verdicts, horizons and strategies, one test per item at least."""

from __future__ import annotations

import dataclasses
import tracemalloc

import gymnasium as gym
import numpy as np
import pytest
from conftest import two_link_arm

import osc_env  # noqa: F401  (registers the ids)
from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.experiment import ArmExperiment
from osc_env.arm.load import load_mjcf
from osc_env.arm.model import ArmModel
from osc_env.chain.experiment import Experiment
from osc_env.chain.robot import ChainParams
from osc_env.plant.config import ExperimentConfig
from osc_env.plant.measure import Meter

#: The clock of the long chains: at 1/60 s their fastest mode at factor 2.5 is past the Euler limit (item 5).
CHAIN_CLOCK = ExperimentConfig(timestep=1 / 120)


def hinge_chain(n: int, length: float = 0.25, mass: float = 0.1) -> str:
    """MJCF of a serial chain of n hinges about +y, each link a rod of `length` m and `mass` kg, standing up."""
    inertia = mass * length**2 / 12
    bodies = "".join(
        f'<body name="b{k}" pos="0 0 {0 if k == 0 else length}"><joint name="j{k}" axis="0 1 0"/>'
        f'<inertial pos="0 0 {length / 2}" mass="{mass}" diaginertia="{inertia} {inertia} {inertia}"/>'
        for k in range(n)
    )
    return f"<mujoco><worldbody>{bodies}{'</body>' * n}</worldbody></mujoco>"


def _shipped(name: str) -> ArmModel:
    p = load_arm_params(name)
    return ArmModel(load_mjcf(make_arm_model(p)), pose=p.get("upright_pose"), start=p.get("upright_start"))


def test_item6_gravity_blind_memory_does_not_grow_with_samples_squared() -> None:
    """Item 6: the UR5e's gravity-blind basis at 1500 samples in a few MiB (a full SVD's U alone is 650 MiB), and the
    same directions as the economy SVD of the whole stack."""
    arm = _shipped("ur5e")
    tracemalloc.start()
    try:
        blind = arm.gravity_blind(samples=1500)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 16 * 2**20, f"peak {peak / 2**20:.0f} MiB"
    rng = np.random.default_rng(0)
    limited = arm.model.jnt_limited[: arm.n].astype(bool)
    lo = np.where(limited, arm.model.jnt_range[: arm.n, 0], -np.pi)
    hi = np.where(limited, arm.model.jnt_range[: arm.n, 1], np.pi)
    qs = [arm.pose.qpos, *rng.uniform(lo, hi, size=(1500, arm.n))]
    t = np.hstack([arm.body_gravity_torques(q) for q in qs])
    _, sv, vt = np.linalg.svd(t.T, full_matrices=False)
    expected = vt[sv <= 1e-9 * sv[0]]
    assert blind.shape == expected.shape == (2, arm.n)
    np.testing.assert_allclose(blind.T @ blind, expected.T @ expected, atol=1e-9)  # the same span


@pytest.mark.parametrize("method", ["linear_growth", "linear_frequencies", "linear_modes", "stiffness"])
def test_item11_huge_factors_are_one_line_errors(method: str) -> None:
    """Item 11: `linear_growth(np.full(6, 1e308))` was a LinAlgError deep in eigh; now a ValueError naming them."""
    arm = _shipped("ur5e")
    with pytest.raises(ValueError, match=r"^factors \[1e\+308, .* give a gravity stiffness beyond the float range"):
        getattr(arm, method)(np.full(6, 1e308))
    with pytest.raises(ValueError, match=r"^factors must have shape \(6,\), got shape \(5,\)$"):
        getattr(arm, method)(np.ones(5))
    assert np.all(np.isfinite(arm.linear_growth(np.full(6, 1e6))))  # large but representable: an answer


@pytest.mark.parametrize("n", [16, 24, 32, 40])
def test_item1_long_chains_that_fold_read_as_fallen_before_they_spin(n: int) -> None:
    """Item 1: a chain of 16-40 hinges at all 0.99 (and 0.97) folds at its base; the whole-arm energy rule let 32+
    links spin by hundreds of radians standing, 16-24 by 100+ rad before the fall. Each body's own tip now reads it
    within a few radians, about when the planar chain env's link-angle rule does, and 1.0 and 1.05 still stand."""
    exp = ArmExperiment(hinge_chain(n), CHAIN_CLOCK)
    fs = [0.97, 0.99, 1.0, 1.05]
    results = exp.run_batch(np.array([np.full(n, f) for f in fs]), record=True)
    for f, r in zip(fs, results, strict=True):
        if f < 1:
            assert r.fell and r.fall_reason == "energy", (f, r.fall_step)
            assert r.qpos is not None
            assert np.abs(r.qpos).sum(axis=1).max() < 30.0  # joints turned by a few rad, not 100+
        else:
            assert not r.fell, (f, r.fall_step)
    chain = Experiment(ChainParams.make(n, lengths=0.25, masses=0.1), CHAIN_CLOCK)
    planar = chain.run_batch(np.full((1, 2 * n - 1), 0.99))[0]
    assert planar.fell and planar.fall_step is not None and results[1].fall_step is not None
    assert results[1].fall_step < 1.6 * planar.fall_step  # about when the planar chain's rule flags it


def test_item1_the_push_drift_is_not_a_tip_and_a_base_fold_is() -> None:
    """Item 1, the rule itself on a 32-hinge chain: the push's rigid drift (0.8 rad on the pivot) stands; three base
    links folded down (the long chain's collapse) leave the mass centre above the pivot (the whole-arm rule alone:
    standing) but tip the bodies they carry below where tipping the arm rigidly by the window puts them."""
    exp = ArmExperiment(hinge_chain(32), CHAIN_CLOCK)
    rule = exp.fall_rule
    assert not rule.fallen(*_frames(exp, np.r_[0.8, np.zeros(31)]))
    q = np.zeros(32)
    q[0], q[3] = 2.3, -2.3  # links 1-3 at 2.3 rad (132 degrees), the rest upright above them
    xipos, xanchor = _frames(exp, q)
    assert float(rule.masses @ xipos[:, 2]) >= rule.threshold
    assert rule.fallen(xipos, xanchor)


def test_item1_adversary_folds_above_the_base_read_as_fallen() -> None:
    """Item 1, as an adversary: a 32-hinge chain whose upper half hangs folded beside its lower half keeps every
    body above the pivot (the whole-arm and per-body bounds: standing); on a planar arm each link is also held to
    the planar chain's own rule, and link 17 has turned by pi. A 12-hinge chain on a 50 kg base link at 0.97 spun
    its light links by 48 rad in all before the fall read; now about 10."""
    exp = ArmExperiment(hinge_chain(32), CHAIN_CLOCK)
    rule = exp.fall_rule
    q = np.zeros(32)
    q[16] = np.pi
    xipos, xanchor = _frames(exp, q)
    assert float(rule.masses @ xipos[:, 2]) >= rule.threshold
    assert np.all(xipos[rule.bodies, 2] - xanchor[rule.pivot, 2] >= rule.floor)
    assert rule.fallen(xipos, xanchor)
    inertia = [50 * 0.01 / 12] + [0.1 * 0.01 / 12] * 11
    bodies = "".join(
        f'<body name="b{k}" pos="0 0 {0 if k == 0 else 0.1}"><joint name="j{k}" axis="0 1 0"/><inertial pos="0 0 '
        f'0.05" mass="{50 if k == 0 else 0.1}" diaginertia="{inertia[k]} {inertia[k]} {inertia[k] / 100}"/>'
        for k in range(12)
    )
    heavy = ArmExperiment(f"<mujoco><worldbody>{bodies}{'</body>' * 12}</worldbody></mujoco>")
    fell, stood = heavy.run_batch(np.array([np.full(12, 0.97), np.full(12, 1.05)]), record=True)
    assert fell.fell and fell.qpos is not None and np.abs(fell.qpos).sum(axis=1).max() < 20.0
    assert not stood.fell


def _frames(exp: ArmExperiment, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import mujoco

    d = mujoco.MjData(exp.model)
    d.qpos[:] = exp.arm.pose.qpos + q
    mujoco.mj_kinematics(exp.model, d)
    return np.array(d.xipos[exp.arm.body_ids]), np.array(d.xanchor[: exp.n])


def test_item1_the_arm_env_flags_a_32_link_fold() -> None:
    """Item 1, through gym.make("OscId-arm", model=...): the fold is a fall and scores below all 1.05."""
    env = gym.make("OscId-arm", model=hinge_chain(32), steps=1500, timestep=1 / 120)
    env.reset(seed=0)
    _, low, *_ = env.step(np.full(32, 0.99))
    _, high, *_, info = env.step(np.full(32, 1.05))
    assert low < high
    env.close()


README_TWO_LINK = two_link_arm()


def test_item8_a_hanging_pose_is_refused_in_one_line() -> None:
    """Item 8: the README's two-link arm with pose=[0, 0] (hanging) was accepted and f = 0.7 never fell."""
    with pytest.raises(ValueError, match=r"^the pose \[0\.0, 0\.0\] is a stable \(hanging\) equilibrium") as info:
        gym.make("OscId-arm", model=README_TWO_LINK, pose=[0, 0])
    assert "\n" not in str(info.value)
    env = gym.make("OscId-arm", model=README_TWO_LINK)  # found upright: accepted, and the given upright pose too
    q = env.unwrapped.experiment.arm.pose.qpos
    env.close()
    gym.make("OscId-arm", model=README_TWO_LINK, pose=q.tolist()).close()


def test_item14_the_chain_refuses_a_horizon_too_short_to_resolve_the_cliff() -> None:
    """Item 14: `timestep=1e-4, steps=2000` on the 1-DOF chain scored f = 0.97 as 0.0, tied with 1.0; the arm env
    refused it, now the chain does in the same words, naming the steps that would resolve it."""
    msg = (
        r"^no body's gravity stiffness moves the frequency by the 7.85 rad/s an experiment of 0.2 s resolves "
        r".* an experiment of at least \d+ steps of 0.0001 s resolves it$"
    )
    with pytest.raises(ValueError, match=msg):
        gym.make("OscId-1dof", timestep=1e-4, steps=2000)
    env = gym.make("OscId-1dof", timestep=1e-4, steps=5000)  # 0.5 s: factor 2 gives a quarter period, accepted
    env.reset(seed=0)
    _, high, *_ = env.step(np.array([2.0]))
    _, best, *_ = env.step(np.array([1.0]))
    assert high < best
    env.close()


@pytest.mark.parametrize("engine", ["mujoco", "compiled"])
def test_item15_no_measured_frequency_exceeds_what_the_readings_can_show(engine: str) -> None:
    """Item 15: a fallen noisy chain read 8017 rad/s (the issue: 20 902) at 1/60 s, above pi / dt = 188.5 rad/s:
    noise crossings bunched just before the fall. Capped at pi / dt, single and batched paths alike. (Since item
    16 the rate band holds the process noise the angle noise causes through the compensation, and this chain's
    rates no longer chatter past the cap; the cap itself is shown on readings that alternate every step.)"""
    exp = Experiment(ChainParams.make(3), ExperimentConfig(angle_noise=1.0, engine=engine))
    fs = np.array([np.r_[np.full(3, v), np.ones(2)] for v in (0.5, 0.7, 0.9, 1.02)])
    results = exp.run_batch(fs, seeds=[0, 1, 2, 3])
    limit = np.pi / exp.config.timestep
    assert max(float(r.frequency.max()) for r in results) <= limit
    assert all(r.fell for r in results)
    meter = Meter(np.ones((1, 1)), -np.ones((1, 1)), exp.config.timestep)
    signs = np.where(np.arange(1, 41) % 2, -1.0, 1.0)[:, None, None]  # a sign change every step, both channels
    meter.update(signs, -signs, 1, np.ones((40, 1), dtype=bool))
    assert meter.results()[1][0, 0] == limit  # pi J / (2 t_J) with J = 80 events by t = 39.5 dt: above it
    single = exp.run(fs[1], seed=1)
    np.testing.assert_array_equal(single.frequency, results[1].frequency)


def test_item21_a_world_mocap_marker_is_ignored() -> None:
    """Item 21: a world-level mocap body (a target marker) was refused with the advice to load the MJCF with
    load_mjcf, which is what was done. Nothing moves it: the arm is accepted and behaves as without it."""
    marker = '<body name="target" mocap="true" pos="0.3 0 0.5"><geom type="sphere" size="0.02"/></body>'
    xml = README_TWO_LINK.replace("<worldbody>", "<worldbody>" + marker)
    with_marker = ArmExperiment(xml)
    plain = ArmExperiment(README_TWO_LINK)
    assert with_marker.arm.factor_names == plain.arm.factor_names == ["upper", "lower"]
    f = np.array([[0.97, 1.0], [1.1, 1.2]])
    for a, b in zip(with_marker.run_batch(f), plain.run_batch(f), strict=True):
        assert (a.fall_step, a.frequency.tolist()) == (b.fall_step, b.frequency.tolist())


@pytest.mark.parametrize(
    ("strategy", "budget", "options"),
    [
        ("least-squares", 1, {}),  # the estimate, and no budget left to check it
        ("least-squares", 1, {"frictionloss": 1e-3}),
        ("secant", 100, {"frictionloss": 1e-3}),
        ("secant", 100, "noise"),
    ],
)
def test_item17_an_answer_not_measured_is_unmeasured_not_a_failure(strategy: str, budget: int, options: object) -> None:
    """Item 17: least-squares with --budget 1 failed the run ("the answer's objective value is inf, not a
    measurement") although its estimate is exact; secant on 1-DOF at frictionloss 1e-3 and --noise 1e-3 failed
    with NaN. Each answer is reported, its value NaN where no experiment measured it."""
    from search.bench.plan import noise_options
    from search.bench.record import RunSpec
    from search.bench.run import run_one

    opts = noise_options(1e-3, {}) if options == "noise" else dict(options)  # type: ignore[call-overload]
    for seed in (0, 1):
        row, _ = run_one(RunSpec(strategy, "OscId-1dof", seed, budget, opts))
        assert row.error == "", row.error
        assert row.factors["f_g1"] is not None and abs(row.factors["f_g1"] - 1.0) < 0.1
        if strategy == "least-squares":
            assert np.isnan(row.best_value) and not row.best_fell and row.experiments == 1


FAST_CHAIN = [2.0, 0.019, 0.017, 0.024, 0.019, 0.07]  # lengths (m): a 6-link chain whose short links are fast modes


def test_item5_an_integration_instability_is_refused_not_scored_as_a_fall() -> None:
    """Item 5: a valid 6-link chain with lengths 0.017-2 m "fell" (reason "window") at factors in the box because
    omega dt passed the semi-implicit Euler limit 2 at 1/60 s (f = 2.5: step 26, f = 2: step 238). Refused at
    construction, naming the timestep that holds; at that timestep the top of the box stands."""
    params = ChainParams.make(6, lengths=FAST_CHAIN)
    top = np.r_[np.full(6, 2.5), np.ones(5)]
    fastest = Experiment(params, ExperimentConfig(timestep=1 / 240)).linear_frequencies(top).max()
    msg = (
        rf"^the fastest linear mode at every factor 2.5 \(the top of the box\) is {fastest:.4g} rad/s: omega dt = "
        rf"{fastest / 60:.3g} at timestep 0.01667 s is past the euler integrator's stability limit 2, .*; use "
        rf"timestep < {2 / fastest:.3g} s$"
    )
    with pytest.raises(ValueError, match=msg):
        Experiment(params)
    with pytest.raises(ValueError, match=msg):
        gym.make("OscId-3dof", n_links=6, lengths=FAST_CHAIN)
    with pytest.raises(ValueError, match=r"past the rk4 integrator's stability limit 2.83"):
        Experiment(params, ExperimentConfig(integrator="rk4", timestep=3.0 / fastest))
    exp = Experiment(params, ExperimentConfig(timestep=0.95 * 2 / fastest, steps=2000))
    assert not exp.run(top).fell  # the timestep named holds the top of the box


def test_item5_the_arm_refuses_it_too() -> None:
    """Item 5 on the arm env's plant: the same chain as MJCF, refused at 1/60 s in the same words."""
    from osc_env.chain.robot import make_model

    xml = make_model(ChainParams.make(6, lengths=FAST_CHAIN))
    with pytest.raises(ValueError, match=r"^the fastest linear mode at every factor 2.5 .* use timestep < 0.01"):
        ArmExperiment(xml)


def test_item13_the_engines_agree_or_the_chain_is_refused() -> None:
    """Item 13: n = 3 with masses 0.027, 0.00019 and 3574 kg at f = 1.05: MuJoCo fell at step 765, the compiled
    engine at 1603. Both were integrating past their stability limit (the fastest mode at 2.5 is 3407 rad/s, omega
    dt = 56.8 at 1/60 s): refused for both engines (item 5's check). At a timestep that holds the engines agree."""
    params = ChainParams.make(3, masses=[0.027, 0.00019, 3574])
    for engine in ("mujoco", "compiled"):
        with pytest.raises(ValueError, match=r"^the fastest linear mode at every factor 2.5 .* is 3407 rad/s"):
            Experiment(params, ExperimentConfig(engine=engine))
    cfg = ExperimentConfig(timestep=5e-4, steps=4000)
    f = np.array([np.r_[np.full(3, v), np.ones(2)] for v in (1.05, 0.9)])
    ref = Experiment(params, cfg).run_batch(f)
    fast = Experiment(params, dataclasses.replace(cfg, engine="compiled")).run_batch(f)
    for a, b in zip(ref, fast, strict=True):
        assert a.fall_step == b.fall_step
        np.testing.assert_allclose(a.frequency, b.frequency, rtol=1e-9)
    assert not ref[0].fell and ref[1].fell


def _stand_and_rank(results: list) -> None:  # noqa: ANN001
    """1.0 stands without a frequency (the best reward), 1.0001 stands with one, below 1 falls."""
    one, above, below = results
    assert not one.fell and np.all(one.frequency == 0.0)
    assert not above.fell and above.frequency.max() > 0.0
    assert below.fell


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("engine", ["mujoco", "compiled"])
def test_item7_the_optimum_stands_at_ten_thousand_steps_on_the_chain(n: int, engine: str) -> None:
    """Item 7: at steps >= 10 000 exactly 1.0 fell on 1-DOF and 3-DOF (the push's drift left the window at step
    9425) while 1.0001 stood. From where the push's own drift leaves the window, a state is held to the window
    with that drift taken off: single, batched and compiled paths alike; falls before then are unchanged."""
    f = np.array([np.r_[np.full(n, v), np.ones(n - 1)] for v in (1.0, 1.0001, 0.999)])
    exp = Experiment(ChainParams.make(n), ExperimentConfig(steps=10_000, engine=engine))
    results = exp.run_batch(np.repeat(f, 2, axis=0))[::2]  # 6 rows: the MuJoCo batch path (MIN_BATCH 5)
    _stand_and_rank(results)
    assert [exp.run(x).fall_step for x in f] == [r.fall_step for r in results]
    short = Experiment(ChainParams.make(n), ExperimentConfig(engine=engine)).run_batch(f)
    assert results[2].fall_step == short[2].fall_step  # the fall at 0.999 (step < 9425) is where it was


@pytest.mark.slow  # 1e5 steps: about 15 s
def test_item7_the_optimum_stands_at_a_hundred_thousand_steps_on_the_chain() -> None:
    """Item 7 at 10^5 steps (the compiled engine; the drift has turned joint 1 by 16.7 rad, 2.7 turns)."""
    for n in (1, 3):
        f = np.array([np.r_[np.full(n, v), np.ones(n - 1)] for v in (1.0, 1.0001, 0.999)])
        _stand_and_rank(
            Experiment(ChainParams.make(n), ExperimentConfig(steps=100_000, engine="compiled")).run_batch(f)
        )


def _ur5e(steps: int) -> ArmExperiment:
    p = load_arm_params("ur5e")
    return ArmExperiment(
        make_arm_model(p), ExperimentConfig(steps=steps), pose=p.get("upright_pose"), start=p.get("upright_start")
    )


def test_item7_the_optimum_stands_at_ten_thousand_steps_on_the_ur5e() -> None:
    """Item 7 on the arm: the UR5e at 1.0 fell at 10^4 steps; the energy rule now takes the push's own drift off
    from where that drift leaves it."""
    _stand_and_rank(_ur5e(10_000).run_batch(np.array([np.ones(6), np.full(6, 1.0001), np.full(6, 0.999)])))


@pytest.mark.slow  # the UR5e at 1e5 steps on MuJoCo's batch: about 25 s
def test_item7_the_optimum_stands_at_a_hundred_thousand_steps_on_the_ur5e() -> None:
    """Item 7 at 10^5 steps on the UR5e (the arm has no compiled engine)."""
    _stand_and_rank(_ur5e(100_000).run_batch(np.array([np.ones(6), np.full(6, 1.0001), np.full(6, 0.999)])))

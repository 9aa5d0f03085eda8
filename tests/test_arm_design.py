"""Experiment design on arms: shortening an experiment before its unstable modes tip the arm.

Independent answers: the same experiment run to the plant's own horizon (where
it falls, and whose first steps the shortened one must repeat to the bit), and
closed forms of the growth curves the extrapolation fits.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from test_any_arm import FINGERS, write_arm

from osc_env.arm.experiment import ArmExperiment
from osc_env.arm.load import load_mjcf
from osc_env.plant.config import ExperimentConfig
from search.objective import Objective
from search.response.arm_horizon import growth_rate, next_steps, passed, predicted, sensor_noise

#: Below the truth (1.0) the test arm's closed loop has a growing mode (1.5 /s at 0.9): it falls.
LOW = np.full(3, 0.9)
HORIZON = 2000


@pytest.fixture(scope="module")
def loaded(tmp_path_factory: pytest.TempPathFactory) -> Any:
    return load_mjcf(write_arm(tmp_path_factory.mktemp("arm")), lock=FINGERS)


@pytest.fixture(scope="module")
def exp(loaded: Any) -> ArmExperiment:
    return ArmExperiment(loaded, ExperimentConfig(steps=HORIZON))


def test_a_shortened_experiment_repeats_the_long_ones_first_steps_and_stands(exp: ArmExperiment) -> None:
    long = exp.run(LOW, record=True)
    assert long.fell and long.fall_step is not None and 100 < long.fall_step < HORIZON
    objective = Objective(exp)
    short = objective.run_batch(LOW[None], record=True, steps=long.fall_step - 1)[0]
    assert not short.fell and short.steps_run == long.fall_step - 1
    assert short.qpos is not None and long.qpos is not None and short.qvel is not None and long.qvel is not None
    assert np.array_equal(short.qpos, long.qpos[: long.fall_step])
    assert np.array_equal(short.qvel, long.qvel[: long.fall_step])
    assert objective.experiments == 1 and objective.falls == 0
    # the plant itself is untouched: its next experiment runs to its own horizon again
    assert exp.config.steps == HORIZON and exp.run(np.ones(3)).steps_run == HORIZON


def test_the_steps_its_readings_allow_end_before_the_fall(exp: ArmExperiment) -> None:
    """From a probe of the falling design, `next_steps` ends the next experiment before the fall the long run shows."""
    fall = exp.run(LOW).fall_step
    assert fall is not None
    objective = Objective(exp)
    probe = objective.run_batch(LOW[None], record=True, steps=60)[0]
    steps = next_steps(probe.qpos, probe.qvel, None, full=HORIZON, probe=60, timestep=exp.config.timestep)
    assert 60 < steps < fall
    again = objective.run_batch(LOW[None], record=True, steps=steps)[0]
    assert not again.fell and again.qpos is not None
    assert 0.05 < np.abs(again.qpos).max() < 0.5  # it went as far as the rule allowed (0.2 rad), not to a fall


@pytest.mark.slow  # 5 s on a quiet core (the fits); the two tests above keep the claim in the default run
def test_response_fit_keeps_every_experiment_standing_where_the_full_horizon_falls(exp: ArmExperiment) -> None:
    pytest.importorskip("pinocchio")
    from search.registry import make_strategy

    low, high = np.full(3, 0.6), np.full(3, 0.95)  # every design below the truth: each one falls when run long
    strategy = make_strategy("response-fit", space=exp.space, low=low, high=high, budget=5, seed=0)
    steps: list[int] = []
    objective = Objective(exp)
    run_batch = objective.run_batch

    def counted(factors: np.ndarray, **kwargs: object) -> list:  # type: ignore[type-arg]
        out = run_batch(factors, **kwargs)  # type: ignore[arg-type]
        steps.extend(r.steps_run for r in out)
        return out

    objective.run_batch = counted  # type: ignore[method-assign]
    result = strategy.optimize(objective)  # type: ignore[attr-defined]
    assert result.experiments == 5 and result.falls == 0
    designs = np.array([e.factors for e in result.history])
    falls = [r.fall_step for r in exp.run_batch(designs)]
    assert all(f is not None for f in falls)
    assert all(s < f for s, f in zip(steps, falls, strict=True))  # type: ignore[operator]


def test_the_growth_rate_of_a_rate_record() -> None:
    """An exponential's rate of growth is read exactly; a constant rate (a drift) and an oscillation do not grow."""
    k = np.arange(301, dtype=float)[:, None]
    rates = np.hstack([1e-8 * np.exp(0.05 * k), np.full_like(k, 0.01), np.abs(np.sin(0.3 * k)) + 1e-3])
    rate = np.maximum.accumulate(rates, axis=0)
    np.testing.assert_allclose(growth_rate(rate), [0.05, 0.0, 0.0], atol=1e-12)


def test_the_prediction_is_the_drift_plus_the_exponentials_excess() -> None:
    assert predicted(100.0, 0.1, 0.002, 0.0, 5.0) == pytest.approx(0.3)  # no growth: a drift at the current rate
    # growth g: the rate integrates to r (e^{g tau} - 1) / g; its excess over r tau counts `safety` times
    r, g, tau = 1e-4, 0.03, 50.0
    drift, excess = r * tau, r * (math.exp(g * tau) - 1) / g - r * tau
    assert predicted(tau, 0.01, r, g, 5.0) == pytest.approx(0.01 + drift + 5 * excess)
    assert predicted(tau, 0.01, r, 1e-9, 5.0) == pytest.approx(0.01 + drift, rel=1e-6)  # continuous at g -> 0
    assert predicted(5000.0, 0.0, 1e-12, 1.0, 5.0) == math.inf  # a growth beyond a float's range is beyond any reach


def test_next_steps_probe_fall_crossing_drift_and_growth() -> None:
    kw = {"full": 5000, "probe": 30, "timestep": 1 / 60}
    assert next_steps(None, None, None, **kw) == 30  # type: ignore[arg-type]
    assert next_steps(None, None, None, **{**kw, "full": 20}) == 20  # type: ignore[arg-type]
    q = np.zeros((301, 2))
    assert next_steps(q, q, 300, **kw) == 150  # type: ignore[arg-type]  # half the fall step
    t = np.arange(301)[:, None] / 60
    q = np.hstack([0.01 * t, 0.5 * t])  # the second joint drifted past 1 rad: the next is no longer than this one
    v = np.gradient(q, axis=0) * 60
    assert next_steps(q, v, None, **kw) == 300  # type: ignore[arg-type]
    assert passed(q, v, None, 1.0, 5.0) is None and passed(q, v, 200, 1.0, 5.0) == 100  # a drift bounds no other
    swing = 0.5 * np.sin(5 * t)  # a bounded swing of 0.5 rad: its rate does not grow, it bounds nothing
    assert passed(swing, 2.5 * np.cos(5 * t), None, 1.0, 5.0) is None
    t2 = t[:121]  # an unstable mode seen for 2 s: 0.4 rad at its end, its rate grown 20-fold over the second half
    grows, rate = 1e-3 * np.exp(3 * t2), 3e-3 * np.exp(3 * t2)
    assert passed(grows, rate, None, 1.0, 5.0) == int(np.ceil(60 * np.log(200) / 3))  # where it was at 0.2 rad
    assert passed(grows[:101], rate[:101], None, 1.0, 5.0) is None  # at 1.67 s it was still below 0.2 rad
    drift = np.hstack([0.01 * t, np.zeros_like(t)])[:61]  # a drift at 0.01 rad/s: 4x longer, 240 steps
    assert next_steps(drift, np.full_like(drift, 0.01), None, **kw) == 240  # type: ignore[arg-type]
    # an unstable mode q = a sinh(g t) / g seen for 1 s: ends where the prediction reaches 1 rad, before 4x
    g, a = 3.0, 1e-3
    qs, vs = a * np.sinh(g * t[:61]) / g, a * np.cosh(g * t[:61])
    steps = next_steps(qs, vs, None, **kw)  # type: ignore[arg-type]
    assert 61 < steps < 240
    true_at_end = a * np.sinh(g * steps / 60) / g
    assert 0.02 < true_at_end < 0.5  # the mode itself is well short of a fall there


def test_shortened_refuses_more_steps_than_the_plant_runs(exp: ArmExperiment) -> None:
    with pytest.raises(ValueError, match=r"steps must be an integer in \[1, 2000\]"):
        exp.shortened(2001)
    with pytest.raises(ValueError, match="steps must be"):
        Objective(exp).evaluate_batch(np.ones((1, 3)), steps=0)
    assert exp.shortened(HORIZON) is exp


def test_a_shortened_fall_is_graded_on_its_own_steps(exp: ArmExperiment) -> None:
    objective = Objective(exp)
    fall = exp.run(LOW).fall_step
    assert fall is not None
    out = objective.evaluate_batch(LOW[None], steps=fall + 10)
    # the fall penalty is P (2 - fall_step / steps) with the experiment's own steps
    assert out.fell[0] and out.values[0] == pytest.approx(objective.fall_penalty * (2 - fall / (fall + 10)))


def test_shorten_is_a_bool_and_off_runs_the_plants_steps(exp: ArmExperiment) -> None:
    pytest.importorskip("pinocchio")
    from search.registry import make_strategy

    box = {"space": exp.space, "low": np.full(3, 0.6), "high": np.full(3, 0.95), "budget": 2}
    with pytest.raises(ValueError, match="shorten must be True or False, got 'no'"):
        make_strategy("response-fit", **box, shorten="no")
    strategy = make_strategy("response-fit", **box, shorten=False)
    strategy.full_steps = HORIZON  # as `optimize` sets it
    assert strategy.horizon() is None


@pytest.mark.parametrize(
    "engine",
    ["mujoco", pytest.param("compiled", marks=pytest.mark.slow)],  # compiled: 6 s, its kernel's compilation
)
def test_the_chains_shortened_experiment_repeats_its_long_ones_first_steps(engine: str) -> None:
    """One mechanism for every plant: a planar chain below its cliff, both engines, batch and single paths alike."""
    from osc_env.chain.experiment import Experiment
    from osc_env.chain.robot import ChainParams

    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=600, engine=engine))
    f = np.array([0.9, 0.9, 1.0])
    long = exp.run(f, record=True)
    assert long.fell and long.fall_step is not None and long.qpos is not None
    k = long.fall_step - 1
    for short in (
        exp.shortened(k).run(f, record=True),
        *Objective(exp).run_batch(np.tile(f, (2, 1)), record=True, steps=k),
    ):
        assert not short.fell and short.steps_run == k and short.qpos is not None
        assert np.array_equal(short.qpos, long.qpos[: k + 1])


def test_sensor_noise_is_read_from_the_euler_identity_that_noiseless_readings_keep(
    exp: ArmExperiment, loaded: Any
) -> None:
    """MuJoCo's semi-implicit Euler keeps q_{k+1} = q_k + h qdot_{k+1}; angle or rate noise breaks it, torques not."""
    h = exp.config.timestep
    for options, noisy in [
        ({}, False),
        ({"torque_noise": 1e-2}, False),  # process noise: the readings are still the integrator's own
        ({"angle_noise": 1e-8}, True),
        ({"rate_noise": 1e-8}, True),
    ]:
        plant = ArmExperiment(loaded, ExperimentConfig(steps=200, **options))
        r = plant.run_batch(np.ones((1, 3)), record=True, seeds=[3])[0]
        assert r.qpos is not None and r.qvel is not None
        assert sensor_noise(r.qpos, r.qvel, h) is noisy, options


def test_after_a_noisy_experiment_that_stood_the_next_runs_the_whole_horizon(loaded: Any) -> None:
    """Noisy rows: every step counts (only a fall shortens); noiseless readings keep the growth rule's length."""
    from search.registry import make_strategy

    for options, full in [({"angle_noise": 1e-6, "rate_noise": 1e-5}, True), ({}, False)]:
        objective = Objective(ArmExperiment(loaded, ExperimentConfig(steps=HORIZON, **options)))
        s = make_strategy("response-fit", space=objective.space, low=np.full(3, 0.8), high=np.full(3, 1.3), budget=2)
        lengths: list[int | None] = []

        def recorded(original: Any = s.horizon, lengths: list[int | None] = lengths) -> int | None:
            lengths.append(original())
            return lengths[-1]

        s.horizon = recorded  # type: ignore[method-assign]
        s.optimize(objective)
        assert lengths[0] == s.probe and (lengths[1] == HORIZON) is full, (options, lengths)


def test_under_noise_a_design_near_an_earlier_fall_runs_at_most_half_its_fall_step(exp: ArmExperiment) -> None:
    """A noisy experiment that stood does not lift the bound a nearby earlier fall set (the iiwa at --noise 1e-3 fell
    13 times in 30 when every standing experiment sent the next back to the full horizon); a far fall does not bound."""
    from search.base import Readings
    from search.registry import make_strategy
    from search.response.arm_rows import kinematics_of

    objective = Objective(exp)
    low, high = np.full(3, 0.8), np.full(3, 1.3)
    s = make_strategy("response-fit", space=objective.space, low=low, high=high, budget=5)
    s.kinematics = kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos)
    s.full_steps, s._noisy = HORIZON, True
    h = exp.config.timestep
    design = np.full(3, 1.25)
    quiet = np.zeros((11, 3))
    for fallen_at, expected in [(design, 300), (low, HORIZON)]:
        s._readings = [Readings(fallen_at, quiet, quiet, 600, h), Readings(design, quiet, quiet, None, h)]
        s._next = design
        assert s.horizon() == expected

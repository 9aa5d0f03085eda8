"""Property-based checks over random robots and factors (hypothesis)."""

import mujoco
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from osc_env.chain.dynamics import Lumped, compensation, n_factors
from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams, load_model
from osc_env.envs.chain import FACTOR_HIGH, FACTOR_LOW, OscIdEnv

positive = st.floats(0.05, 5.0, allow_nan=False)


@st.composite
def robots(draw, max_links: int = 5) -> ChainParams:
    n = draw(st.integers(1, max_links))
    lengths = np.array(draw(st.lists(st.floats(0.1, 3.0), min_size=n, max_size=n)))
    # MuJoCo's compiler snaps an inertial offset below ~1e-6 m onto the body
    # frame (body_sameframe), so centres of mass start at 1e-4 of the length.
    fraction = st.one_of(st.just(0.0), st.floats(1e-4, 1.0))
    # The last link's centre of mass stays off its joint: with c_n = 0 its factors have no effect and
    # ChainParams refuses the robot (a degenerate robot, tests/test_bad_inputs.py).
    fractions = np.array(draw(st.lists(fraction, min_size=n - 1, max_size=n - 1)) + [draw(st.floats(1e-4, 1.0))])
    return ChainParams.make(
        n,
        lengths=lengths,
        masses=draw(st.lists(positive, min_size=n, max_size=n)),
        coms=fractions * lengths,
        inertias=draw(st.lists(st.floats(1e-3, 2.0), min_size=n, max_size=n)),
    )


@settings(max_examples=60, deadline=None)
@given(params=robots(max_links=6), data=st.data())
def test_closed_form_equals_qfrc_bias(params: ChainParams, data) -> None:
    n = params.n
    q = np.array(data.draw(st.lists(st.floats(-np.pi, np.pi), min_size=n, max_size=n)))
    qdot = np.array(data.draw(st.lists(st.floats(-10, 10), min_size=n, max_size=n)))
    model = load_model(params)
    d = mujoco.MjData(model)
    d.qpos[:], d.qvel[:] = q, qdot
    mujoco.mj_forward(model, d)
    ours = compensation(Lumped.of(params), q, qdot, np.ones(n_factors(n)))
    scale = 1.0 + np.abs(d.qfrc_bias).max()
    np.testing.assert_allclose(ours, d.qfrc_bias, rtol=0, atol=1e-11 * scale)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(n=st.integers(1, 3), data=st.data())
def test_no_action_in_the_box_gives_non_finite_output(n: int, data) -> None:
    env = OscIdEnv(n_links=n, steps=400)
    env.reset(seed=0)
    action = np.array(data.draw(st.lists(st.floats(FACTOR_LOW, FACTOR_HIGH), min_size=2 * n - 1, max_size=2 * n - 1)))
    obs, reward, terminated, truncated, info = env.step(action)
    assert np.all(np.isfinite(obs)) and np.isfinite(reward) and env.observation_space.contains(obs)
    assert terminated and not truncated


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(params=robots(max_links=3), data=st.data())
def test_result_records_are_consistent(params: ChainParams, data) -> None:
    n = params.n
    exp = Experiment(params, ExperimentConfig(steps=500))
    rows = data.draw(st.integers(1, 4))
    factors = np.array(
        [data.draw(st.lists(st.floats(0.5, 2.5), min_size=2 * n - 1, max_size=2 * n - 1)) for _ in range(rows)]
    )
    for r in exp.run_batch(factors):
        assert r.fell == (r.fall_step is not None)
        assert r.steps_run == (r.fall_step if r.fell else 500)
        assert np.all(r.periods >= 0) and np.all(r.frequency >= 0) and np.all(r.amplitude >= 0)
        assert np.all(np.isfinite(r.frequency)) and np.all(np.isfinite(r.amplitude))
        assert np.array_equal(r.below_one_period, r.periods < 1)
        if not r.fell:  # standing means every absolute angle stayed inside the window
            assert np.all(r.amplitude <= 2 * exp.config.fall_window)

"""Least-squares identification (docs/method.md section 7): regressor against MuJoCo, known answers, failures."""

import mujoco
import numpy as np
import pytest

pytest.importorskip("cvxpy")

from baselines.least_squares import (  # noqa: E402
    LeastSquaresStrategy,
    identify,
    pack,
    param_names,
    regressor,
    to_factors,
    unpack,
)
from osc_env.chain.dynamics import Lumped  # noqa: E402
from osc_env.chain.excitation import ExcitationConfig, run_excitation  # noqa: E402
from osc_env.chain.experiment import Experiment, ExperimentConfig  # noqa: E402
from osc_env.chain.robot import ChainParams, load_model  # noqa: E402
from osc_env.core.space import FactorSpace  # noqa: E402
from search.base import Identifier  # noqa: E402
from search.objective import Objective  # noqa: E402
from search.registry import make_strategy  # noqa: E402

chain = FactorSpace.for_chain  # the factor space of a planar n-link chain


def random_chain(rng: np.random.Generator, n: int) -> ChainParams:
    """A chain within a factor of about 2 of the tracker's nominal 1 kg rods."""
    lengths = rng.uniform(0.5, 1.5, n)
    masses = rng.uniform(0.6, 1.6, n)
    return ChainParams.make(
        n,
        lengths=lengths,
        masses=masses,
        coms=rng.uniform(0.3, 0.7, n) * lengths,
        inertias=masses * lengths**2 / 12 * rng.uniform(0.5, 2.0, n),
    )


@pytest.mark.parametrize("n", range(1, 6))
def test_regressor_equals_mujoco_inverse_dynamics(n: int) -> None:
    rng = np.random.default_rng(10 + n)
    params = random_chain(rng, n)
    model = load_model(params)
    data = mujoco.MjData(model)
    q = rng.uniform(-np.pi, np.pi, (15, n))
    qdot = rng.uniform(-4.0, 4.0, (15, n))
    qddot = rng.uniform(-10.0, 10.0, (15, n))
    tau = regressor(q, qdot, qddot) @ pack(Lumped.of(params))
    for k in range(len(q)):
        data.qpos[:], data.qvel[:], data.qacc[:] = q[k], qdot[k], qddot[k]
        mujoco.mj_inverse(model, data)
        np.testing.assert_allclose(tau[k * n : (k + 1) * n], data.qfrc_inverse, rtol=0, atol=1e-10)


def test_pack_unpack_and_names() -> None:
    lumped = Lumped.of(random_chain(np.random.default_rng(0), 3))
    pi = pack(lumped)
    assert param_names(3) == ["J_1", "J_2", "J_3", "phi_1", "phi_2", "phi_3", "H_12", "H_13", "H_23"]
    back = unpack(pi, 3, lumped.g)
    np.testing.assert_array_equal(back.coupling, lumped.coupling)
    np.testing.assert_allclose(to_factors(back, lumped), np.ones(5), atol=1e-15)


@pytest.mark.parametrize("derivatives", ["simulator", "differences"])
def test_recorded_derivatives_are_exact(derivatives: str) -> None:
    """Noiseless, both derivative sources satisfy the dynamics to rounding."""
    params = random_chain(np.random.default_rng(3), 3)
    data = run_excitation(params, config=ExcitationConfig(steps=600, derivatives=derivatives))
    resid = regressor(data.q, data.qdot, data.qddot) @ pack(Lumped.of(params)) - data.tau.reshape(-1)
    assert np.max(np.abs(resid)) < 1e-8


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("consistent", [False, True])
def test_noiseless_recovers_every_factor(n: int, consistent: bool) -> None:
    params = random_chain(np.random.default_rng(20 + n), n)
    data = run_excitation(params, config=ExcitationConfig(steps=2000), rng=np.random.default_rng(n))
    est = identify(data, Lumped.of(params), lengths=params.lengths, consistent=consistent)
    assert est.status == "optimal"
    np.testing.assert_allclose(est.factors[:n], 1.0, atol=1e-6)  # gravity factors
    np.testing.assert_allclose(est.factors[n:], 1.0, atol=1e-6)  # Coriolis factors
    assert 1.0 <= est.condition < 1e4
    assert est.rms_residual < 1e-8


def test_noisy_estimate_is_close_and_seeded() -> None:
    params = ChainParams.make(3)
    cfg = ExcitationConfig(steps=3000, angle_noise=1e-4, torque_noise=0.01)
    a = run_excitation(params, config=cfg, rng=np.random.default_rng(5))
    b = run_excitation(params, config=cfg, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau, b.tau)
    assert a.source == "differences" and a.cutoff == 2.0
    est = identify(a, Lumped.of(params), lengths=params.lengths)
    assert np.max(np.abs(est.factors[:3] - 1)) < 1e-2


def test_solver_failure_is_a_clear_error() -> None:
    params = ChainParams.make(2)
    data = run_excitation(params, config=ExcitationConfig(steps=300))
    with pytest.raises(RuntimeError, match="solver"):
        identify(data, Lumped.of(params), lengths=params.lengths, solver="NO_SUCH_SOLVER")


def test_bad_options_raise() -> None:
    with pytest.raises(ValueError, match="angle_noise"):
        ExcitationConfig(angle_noise=-1.0)
    with pytest.raises(ValueError, match="derivatives"):
        ExcitationConfig(derivatives="magic")
    with pytest.raises(ValueError, match="amplitude"):
        ExcitationConfig(amplitude=2.0)
    with pytest.raises(ValueError, match="lengths"):
        params = ChainParams.make(2)
        identify(run_excitation(params, config=ExcitationConfig(steps=100)), Lumped.of(params), lengths=[1.0])


def test_strategy_smoke_counts_experiments() -> None:
    """The registered strategy: 1 excitation + 1 oscillation check, factors near 1."""
    exp = Experiment(ChainParams.make(2, masses=[1.2, 0.9]), ExperimentConfig(steps=300))
    objective = Objective(exp)
    strategy = make_strategy("least-squares", space=chain(2), low=np.full(3, 0.5), high=np.full(3, 2.5), budget=2)
    assert isinstance(strategy, LeastSquaresStrategy)
    result = strategy.identify(objective)
    assert result.experiments == 2 and objective.experiments == 2
    np.testing.assert_allclose(result.best_factors, 1.0, atol=1e-6)
    assert np.isfinite(result.best_value)
    assert isinstance(strategy, Identifier) and not hasattr(strategy, "ask")


@pytest.mark.slow
@pytest.mark.parametrize("n", [1, 3])
def test_full_excitation_noisy_matches_the_readme(n: int) -> None:
    """5000-step excitation, 'low' noise (1e-4 rad, 1e-2 N m): measured below 2e-4 on seeds 0-2."""
    params = ChainParams.make(n)
    for seed in range(3):
        cfg = ExcitationConfig(angle_noise=1e-4, torque_noise=1e-2)
        data = run_excitation(params, config=cfg, rng=np.random.default_rng(seed))
        est = identify(data, Lumped.of(params), lengths=params.lengths)
        assert np.max(np.abs(est.factors[:n] - 1)) < 5e-4


def test_best_at_follows_the_estimate_then_its_check() -> None:
    exp = Experiment(ChainParams.make(1), ExperimentConfig(steps=300))
    strategy = make_strategy("least-squares", space=chain(1), low=np.array([0.5]), high=np.array([2.5]), budget=2)
    strategy.identify(Objective(exp))
    assert strategy.best_at(0) is None
    assert strategy.best_at(1) is strategy.history[0] and strategy.best_at(2) is strategy.history[1]
    np.testing.assert_allclose(strategy.best_at(2).factors, 1.0, atol=1e-6)

"""mujoco.sysid on the excitation data: known answers, accounting, clear failures."""

import numpy as np
import pytest

pytest.importorskip("cvxpy")
sysid = pytest.importorskip("mujoco.sysid")
if not hasattr(sysid, "optimize"):
    pytest.skip("mujoco[sysid] extra not installed", allow_module_level=True)

from baselines.sysid import MujocoSysidStrategy, identify_sysid, sysid_spec  # noqa: E402
from osc_env.chain.dynamics import Lumped  # noqa: E402
from osc_env.chain.excitation import ExcitationConfig, run_excitation  # noqa: E402
from osc_env.chain.experiment import Experiment, ExperimentConfig  # noqa: E402
from osc_env.chain.robot import ChainParams  # noqa: E402
from osc_env.core.space import FactorSpace  # noqa: E402
from search.objective import Objective  # noqa: E402
from search.registry import make_strategy  # noqa: E402

chain = FactorSpace.for_chain  # the factor space of a planar n-link chain


def test_spec_has_named_sensors() -> None:
    model = sysid_spec(ChainParams.make(2)).compile()
    assert [model.sensor(i).name for i in range(model.nsensor)] == ["q1", "q2", "v1", "v2"]


# n = 2 (4-12 s of mujoco.sysid) under -m slow, to keep the default suite under 3 minutes.
@pytest.mark.parametrize("n", [1, pytest.param(2, marks=pytest.mark.slow)])
def test_noiseless_recovers_lumped_factors(n: int) -> None:
    truth = ChainParams.make(n, masses=[1.2, 0.8][:n], coms=[0.45, 0.55][:n])
    data = run_excitation(truth, config=ExcitationConfig(steps=600, derivatives="simulator"))
    est = identify_sysid(data, Lumped.of(truth), lengths=truth.lengths, nthread=1)
    np.testing.assert_allclose(est.factors, 1.0, atol=1e-6)
    assert est.segments == 20 and est.iterations >= 1


def test_needs_raw_rates_and_valid_segments() -> None:
    truth = ChainParams.make(1)
    with pytest.raises(ValueError, match="simulator"):
        identify_sysid(
            run_excitation(truth, config=ExcitationConfig(steps=100, derivatives="differences")),
            Lumped.of(truth),
            lengths=truth.lengths,
        )
    data = run_excitation(truth, config=ExcitationConfig(steps=100, derivatives="simulator"))
    with pytest.raises(ValueError, match="segment"):
        identify_sysid(data, Lumped.of(truth), lengths=truth.lengths, segment=1)


def test_non_convergence_is_an_error() -> None:
    truth = ChainParams.make(2, masses=[1.3, 0.7])
    data = run_excitation(truth, config=ExcitationConfig(steps=300, derivatives="simulator"))
    with pytest.raises(RuntimeError, match="did not converge"):
        identify_sysid(data, Lumped.of(truth), lengths=truth.lengths, max_iters=1, nthread=1)


# slow: a full mujoco.sysid fit to a spurious minimum (10-35 s)
@pytest.mark.slow
def test_spurious_local_minimum_is_an_error() -> None:
    """Measured: with 1 s segments this fit stops with a centre of mass and an inertia on their bounds."""
    truth = ChainParams.make(2, masses=[1.2, 0.8], coms=[0.45, 0.55])
    data = run_excitation(truth, config=ExcitationConfig(steps=600, derivatives="simulator"))
    with pytest.raises(RuntimeError, match="bound"):
        identify_sysid(data, Lumped.of(truth), lengths=truth.lengths, segment=60, nthread=1)


def test_strategy_smoke() -> None:
    exp = Experiment(ChainParams.make(1, masses=1.3), ExperimentConfig(steps=300))
    objective = Objective(exp, nthread=1)
    strategy = make_strategy(
        "mujoco-sysid", space=chain(1), low=np.array([0.5]), high=np.array([2.5]), budget=2, steps=300
    )
    assert isinstance(strategy, MujocoSysidStrategy)
    result = strategy.identify(objective)
    assert result.experiments == 2 == objective.experiments
    np.testing.assert_allclose(result.best_factors, 1.0, atol=1e-6)

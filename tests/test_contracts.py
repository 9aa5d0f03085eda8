"""Contracts that follow the registries: every registered strategy and identifier, the factor space, the records."""

from __future__ import annotations

import importlib.util
import inspect
import math

import gymnasium as gym
import numpy as np
import pytest
from conftest import oscid_ids, spec_kwargs

from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.experiment import ArmExperiment
from osc_env.chain.experiment import Experiment
from osc_env.chain.robot import ChainParams
from osc_env.core.scoring import max_coriolis_error, max_gravity_error
from osc_env.core.space import FactorSpace
from osc_env.envs.chain import OscIdEnv
from osc_env.plant.config import ExperimentConfig
from osc_env.plant.protocol import PlantExperiment
from search.base import Identifier, Outcome, Strategy, run_search
from search.bench.record import RunRow, RunSpec
from search.bench.run import run_one
from search.objective import Objective
from search.registry import ENTRY_POINTS, EXTRAS, STRATEGIES, make_strategy, names

#: The module an extra provides, to skip cleanly without it.
EXTRA_MODULES = {"ls": "cvxpy", "sysid": "mujoco.sysid", "rl": "stable_baselines3"}
#: Budgets the strategies need at least (PPO trains whole rollouts of 4 x 16, SAC batches of 16).
BUDGET = {"rl-ppo": 65, "rl-sac": 17}
#: Options that keep each contract run to seconds (a short excitation).
OPTIONS: dict[str, dict[str, int]] = {"least-squares": {"steps": 300}, "mujoco-sysid": {"steps": 300}}


def _needs(name: str) -> None:
    extra = EXTRAS.get(name)
    if extra is not None:
        pytest.importorskip(EXTRA_MODULES[extra])
        if extra == "sysid":
            from baselines.sysid import import_sysid

            try:
                import_sysid()
            except RuntimeError as exc:
                pytest.skip(str(exc))


def _plant(kind: str) -> PlantExperiment:
    """A 200-step plant of each kind: the 1-link chain, or the UR5e arm (6 body factors)."""
    config = ExperimentConfig(steps=200)
    if kind == "chain":
        return Experiment(ChainParams.make(1), config)
    params = load_arm_params("ur5e")
    return ArmExperiment(make_arm_model(params), config, pose=params["upright_pose"])


@pytest.mark.parametrize("plant", ["chain", "arm"])
@pytest.mark.parametrize("name", names())
def test_every_registered_search_keeps_the_contract(name: str, plant: str) -> None:
    """Budget kept, every experiment counted by the objective alone, a complete history and answer.

    On a chain and on an arm; a strategy that cannot search the arm's space
    (a planar-chain baseline) must refuse it at construction, in one line.
    """
    _needs(name)
    exp = _plant(plant)
    objective = Objective(exp)
    budget = BUDGET.get(name, 6)
    dim = exp.space.dim
    low, high = np.full(dim, 0.7), np.full(dim, 2.1)
    try:
        searcher = make_strategy(
            name, space=exp.space, low=low, high=high, budget=budget, seed=0, **OPTIONS.get(name, {})
        )
    except ValueError as exc:
        assert plant == "arm" and "\n" not in str(exc), exc
        pytest.skip(f"{name} refuses the arm: {exc}")
    assert isinstance(searcher, (Strategy, Identifier)) and type(searcher).name == name
    assert isinstance(searcher, Strategy) != isinstance(searcher, Identifier)
    result = run_search(searcher, objective)
    assert result.experiments == len(result.history) == objective.experiments <= budget
    assert result.falls == sum(e.fell for e in result.history) == objective.falls
    assert result.best_factors.shape == (dim,)
    for k in range(len(result.history) + 1):
        b = searcher.best_at(k)
        # An experiment of the history, or an estimate no experiment ran at (value NaN, response-fit and secant).
        assert b is None or any(b is e for e in result.history) or (math.isnan(b.value) and not b.fell)


@pytest.mark.parametrize("name", names())
def test_unknown_options_are_refused_by_name(name: str) -> None:
    _needs(name)
    with pytest.raises(ValueError, match="colour"):
        make_strategy(name, space=FactorSpace.for_chain(1), low=[0.5], high=[2.5], budget=5, colour=1)


def test_entry_points_name_their_classes() -> None:
    for name, target in ENTRY_POINTS.items():
        module, _, attr = target.partition(":")
        assert importlib.util.find_spec(module) is not None, target
        assert attr and name in STRATEGIES


# -- a factor space that is not a chain: the masks, not "the first n" ------------------------------

ARM = FactorSpace(("a", "b", "c"), gravity=(False, True, False), coriolis=(False, False, True), chain=None)


class ArmCliff:
    """A known-answer problem on `ARM`: the gravity factor `b` has its cliff at 1.3 (not 1.0)."""

    def __init__(self) -> None:
        self.experiments = 0

    def evaluate_batch(self, factors: np.ndarray, *, record: bool = False) -> Outcome:
        x = np.atleast_2d(factors)
        g = x[:, 1] - 1.3
        fell = g < 0
        self.experiments += len(x)
        standing = np.sqrt(np.clip(g, 0, None)) + 0.01 * (x[:, 2] - 1.1) ** 2 + 0.001 * (x[:, 0] - 0.9) ** 2
        return Outcome(np.where(fell, 100.0 * (1.0 - g), standing), fell)


@pytest.mark.parametrize("name", ["bisection", "grid"])
def test_boundary_strategies_use_the_gravity_mask(name: str) -> None:
    low, high = np.array([0.6, 0.7, 0.6]), np.array([2.2, 2.3, 2.1])
    strategy = make_strategy(name, space=ARM, low=low, high=high, budget=80, seed=0)
    assert isinstance(strategy, Strategy)
    result = strategy.optimize(ArmCliff())
    assert abs(result.best_factors[1] - 1.3) < 2e-2
    assert max_gravity_error(result.best_factors, ARM, optimum=1.3) < 2e-2


@pytest.mark.parametrize("name", ["mujoco-sysid"])  # least-squares has an arm branch (baselines/least_squares_arm.py)
def test_excitation_identifiers_refuse_a_general_arm(name: str) -> None:
    _needs(name)
    with pytest.raises(ValueError, match="chain"):
        make_strategy(name, space=ARM, low=np.full(3, 0.5), high=np.full(3, 2.5), budget=5)


def test_factor_space_of_a_chain_and_the_metric() -> None:
    space = FactorSpace.for_chain(3)
    assert space.names == ("f_g1", "f_g2", "f_g3", "f_c2", "f_c3") and space.dim == 5 and space.chain == 3
    f = np.array([1.01, 0.97, 1.0, 1.5, 0.8])
    assert max_gravity_error(f, space) == pytest.approx(0.03)
    assert max_coriolis_error(f, space) == pytest.approx(0.5)
    assert math.isnan(max_coriolis_error(np.array([1.2]), FactorSpace.for_chain(1)))
    with pytest.raises(ValueError, match="shape"):
        max_gravity_error(np.ones(3), space)
    with pytest.raises(ValueError, match="either gravity or Coriolis"):
        FactorSpace(("x",), (True,), (True,))


# -- the env's options are its signature --------------------------------------------------------------


def test_env_options_are_its_signature_with_the_config_defaults() -> None:
    params = inspect.signature(OscIdEnv).parameters
    assert not any(p.kind is p.VAR_KEYWORD for p in params.values())
    cfg = ExperimentConfig()
    for field in ("timestep", "steps", "integrator", "fall_window", "damping", "delay", "hysteresis"):
        assert params[field].default == getattr(cfg, field), field
    assert params["record"].default is False


@pytest.mark.parametrize("env_id", oscid_ids("osc_env.envs.chain"))
def test_record_puts_the_readings_in_info(env_id: str) -> None:
    n = spec_kwargs(env_id)["n_links"]
    env = gym.make(env_id, steps=400, record=True)
    env.reset(seed=0)
    a = np.concatenate([np.full(n, 0.5), np.ones(n - 1)])  # far below the cliff: falls
    *_, info = env.step(a)
    assert info["fell"] and info["qpos"].shape == (info["fall_step"], n) == info["qvel"].shape
    vec = gym.make_vec(env_id, num_envs=2, steps=400, record=True)
    vec.reset(seed=0)
    *_, vinfo = vec.step(np.stack([a, np.concatenate([np.full(n, 1.1), np.ones(n - 1)])]))
    final = vinfo["final_info"]  # Gymnasium's same-step convention: the step infos, batched, with masks
    np.testing.assert_array_equal(final["qpos"][0], info["qpos"])
    assert final["qpos"][1].shape == (401, n) and final["_qpos"].all()


def test_objective_records_only_what_the_sensors_saw() -> None:
    exp = Experiment(ChainParams.make(2), ExperimentConfig(steps=400))
    out = Objective(exp).evaluate_batch(np.array([[1.1, 1.1, 1.0], [0.5, 0.5, 1.0]]), record=True)
    assert out.records is not None and len(out.records) == 2
    standing, fallen = out.records
    assert standing.fall_step is None and standing.qpos.shape == (401, 2) and standing.timestep == exp.config.timestep
    assert fallen.fall_step is not None and fallen.qvel.shape == (fallen.fall_step, 2)
    assert set(vars(standing)) == {"factors", "qpos", "qvel", "fall_step", "timestep"}


def test_a_run_record_reads_back_to_the_same_row() -> None:
    record, _ = run_one(RunSpec("random", "OscId-2dof", 1, 4, {"steps": 150}))
    row = record.to_row()
    again = RunRow.from_row(row)
    assert again.to_row() == row and again == record.__class__(**{**vars(again)})
    assert again.max_gravity_error == record.max_gravity_error and again.box_low == record.box_low

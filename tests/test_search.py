"""Search strategies on problems with known answers, and the claims of issue 3 on the real envs.

The synthetic problems (`Cliff`) are about the strategies, not the physics:
each gravity factor has a fall cliff at a known boundary b (deliberately not
1.0), the objective is a frequency-like sqrt(f - b) above it and a graded
penalty below, as `osc_env.core.scoring` builds it. The must-show thresholds run
on the real 5000-step envs.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from osc_env.core.space import FactorSpace
from search.base import Outcome, Strategy
from search.bench import RunSpec, box_is_fair, draw_box, error_trace, run_one
from search.objective import Objective
from search.registry import STRATEGIES, make_strategy
from search.strategies.bisection import Bisection
from search.strategies.grid import Grid

chain = FactorSpace.for_chain  # the factor space of a planar n-link chain

BUILT_IN = ["grid", "bisection", "cmaes", "random"]


class Cliff:
    """A known-answer stand-in for the experiment: cliffs at `boundary`, optimum on them.

    value = sum_a sqrt(f_g[a] - b_a) + 0.01 sum (f_c - c)^2 when every f_g > b,
    else a graded fall penalty 100 * (1 + depth below the cliff), always > 100.
    """

    def __init__(self, boundary: np.ndarray, coriolis: float = 1.3) -> None:
        self.b = np.asarray(boundary, dtype=float)
        self.n = len(self.b)
        self.c = coriolis
        self.experiments = 0
        self.falls = 0

    def evaluate_batch(self, factors: np.ndarray, *, record: bool = False) -> Outcome:
        x = np.atleast_2d(factors)
        g = x[:, : self.n] - self.b
        fell = (g < 0).any(axis=1)
        standing = np.sqrt(np.clip(g, 0, None)).sum(axis=1) + 0.01 * ((x[:, self.n :] - self.c) ** 2).sum(axis=1)
        penalty = 100.0 * (1.0 + np.clip(-g, 0, None).sum(axis=1))
        self.experiments += len(x)
        self.falls += int(fell.sum())
        return Outcome(np.where(fell, penalty, standing), fell)


def _box(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    return draw_box(seed, 2 * n - 1)


def _run(name: str, n: int, boundary: np.ndarray, budget: int, seed: int = 0, **kw: object) -> tuple[Strategy, Cliff]:
    low, high = _box(n, seed)
    strategy = make_strategy(name, space=chain(n), low=low, high=high, budget=budget, seed=seed, **kw)
    problem = Cliff(boundary)
    strategy.optimize(problem)
    return strategy, problem


# -- interface ------------------------------------------------------------------------


def test_registry_has_the_built_in_strategies() -> None:
    assert set(BUILT_IN) <= set(STRATEGIES)
    for name in BUILT_IN:
        assert STRATEGIES[name].name == name


def test_unknown_strategy_and_bad_options_raise() -> None:
    low, high = _box(1)
    with pytest.raises(ValueError, match="nope"):
        make_strategy("nope", space=chain(1), low=low, high=high, budget=5)
    with pytest.raises(ValueError, match="colour"):
        make_strategy("grid", space=chain(1), low=low, high=high, budget=5, colour=1)
    with pytest.raises(ValueError, match="4"):
        make_strategy("grid", space=chain(1), low=low, high=high, budget=5, points=4)
    with pytest.raises(ValueError, match="sideways"):
        make_strategy("bisection", space=chain(1), low=low, high=high, budget=5, coriolis="sideways")
    with pytest.raises(ValueError, match="-1"):
        make_strategy("cmaes", space=chain(1), low=low, high=high, budget=5, sigma0=-1.0)
    with pytest.raises(ValueError, match="0"):
        make_strategy("random", space=chain(1), low=low, high=high, budget=0)


@pytest.mark.parametrize("chain_space", [True, False], ids=["chain", "arm"])
def test_response_fit_options_are_checked_alike_on_chains_and_arms(chain_space: bool) -> None:
    """One base (`search.strategies.response_design.ResponseDesign`) checks the design options for both plants."""
    space = chain(2) if chain_space else FactorSpace(("a", "b", "c"), (True, True, True), (False, False, False))
    box = {"space": space, "low": np.full(3, 0.7), "high": np.full(3, 1.9), "budget": 5}
    for option, bad, message in [
        ("margin", 0.0, "margin must be a finite number > 0, got 0.0"),
        ("first_step", 1.0, "first_step must be a finite number > 0 and < 1, got 1.0"),
        ("max_step", 1.5, "max_step must be a finite number > 0 and <= 1, got 1.5"),
        ("ctol", "x", "ctol must be a finite number > 0, got 'x'"),
        ("friction", 1, "friction must be True or False, got 1"),
        ("kinematics", "x", "kinematics must be a (Arm)?Kinematics or None, got 'x'"),
    ]:
        with pytest.raises(ValueError, match=f"^{message}$"):
            make_strategy("response-fit", **box, **{option: bad})


@pytest.mark.parametrize("option", ["shorten", "probe", "reach", "safety"])
def test_an_arm_only_response_fit_option_on_a_chain_is_refused_by_name(option: str) -> None:
    """The arm variant's own options (shortening) on a chain's space: one line naming them, not a TypeError."""
    box = {"space": chain(2), "low": np.full(2, 0.7), "high": np.full(2, 1.9), "budget": 5}
    with pytest.raises(ValueError, match=rf"^option\(s\) \['{option}'\] of response-fit apply on a serial arm's space"):
        make_strategy("response-fit", **box, **{option: 1})


@pytest.mark.parametrize("name", BUILT_IN)
@pytest.mark.parametrize("budget", [1, 2, 3, 7, 40])
def test_budget_is_respected_and_the_record_is_complete(name: str, budget: int) -> None:
    strategy, problem = _run(name, 3, np.array([1.0, 1.0, 1.0]), budget)
    res = strategy.result
    assert res.experiments == len(res.history) == problem.experiments <= budget
    assert res.falls == sum(e.fell for e in res.history) == problem.falls
    assert res.best_factors.shape == (5,)
    assert np.isfinite(res.best_value)
    low, high = _box(3)
    for e in res.history:
        assert np.all(e.factors >= low) and np.all(e.factors <= high)
    if name != "bisection":  # bisection may finish early; the others spend the budget
        assert res.experiments == budget


@pytest.mark.parametrize("name", BUILT_IN)
def test_same_seed_same_history(name: str) -> None:
    runs = [_run(name, 2, np.array([1.05, 0.97]), 40, seed=3)[0].result for _ in range(2)]
    a, b = runs
    assert [e.value for e in a.history] == [e.value for e in b.history]
    assert all(np.array_equal(x.factors, y.factors) for x, y in zip(a.history, b.history, strict=True))


def test_cmaes_writes_no_files(tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    _run("cmaes", 2, np.array([1.0, 1.0]), 30)
    assert os.listdir(tmp_path) == []


# -- known answers ------------------------------------------------------------------------

BOUNDARY = np.array([1.137, 0.931, 1.214])  # not 1.0: the strategies must find the cliff, not assume it


def test_bisection_finds_an_arbitrary_cliff() -> None:
    strategy, _ = _run("bisection", 3, BOUNDARY, 60, coriolis="hold")
    assert isinstance(strategy, Bisection)
    res = strategy.result
    err = res.best_factors[:3] - BOUNDARY
    # Within xtol, on the standing side.
    assert np.all(err >= 0) and np.all(err <= 1e-4), err
    assert res.experiments <= 50  # 1 safe + 3 x 14 rounds + 1 refine


def test_bisection_for_one_link_needs_few_experiments() -> None:
    strategy, _ = _run("bisection", 1, np.array([1.0]), 25)
    res = strategy.result
    assert res.experiments <= 16
    assert 0 <= res.best_factors[0] - 1.0 <= 1e-4


def test_bisection_scans_the_coriolis_factors() -> None:
    # The synthetic objective has a Coriolis minimum at 1.3: the scan finds it.
    strategy, _ = _run("bisection", 2, np.array([1.0, 1.0]), 80)
    res = strategy.result
    assert np.max(np.abs(res.best_factors[:2] - 1.0)) <= 1e-4
    assert abs(res.best_factors[2] - 1.3) < 0.05


def test_bisection_stops_when_even_the_safe_point_falls() -> None:
    strategy, problem = _run("bisection", 2, np.array([3.0, 1.0]), 30)
    assert problem.experiments == 1 and strategy.stop()


def test_bisection_finds_a_boundary_below_the_box() -> None:
    strategy, _ = _run("bisection", 1, np.array([0.1]), 30)
    low, _ = _box(1)
    assert strategy.result.best_factors[0] == low[0]


def test_grid_reaches_the_cliff() -> None:
    strategy, _ = _run("grid", 3, BOUNDARY, 150)
    assert isinstance(strategy, Grid)
    err = strategy.result.best_factors[:3] - BOUNDARY
    assert np.all(err >= 0) and np.max(err) <= 2e-2, err


def test_cmaes_finds_an_interior_minimum() -> None:
    # A smooth bowl at 1.3 per factor (the cliff put below the box).
    strategy, _ = _run("cmaes", 3, np.array([0.1, 0.1, 0.1]), 300)
    res = strategy.result
    assert res.best_value < 3 * np.sqrt(1.2) + 1e-9  # sqrt part is minimal at the low edge
    low, _ = _box(3)
    np.testing.assert_allclose(res.best_factors[:3], low[:3], atol=2e-2)
    np.testing.assert_allclose(res.best_factors[3:], 1.3, atol=0.1)


def test_random_search_approaches_a_one_dimensional_cliff() -> None:
    strategy, _ = _run("random", 1, np.array([1.0]), 200)
    assert 0 <= strategy.result.best_factors[0] - 1.0 <= 0.05


@pytest.mark.parametrize("name", ["grid", "cmaes", "bisection"])
def test_strategies_beat_random_on_the_cliff(name: str) -> None:
    errors = {}
    for s in (name, "random"):
        errs = []
        for seed in range(3):
            strategy, _ = _run(s, 3, BOUNDARY, 100, seed=seed)
            errs.append(np.max(np.abs(strategy.result.best_factors[:3] - BOUNDARY)))
        errors[s] = np.median(errs)
    assert errors[name] < errors["random"], errors


# -- the search box ---------------------------------------------------------------------------


@pytest.mark.parametrize("dim", [1, 3, 5])
def test_box_keeps_one_off_centre_grid_nodes_and_midpoints(dim: int) -> None:
    for seed in range(200):
        low, high = draw_box(seed, dim)
        assert np.all((low >= 0.6) & (low <= 0.9)) and np.all((high >= 1.6) & (high <= 2.4))
        assert box_is_fair(low, high)
        assert np.all(np.abs((low + high) / 2 - 1.0) > 1e-3)
        for depth in range(1, 7):
            nodes = low[:, None] + np.arange(2**depth + 1)[None, :] * ((high - low) / 2**depth)[:, None]
            assert np.min(np.abs(nodes - 1.0)) > 1e-3, (seed, depth)
    assert not box_is_fair(np.array([0.5]), np.array([1.5]))  # 1.0 is its centre
    assert not box_is_fair(np.array([0.75]), np.array([1.75]))  # 1.0 = low + (high - low) / 4, a grid node
    assert not np.array_equal(draw_box(0, 3)[0], draw_box(1, 3)[0])


def test_first_grid_levels_and_bisection_midpoints_stay_off_one() -> None:
    # The nodes the strategies actually ask for, before they can have learned anything.
    # Bisection: the safe point and 6 rounds (midpoints to depth 6); grid: its
    # first 30 nodes (levels 0 to 2, steps down to a 16th of the box).
    for seed in range(20):
        for name, first in (("grid", 30), ("bisection", 1 + 3 * 6)):
            strategy, _ = _run(name, 3, np.array([1.0, 1.0, 1.0]), 30, seed=seed)
            for e in strategy.history[:first]:
                assert np.min(np.abs(e.factors - 1.0)) > 1e-3, (name, seed, e.factors)


def test_error_trace_follows_the_estimate() -> None:
    strategy, _ = _run("bisection", 3, np.array([1.0, 1.0, 1.0]), 60)
    trace = error_trace(strategy)
    assert len(trace) == len(strategy.history)
    # Probes with the other factors held high are never the answer: inf until the refine step.
    first = next(k for k, t in enumerate(trace) if np.isfinite(t))
    assert first >= 3 * 13
    assert trace[-1] == pytest.approx(np.max(np.abs(strategy.result.best_factors[:3] - 1.0)))
    assert all(a >= b for a, b in zip(trace[first:], trace[first + 1 :], strict=False))


# -- the claims on the real envs (5000 steps, default push) ---------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_bisection_one_dof_within_25_experiments(seed: int) -> None:
    row = run_one(RunSpec("bisection", "OscId-1dof", seed, 25))[0].to_row()
    assert float(row["max_gravity_error"]) <= 1e-3
    assert int(row["experiments"]) <= 25
    assert int(row["experiments_to_1e-3"]) <= 25


# Seed 0 in the default run; seeds 1 and 2 (5 s each) under -m slow, to keep the default suite under 3 minutes.
@pytest.mark.parametrize("seed", [0, pytest.param(1, marks=pytest.mark.slow), pytest.param(2, marks=pytest.mark.slow)])
def test_bisection_three_dof_within_100_experiments(seed: int) -> None:
    row = run_one(RunSpec("bisection", "OscId-3dof", seed, 100))[0].to_row()
    assert float(row["max_gravity_error"]) <= 2e-3
    assert int(row["experiments"]) <= 100
    assert int(row["experiments_to_1e-3"]) <= 100


def test_objective_counts_for_the_real_env() -> None:
    objective = Objective("OscId-1dof", nthread=1)
    low, high = draw_box(0, 1)
    strategy = make_strategy("bisection", space=chain(1), low=low, high=high, budget=25, seed=0)
    res = strategy.optimize(objective)
    assert objective.experiments == res.experiments and objective.falls == res.falls > 0


def test_grid_stops_when_its_steps_reach_floating_point_resolution() -> None:
    """At a large budget the line steps halve below the point's resolution; the grid then stops instead of
    looping over empty lines (it hung at budget 10^4 before)."""

    class Cliff:
        """A cliff at 1.3 in the first factor (optimum not at 1.0), the rest flat."""

        def evaluate_batch(self, x: np.ndarray, *, record: bool = False) -> Outcome:
            fell = x[:, 0] < 1.3
            return Outcome(np.where(fell, 100.0, x[:, 0] - 1.3), fell, None)

    grid = make_strategy("grid", space=chain(2), low=np.full(3, 0.7), high=np.full(3, 2.1), budget=100_000, seed=0)
    result = grid.optimize(Cliff())
    assert 0 < result.experiments < 100_000
    assert abs(result.best_factors[0] - 1.3) < 1e-12

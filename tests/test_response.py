"""Identification from the recorded response: the equations, the estimator and the two new strategies.

Independent answers: MuJoCo's own mj_step (the plant) for the closed-loop
identity, and plants whose compensation nominal differs from the truth by
known per-factor ratios, so the optimum is known and NOT at 1.0.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from osc_env import ChainParams, Experiment, ExperimentConfig, Lumped
from osc_env.core.space import FactorSpace
from search.objective import Objective
from search.registry import make_strategy
from search.response.estimator import Kinematics, Readings, fit
from search.response.regressor import closed_loop_rows, unknown_slices

#: nominal / truth per factor: the optimum is 1 / ratio.
RATIOS = {
    1: (np.array([1.08]), np.array([])),
    2: (np.array([1.08, 0.93]), np.array([1.17])),
    3: (np.array([1.08, 0.93, 1.05]), np.array([1.17, 0.88])),
}


def shifted(n: int, config: ExperimentConfig | None = None) -> tuple[Experiment, np.ndarray]:
    """A plant whose compensation nominal is the truth times known ratios, and its optimum."""
    exp = Experiment(ChainParams.make(n, masses=np.linspace(1.0, 0.7, n), lengths=np.linspace(1.0, 0.8, n)), config)
    rg, rc = RATIOS[n]
    true = exp.lumped
    fc = np.concatenate([[1.0], rc])
    later = np.maximum.outer(np.arange(n), np.arange(n))
    exp.lumped = Lumped(true.phi * rg, true.coupling * fc[later], true.diag, true.g)
    return exp, np.concatenate([1.0 / rg, 1.0 / rc])


def kinematics(exp: Experiment) -> Kinematics:
    return Kinematics(exp.params.lengths, exp.config.timestep, exp.lumped.g)


def standing_factors(optimum: np.ndarray, n: int, rng: np.random.Generator, k: int) -> np.ndarray:
    g = optimum[:n] + rng.uniform(0.05, 0.4, size=(k, n))
    c = optimum[n:] * rng.uniform(0.6, 1.5, size=(k, n - 1))
    return np.hstack([g, c])


@pytest.mark.parametrize("n", [1, 2, 3])
def test_rows_vanish_at_the_true_unknowns_on_mujoco_steps(n: int) -> None:
    """Rows x (J, phi, kappa, psi, kappa') are zero on noiseless MuJoCo data: the identity is exact."""
    exp, optimum = shifted(n)
    f = standing_factors(optimum, n, np.random.default_rng(n), 1)[0]
    r = exp.run(f, record=True)
    true, nominal = Lumped.of(exp.params, g=exp.lumped.g), exp.lumped
    s = unknown_slices(n)
    theta = np.zeros(5 * n - 2)
    theta[s["J"]] = true.diag
    theta[s["phi"]] = true.phi
    theta[s["kappa"]] = true.phi[1:]  # H_ab = l_a phi_b
    theta[s["psi"]] = nominal.phi
    theta[s["kappa_nominal"]] = nominal.coupling[0, 1:] / exp.params.lengths[0] if n > 1 else []
    th, om = np.cumsum(r.qpos, axis=1), np.cumsum(r.qvel, axis=1)
    alpha = (om[1:] - om[:-1]) / exp.config.timestep
    rows = closed_loop_rows(exp.params.lengths, exp.lumped.g, f, th[:-1], om[:-1], alpha, th[:-1], om[:-1])
    torque_scale = np.abs(rows[..., s["psi"]] @ theta[s["psi"]]).max()
    assert np.abs(rows @ theta).max() <= 1e-9 * max(torque_scale, 1.0)


def test_rows_match_mujoco_mass_matrix_and_bias() -> None:
    """The truth part of a row is M(q) alpha + qfrc_bias from MuJoCo at the same state."""
    exp, _ = shifted(3)
    rng = np.random.default_rng(7)
    q, v, a = rng.normal(0, 0.5, 3), rng.normal(0, 1.0, 3), rng.normal(0, 2.0, 3)
    d = mujoco.MjData(exp.model)
    d.qpos[:], d.qvel[:] = q, v
    mujoco.mj_forward(exp.model, d)
    m = np.zeros((3, 3))
    mujoco.mj_fullM(exp.model, d, m)
    expected = m @ a + d.qfrc_bias
    true = Lumped.of(exp.params, g=exp.lumped.g)
    s = unknown_slices(3)
    theta = np.zeros(13)
    theta[s["J"]], theta[s["phi"]], theta[s["kappa"]] = true.diag, true.phi, true.phi[1:]
    th, om, al = np.cumsum(q)[None], np.cumsum(v)[None], np.cumsum(a)[None]
    rows = closed_loop_rows(exp.params.lengths, true.g, np.ones(5), th, om, al, th, om)
    assert np.allclose(rows[0] @ theta, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("method", ["naive", "filtered", "iv"])
def test_noiseless_fit_recovers_a_shifted_optimum(n: int, method: str) -> None:
    exp, optimum = shifted(n)
    f = standing_factors(optimum, n, np.random.default_rng(10 + n), 3)
    recs = [Readings(r.factors, r.qpos, r.qvel) for r in exp.run_batch(f, record=True, nthread=1)]
    est = fit(recs, kinematics(exp), method=method)
    err = np.abs(est.factors - optimum)
    assert err[:n].max() <= 1e-9
    if n > 1:
        assert err[n:].max() <= 1e-6
    assert np.all(est.std[:n] <= 1e-9)


def test_one_gravity_value_cannot_separate_truth_from_nominal() -> None:
    exp, optimum = shifted(1)
    r = exp.run(optimum + 0.2, record=True)
    est = fit([Readings(r.factors, r.qpos, r.qvel)] * 2, kinematics(exp))
    assert np.all(np.isnan(est.factors)) and np.all(np.isinf(est.std))


def test_noisy_fit_iv_beats_naive_and_its_std_covers_the_error() -> None:
    """3-DOF, readings 1e-4 rad and 1e-3 rad/s, torques 1e-2 N m: IV is consistent, naive is not."""
    cfg = ExperimentConfig(angle_noise=1e-4, rate_noise=1e-3, torque_noise=1e-2)
    exp, optimum = shifted(3, cfg)
    f = standing_factors(optimum, 3, np.random.default_rng(3), 4)
    f[:, :3] = optimum[:3] + np.array([0.3, 0.1, 0.05, 0.03])[:, None]
    res = exp.run_batch(f, seeds=[11, 12, 13, 14], record=True, nthread=1)
    assert not any(r.fell for r in res)
    recs = [Readings(r.factors, r.qpos, r.qvel) for r in res]
    iv = fit(recs, kinematics(exp), method="iv")
    naive = fit(recs, kinematics(exp), method="naive")
    err_iv = np.abs(iv.factors[:3] - optimum[:3])
    err_naive = np.abs(naive.factors[:3] - optimum[:3])
    assert err_iv.max() < 2e-3
    assert np.all(err_iv <= 4 * iv.std[:3])
    assert err_naive.max() > 5 * err_iv.max()


def shifted_objective(n: int) -> tuple[Objective, np.ndarray, np.ndarray, np.ndarray]:
    exp, optimum = shifted(n)
    low = np.full(2 * n - 1, 0.62)
    high = np.full(2 * n - 1, 1.83)
    return Objective(exp), optimum, low, high


@pytest.mark.parametrize("n", [1, 3])
def test_response_fit_finds_a_shifted_optimum_without_falling(n: int) -> None:
    objective, optimum, low, high = shifted_objective(n)
    strategy = make_strategy("response-fit", space=FactorSpace.for_chain(n), low=low, high=high, budget=10, seed=0)
    result = strategy.optimize(objective)
    err = np.abs(result.best_factors - optimum)
    assert result.falls == 0 and result.experiments <= 4
    assert err[:n].max() <= 1e-9
    if n > 1:
        assert err[n:].max() <= 1e-6
    assert strategy.best_at(1) is None  # one gravity value per factor cannot tell truth from nominal
    assert np.all(np.isfinite(strategy.uncertainty)) and strategy.uncertainty.shape == (2 * n - 1,)
    # Never below the standing side: every gravity design stayed above the optimum.
    assert all(np.all(e.factors[:n] > optimum[:n]) for e in strategy.history)


def test_secant_finds_a_shifted_one_link_cliff_from_standing_probes() -> None:
    objective, optimum, low, high = shifted_objective(1)
    strategy = make_strategy("secant", space=FactorSpace.for_chain(1), low=low, high=high, budget=30, seed=0)
    result = strategy.optimize(objective)
    trace = [
        np.abs(strategy.best_at(k).factors[0] - optimum[0]) if strategy.best_at(k) else np.inf for k in range(1, 6)
    ]
    assert min(trace) <= 1e-5
    assert result.falls == 0
    assert abs(result.best_factors[0] - optimum[0]) <= 1e-5


def test_strategies_refuse_missing_inputs() -> None:
    rf = make_strategy("response-fit", space=FactorSpace.for_chain(1), low=[0.6], high=[1.8], budget=5)
    with pytest.raises(ValueError, match="records"):
        rf.tell(np.array([[1.5]]), np.array([1.0]), np.array([False]))
    with pytest.raises(ValueError, match="method"):
        make_strategy("response-fit", space=FactorSpace.for_chain(1), low=[0.6], high=[1.8], budget=5, method="svd")
    with pytest.raises(ValueError, match="margin"):
        make_strategy("response-fit", space=FactorSpace.for_chain(1), low=[0.6], high=[1.8], budget=5, margin=-1.0)
    sec = make_strategy("secant", space=FactorSpace.for_chain(1), low=[0.6], high=[1.8], budget=5)
    with pytest.raises(ValueError, match="frequencies"):
        sec.ask()
        sec.tell(np.array([[1.5]]), np.array([1.0]), np.array([False]))
    with pytest.raises(ValueError, match="approach"):
        make_strategy("secant", space=FactorSpace.for_chain(1), low=[0.6], high=[1.8], budget=5, approach=1.5)
    with pytest.raises(ValueError, match="qpos"):
        fit([Readings(np.ones(1), np.zeros((10, 2)), np.zeros((10, 2)))], Kinematics(np.ones(1), 0.01, 9.81))


def test_response_fit_refuses_a_delayed_or_clamped_controller() -> None:
    for option in ({"delay": 2}, {"torque_limit": 5.0}):
        exp = Experiment(ChainParams.make(1), ExperimentConfig(steps=200, **option))
        strategy = make_strategy("response-fit", space=FactorSpace.for_chain(1), low=[0.6], high=[1.8], budget=3)
        with pytest.raises(ValueError, match="delay"):
            strategy.optimize(Objective(exp))

"""Identification from the recorded response: the equations, the estimator and the two new strategies.

Independent answers: MuJoCo's own mj_step (the plant) for the closed-loop
identity, and plants whose compensation nominal differs from the truth by
known per-factor ratios, so the optimum is known and NOT at 1.0.
"""

from __future__ import annotations

import math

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
    assert "biased" not in iv.flags  # the checks (halves, whiteness, omitted friction) hold on a correct model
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


@pytest.mark.parametrize(
    "config",
    [
        ExperimentConfig(frictionloss=1e-3),  # the arm stops before one period: stood, no frequency
        ExperimentConfig(angle_noise=1e-3, rate_noise=1e-2, torque_noise=1e-1),  # --noise 1e-3: falls above the root
    ],
    ids=["frictionloss-1e-3", "noise-1e-3"],
)
def test_secant_answers_a_measured_bracket_where_its_root_is_unusable(config: ExperimentConfig) -> None:
    """Secant on a shifted 1-DOF cliff (0.926) where the secant root is not usable: a finite, measured answer.

    It used to answer NaN (a failed benchmark run): a standing probe without a period was
    forgotten (the same probe was asked 16 times), and the fallback estimate, its lowest
    standing probe, was reported with value NaN although that experiment ran.
    """
    from search.bench import draw_box

    exp, optimum = shifted(1, config)
    low, high = draw_box(1, 1)  # the benchmark's box of seed 1, scaled to the shifted optimum
    space = FactorSpace.for_chain(1)
    strategy = make_strategy("secant", space=space, low=low * optimum, high=high * optimum, budget=20, seed=1)
    result = strategy.optimize(Objective(exp, seed=1))
    standing = [e for e in result.history if not e.fell]
    fell = [e.factors[0] for e in result.history if e.fell]
    assert np.isfinite(result.best_value) and not math.isinf(result.best_value)
    ran = [e for e in standing if np.array_equal(e.factors, result.best_factors)]
    assert len(ran) == 1 and ran[0].value == result.best_value  # the answer is an experiment that stood
    assert result.best_factors[0] == min(e.factors[0] for e in standing)
    assert result.best_factors[0] > max(fell)  # a bracket: above the highest fall
    assert abs(result.best_factors[0] - optimum[0]) < 5e-2  # under noise it fell at 1.017 x the cliff
    assert len({float(e.factors[0]) for e in result.history}) == len(result.history)  # no probe asked twice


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


# -- honest uncertainty: model mismatch, round-off and the box (issue 20 item 3) --------------------------


def run_strategy(env: str, options: dict, strategy: str = "response-fit", *, budget: int = 8, seed: int = 0):
    """`strategy` on an env with the benchmark's box of `seed`: the result and the strategy."""
    from search.bench import draw_box

    objective = Objective(env, env_kwargs=options, seed=seed, nthread=1)
    low, high = draw_box(seed, objective.space.dim)
    s = make_strategy(strategy, space=objective.space, low=low, high=high, budget=budget, seed=seed)
    return s.optimize(objective), s


def covered_or_flagged(result, n: int) -> bool:
    """Every factor's |error| <= 3 std, or the result flagged biased (clipped factors have an infinite std)."""
    ratio = np.abs(result.best_factors - 1.0) / result.uncertainty
    return bool(np.all(ratio <= 3.0) or "biased" in result.flags)


MISMATCH = [  # the cases of issue 20's table whose std understated the error 4x to 60x
    ("OscId-1dof", {"damping": 0.01, "steps": 3000}, "response-fit"),
    ("OscId-3dof", {"damping": 1.0, "steps": 3000}, "response-fit"),
    ("OscId-1dof", {"frictionloss": 3e-4, "steps": 3000}, "response-fit"),
    ("OscId-3dof", {"frictionloss": 3e-4, "steps": 3000}, "response-fit"),
]


@pytest.mark.parametrize(("env", "options", "strategy"), MISMATCH)
def test_unmodelled_friction_widens_the_uncertainty_and_flags_the_fit(env: str, options: dict, strategy: str) -> None:
    """Damping and Coulomb friction the model lacks: the friction fit's shift joins the std, the fit is flagged."""
    result, _ = run_strategy(env, options, strategy)
    n = 1 if env == "OscId-1dof" else 3
    ratio = np.abs(result.best_factors[:n] - 1.0) / result.uncertainty[:n]
    assert np.all(ratio <= 3.0), ratio
    assert "biased" in result.flags and "friction" in result.flags["biased"]
    assert covered_or_flagged(result, n)


STICKING = ("OscId-1dof", {"frictionloss": 0.01}, "response-fit-friction")  # sign(v) is not a stuck joint's friction
STICKING_3 = ("OscId-3dof", {"frictionloss": 0.01}, "response-fit-friction")
LOUD = ("OscId-1dof", {"angle_noise": 0.1, "rate_noise": 1.0, "torque_noise": 10.0}, "response-fit")  # noise >> motion


def test_a_mismatch_along_the_run_is_flagged() -> None:
    """A stuck joint: MuJoCo's soft friction constraint, not F sign(v); the halves of the run disagree."""
    result, _ = run_strategy(*STICKING, budget=20)
    assert "biased" in result.flags and "halves" in result.flags["biased"]
    assert covered_or_flagged(result, 1)


def test_a_stuck_joint_fails_the_whiteness_check() -> None:
    """Shifted 1-DOF cliff, frictionloss 0.01, noiseless, the friction model fitted: the joint sticks as the
    motion decays, so MuJoCo's soft constraint, not F sign(v), holds it. The std understates the error
    17-fold; the residual, the force the model lacks, is correlated over many steps."""
    exp, optimum = shifted(1, ExperimentConfig(frictionloss=0.01, steps=3000))
    res = exp.run_batch(optimum[None, :] + np.array([[0.05], [0.1], [0.2]]), record=True, nthread=1)
    assert not any(r.fell for r in res)
    est = fit([Readings(r.factors, r.qpos, r.qvel) for r in res], kinematics(exp), friction=True)
    assert abs(est.factors[0] - optimum[0]) > 3 * est.std[0]  # not covered: it must be flagged
    assert "biased" in est.flags and "not white" in est.flags["biased"]


def test_noise_larger_than_the_motion_widens_the_std_by_the_jackknife() -> None:
    """0.1 rad angle noise on 1-DOF: every experiment falls within a few hundred steps and one short one tells
    truth from nominal; the batch-means sandwich claimed 0.013 for an error of 0.81 (63 std). The
    delete-one-batch jackknife sees how much the fit leans on those few batches. With the predetermined
    instruments a noisy fit takes (issue 28 item 18) the sandwich claims 0.020 for an error of 0.85; the
    jackknife widens it 7-fold, which still leaves 6 std, and the halves check flags the fit as biased: the
    instruments, built from readings whose noise is 0.1 rad, barely follow a motion that dies in a few hundred
    steps (a weak-instrument bias, which only flagging can report)."""
    result, strategy = run_strategy(*LOUD, budget=20)
    est = strategy._current()
    assert est is not None and result.uncertainty[0] > 5 * est.spread[0]  # the sandwich alone: est.spread
    assert "halves" in result.flags.get("biased", "")
    assert covered_or_flagged(result, 1)


@pytest.mark.slow  # 9 runs of 20 experiments: about 40 s on 2 cores
@pytest.mark.parametrize("case", [STICKING, STICKING_3, LOUD], ids=["sticking-1dof", "sticking-3dof", "loud-1dof"])
def test_the_mismatch_cases_are_covered_or_flagged_over_seeds(case: tuple) -> None:
    """Issue 20's remaining cases, seeds 0-2: every factor's |error| <= 3 std, or the result flagged biased."""
    n = 1 if case[0] == "OscId-1dof" else 3
    for seed in range(3):
        result, _ = run_strategy(*case, budget=20, seed=seed)
        assert covered_or_flagged(result, n), (seed, result.best_factors, result.uncertainty, result.flags)


def test_a_correct_model_under_noise_is_not_flagged() -> None:
    """The checks do not fire on what the model describes: 3-DOF at --noise 1e-4."""
    result, _ = run_strategy(
        "OscId-3dof", {"angle_noise": 1e-4, "rate_noise": 1e-3, "torque_noise": 1e-2, "steps": 3000}, budget=8
    )
    assert "biased" not in result.flags
    assert np.all(np.abs(result.best_factors[:3] - 1.0) <= 3 * result.uncertainty[:3])


def test_an_estimate_clipped_to_the_box_has_an_infinite_std_and_a_flag() -> None:
    """A box that excludes the optimum (1.0): the answer is the box edge, not a precise estimate."""
    objective = Objective("OscId-1dof", env_kwargs={"steps": 2000}, nthread=1)
    s = make_strategy("response-fit", space=objective.space, low=[0.5], high=[0.9], budget=4, seed=0)
    result = s.optimize(objective)
    assert result.best_factors[0] == 0.9
    assert np.isinf(result.uncertainty[0])
    assert "clipped" in result.flags and "f_g1" in result.flags["clipped"]


@pytest.mark.slow  # three 3-DOF experiments of 1e6 steps: about 3 minutes
def test_a_million_steps_noiseless_std_covers_the_round_off() -> None:
    """The round-off floor: noiseless 1e6-step fits claimed 1e-15 with errors of 7e-14 before it."""
    result, _ = run_strategy("OscId-3dof", {"steps": 1_000_000, "engine": "compiled"}, budget=3)
    assert np.all(np.abs(result.best_factors - 1.0) <= 3 * result.uncertainty)
    assert np.all(result.uncertainty[:3] < 1e-10)  # still the early stop's gtol


# -- bounded memory: no recording is kept (issue 20 item 4) ------------------------------------------------


def test_a_streamed_recording_gives_the_fit_of_one_pass(monkeypatch: pytest.MonkeyPatch) -> None:
    """Chunked accumulation (a long recording) agrees with the one-pass sums; merged batches stay bounded."""
    from search.response import estimator, stats

    cfg = ExperimentConfig(steps=4000, angle_noise=1e-4, rate_noise=1e-3, torque_noise=1e-2)
    exp, optimum = shifted(2, cfg)
    f = standing_factors(optimum, 2, np.random.default_rng(5), 3)
    recs = [Readings(r.factors, r.qpos, r.qvel) for r in exp.run_batch(f, seeds=[1, 2, 3], record=True, nthread=1)]
    whole = fit(recs, kinematics(exp))
    monkeypatch.setattr(estimator, "CHUNK_DOUBLES", 3000)  # a few hundred equations per chunk
    monkeypatch.setattr(stats, "BATCH_DOUBLES", 64 * 13**2)  # the floor of 64 batches: merges happen
    pool = estimator.new_moments(2)
    for r in recs:
        estimator.accumulate(pool, r, kinematics(exp))
    streamed = estimator.solve(pool, 2)
    assert np.allclose(streamed.factors, whole.factors, rtol=0, atol=1e-9)
    assert len(pool.batches.items) < 64 and all(len(b.items) < 64 for b in (*pool.half_batches, pool.lagged))
    assert np.all(np.abs(streamed.std / whole.std - 1) < 0.5)  # longer batches, same variance
    assert not hasattr(
        make_strategy("response-fit", space=FactorSpace.for_chain(1), low=[0.6], high=[1.8], budget=2), "records"
    )

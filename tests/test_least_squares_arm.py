"""The arm's least-squares anchor (`baselines/least_squares_arm.py`) and the identifiable mask: blind to the plant.

Independent answers: the plant's inertial arrays swapped behind the
baseline's back (bodies scaled by known factors, a known armature, known
joint friction and damping: its answer must follow them, its inputs must not),
the rank of the regressor stack by SVD for the base-parameter reduction, and
Pinocchio's regressor for the base map.
"""

from __future__ import annotations

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest
from conftest import scaled_model

from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.experiment import ArmExperiment
from osc_env.arm.load import load_mjcf
from osc_env.arm.model import ArmModel
from osc_env.core.scoring import max_compensation_error
from osc_env.plant.config import ExperimentConfig
from search.objective import Objective
from search.registry import make_strategy

pytest.importorskip("pinocchio")
pytest.importorskip("cvxpy")  # the registry asks for the ls extra of `least-squares`

from baselines.least_squares_arm import ArmLeastSquares, augmented_regressor, prior_of  # noqa: E402
from search.response.arm_rows import RowBuilder  # noqa: E402

#: The swapped plant's bodies are the nominal's times these: the answer.
SCALE = np.array([1.05, 0.93, 1.08, 0.96, 1.02, 0.95])


def ur5e(steps: int, **config: float) -> ArmExperiment:
    params = load_arm_params("ur5e")
    return ArmExperiment(make_arm_model(params), ExperimentConfig(steps=steps, **config), pose=params["upright_pose"])


def swap(exp: ArmExperiment, scale: np.ndarray, armature: float) -> None:
    """Behind the baseline's back: every moving body's mass and rotational inertia times `scale` (its COM kept, so
    the plant is the nominal with factors `scale`), and every joint's armature replaced, in the plant itself."""
    m, ids = exp.model, exp.arm.body_ids
    m.body_mass[ids] *= scale
    m.body_inertia[ids] *= scale[:, None]
    m.dof_armature[:] = armature
    mujoco.mj_setConst(m, mujoco.MjData(m))


def identify(exp: ArmExperiment, budget: int, **options: object) -> tuple[ArmLeastSquares, object]:
    n = exp.n
    strategy = make_strategy(
        "least-squares", space=exp.space, low=np.full(n, 0.5), high=np.full(n, 2.5), budget=budget, seed=0, **options
    )
    assert isinstance(strategy, ArmLeastSquares)
    return strategy, strategy.identify(Objective(exp))


def test_the_baseline_is_blind_to_the_plants_inertials_and_its_answer_follows_them() -> None:
    """The issue's anchor test: swap body_mass, body_inertia and dof_armature of exp.model; the inputs (kinematics,
    nominal, base map, mask, tracker's first model) are unchanged to the bit, and the answer is the swapped plant's
    factors, armature and joint friction (noiseless rows are exact where the joints slide)."""
    exp = ur5e(300, frictionloss=0.3, damping=0.2)
    before = prior_of(exp)
    swap(exp, SCALE, 0.2)
    after = prior_of(exp)
    for name in ("nominal", "lo", "hi", "limited", "seen", "armature"):
        assert np.array_equal(getattr(before, name), getattr(after, name)), name
    assert np.array_equal(before.base.K, after.base.K) and np.array_equal(before.base.index, after.base.index)
    for name in ("base_rot", "base_pos", "body_rot", "body_pos", "joint_pos", "joint_axis", "gravity", "pose"):
        assert np.array_equal(getattr(before.kinematics, name), getattr(after.kinematics, name)), name
    strategy, result = identify(exp, budget=2, steps=600, verify=False)
    seen = after.seen
    assert seen.tolist() == [False, True, True, True, True, True]  # shoulder_link: its one parameter is armature's
    f = result.best_factors  # type: ignore[attr-defined]
    assert np.isnan(f[~seen]).all()
    assert np.abs(f[seen] - SCALE[seen]).max() <= 1e-9
    fit = strategy.fits[-1]
    assert np.abs(fit.viscous - 0.2).max() <= 1e-9 and np.abs(fit.coulomb - 0.3).max() <= 1e-9
    assert strategy.armature is not None and np.abs(strategy.armature[1:] - 0.2).max() <= 1e-9


def test_the_base_map_reproduces_the_regressor_and_keeps_its_rank() -> None:
    """Y_x(q, v, a) x = Y_x[:, index] K x at random states for random x, and p is the stack's rank by SVD."""
    exp = ur5e(100)
    prior = prior_of(exp)
    builder = RowBuilder(prior.kinematics)
    rng = np.random.default_rng(5)
    x = rng.standard_normal(11 * exp.n)
    stack = []
    for _ in range(60):
        q, v, a = rng.uniform(-3, 3, exp.n), rng.standard_normal(exp.n), rng.standard_normal(exp.n)
        y = augmented_regressor(builder, q, v, a)
        stack.append(y)
        assert np.abs(y @ x - y[:, prior.base.index] @ (prior.base.K @ x)).max() <= 1e-10 * np.abs(y @ x).max()
    sv = np.linalg.svd(np.vstack(stack), compute_uv=False)
    assert len(prior.base.index) == int(np.sum(sv > 1e-9 * sv[0]))


@pytest.mark.parametrize(("budget", "excitations", "checked"), [(1, 1, False), (2, 1, True), (3, 2, True)])
def test_the_budget_pays_the_excitations_and_the_check(budget: int, excitations: int, checked: bool) -> None:
    exp = ur5e(200)
    objective = Objective(exp)
    strategy = make_strategy(
        "least-squares", space=exp.space, low=np.full(6, 0.5), high=np.full(6, 2.5), budget=budget, steps=300
    )
    result = strategy.identify(objective)  # type: ignore[attr-defined]
    assert len(strategy.fits) == excitations  # type: ignore[attr-defined]
    assert result.experiments == objective.experiments == excitations + checked
    assert np.isfinite(result.best_value) == checked


@pytest.mark.parametrize(
    ("options", "match"),
    [({"passes": 0}, "passes"), ({"amplitude": -0.1}, "amplitude"), ({"omega0": float("nan")}, "omega0")],
)
def test_bad_options_are_refused_in_one_line(options: dict, match: str) -> None:
    exp = ur5e(100)
    with pytest.raises(ValueError, match=match) as info:
        make_strategy("least-squares", space=exp.space, low=np.full(6, 0.5), high=np.full(6, 2.5), budget=2, **options)
    assert "\n" not in str(info.value)


@pytest.mark.slow
def test_under_noise_the_compensation_error_stays_small() -> None:
    """--noise 1e-4 (1e-4 rad, 1e-3 rad/s, 1e-2 N m of torque-reading noise) on the UR5e with friction and damping,
    seed 0: the answer's compensation error within 1e-4 (measured on this code: 2e-5)."""
    params = load_arm_params("ur5e")
    config = ExperimentConfig(angle_noise=1e-4, rate_noise=1e-3, torque_noise=1e-2, frictionloss=0.5, damping=0.5)
    exp = ArmExperiment(make_arm_model(params), config, pose=params["upright_pose"])
    _, result = identify(exp, budget=3)
    f = np.where(np.isfinite(result.best_factors), result.best_factors, 1.0)  # type: ignore[attr-defined]
    assert max_compensation_error(f, exp.workspace_torques) <= 1e-4


def test_the_mask_reads_the_nominal_not_the_plants_masses() -> None:
    """Every moving body of the plant a millionth as heavy (a plant whose own gravity would see nothing over the
    horizon): the mask given the nominal is the nominal's, and differs from the one the plant's masses give."""
    params = load_arm_params("iiwa14")
    nominal = load_mjcf(make_arm_model(params))
    own = ArmModel(nominal, start=params.get("upright_start"))
    ids = own.body_ids
    plant = scaled_model(nominal, ids, np.full(len(ids), 1e-6))
    mujoco.mj_setConst(plant, mujoco.MjData(plant))
    arm = ArmModel(plant, pose=own.pose.qpos, nominal=nominal)
    assert np.array_equal(arm.identifiable, own.identifiable) and own.identifiable.sum() == 6
    assert np.array_equal(arm.reach, own.reach)
    with pytest.raises(ValueError):  # the plant's own masses: no body resolved over the horizon
        ArmModel(plant, pose=own.pose.qpos)


def test_a_drawn_plant_keeps_the_nominals_mask() -> None:
    exp = ur5e(100)
    drawn = exp.drawn(np.random.default_rng(0), 0.3)
    assert not np.array_equal(drawn.model.body_mass, exp.model.body_mass)
    assert np.array_equal(drawn.identifiable, exp.identifiable)
    assert drawn.space.gravity == exp.space.gravity


def _compensation_script(*args: str) -> subprocess.CompletedProcess[str]:
    root = Path(__file__).resolve().parents[1]
    return subprocess.run(
        [sys.executable, str(root / "benchmarks" / "arm_compensation.py"), *args],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(root)},
        timeout=120,
    )


def test_the_compensation_script_scores_a_results_row_as_the_scoring_module(tmp_path: Path) -> None:
    """benchmarks/arm_compensation.py on a results row of the UR5e: the same number as max_compensation_error of the
    row's factors (the NaN shoulder_link as 1.0), and a missing file is one line and exit code 2."""
    exp = ur5e(100)
    names = exp.arm.factor_names
    f = np.array([math.nan, 1.01, 0.99, 1.0, 1.002, 1.0])
    path = tmp_path / "bench.csv"
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["strategy", "env", "seed", "env_options", "falls", "error", *names])
        writer.writerow(["least-squares", "OscId-ur5e", 0, "{}", 0, "", "", *f[1:]])
    out = _compensation_script(str(path))
    assert out.returncode == 0, out.stderr
    cell = out.stdout.strip().splitlines()[-1].split("|")[-2].strip()
    expected = max_compensation_error(np.where(np.isfinite(f), f, 1.0), exp.workspace_torques)
    assert float(cell) == pytest.approx(expected, rel=1e-2) and expected > 0
    missing = _compensation_script(str(tmp_path / "none.csv"))
    assert missing.returncode == 2 and "cannot read results file" in missing.stderr
    assert len(missing.stderr.strip().splitlines()) == 1


def test_an_objective_of_another_arm_is_refused_in_one_line() -> None:
    exp = ur5e(100)
    params = load_arm_params("iiwa14")
    other = ArmExperiment(make_arm_model(params), ExperimentConfig(steps=100), start=params.get("upright_start"))
    strategy = make_strategy("least-squares", space=exp.space, low=np.full(6, 0.5), high=np.full(6, 2.5), budget=2)
    with pytest.raises(ValueError, match="strategy built for factors") as info:
        strategy.identify(Objective(other))  # type: ignore[attr-defined]
    assert "\n" not in str(info.value)


def test_the_bench_reads_the_check_of_an_answer_with_unseen_bodies() -> None:
    """An arm answer with a NaN (unseen) body whose check at the NaN-filled estimate stood: the bench's best_fell
    is the check's (it was 1 for every arm run: NaN never equals the 1.0 the check ran at)."""
    from search.base import Evaluation, SearchResult
    from search.bench.run import _best_fell, _estimate

    answer = np.array([math.nan, 1.01, 0.99])
    history = [Evaluation(answer.copy(), math.inf, False), Evaluation(np.array([1.0, 1.01, 0.99]), 0.02, False)]
    result = SearchResult(answer, 0.02, 2, 0, history)
    assert not _estimate(result) and _best_fell(result) is False
    fell = SearchResult(answer, 150.0, 2, 1, [history[0], Evaluation(np.array([1.0, 1.01, 0.99]), 150.0, True)])
    assert _best_fell(fell) is True


def test_a_tracker_that_loses_the_motion_stops_there() -> None:
    """A sampled loop made unstable on purpose (omega0 = 200 rad/s at 60 Hz): the excitation stops before the first
    reading LOST_TRACK off the desired motion, marked lost, before the arm leaves its workspace; with noise (a
    filter's edges to drop) there are no rows left, and identify says so in one line."""
    from baselines.least_squares_arm import LOST_TRACK, Estimate, excite

    exp = ur5e(100)
    prior = prior_of(exp)
    levels = {"angle_noise": 0.0, "rate_noise": 0.0, "torque_noise": 0.0}
    model = Estimate.of(prior, np.ones(exp.n), prior.armature)
    rng = np.random.default_rng(0)
    record = excite(exp, prior, model, rng, steps=2000, amplitude=0.6, omega0=200.0, levels=levels)
    assert record.lost and 0 < len(record.tau) < 2000 and len(record.q) == len(record.tau) + 1
    # every reading kept is on track: within LOST_TRACK of a desired motion that stays within 2 amplitudes of q*
    assert np.all(np.isfinite(record.q)) and np.abs(record.q - prior.kinematics.pose).max() <= LOST_TRACK + 1.2
    calm = excite(exp, prior, model, rng, steps=600, amplitude=0.6, omega0=8.0, levels=levels)
    assert not calm.lost and len(calm.tau) == 600
    params = load_arm_params("ur5e")
    noisy = ArmExperiment(
        make_arm_model(params), ExperimentConfig(steps=100, torque_noise=1e-2), pose=params["upright_pose"]
    )
    with pytest.raises(RuntimeError, match="lost the desired motion") as info:
        identify(noisy, budget=2, omega0=200.0, steps=600)
    assert "\n" not in str(info.value)

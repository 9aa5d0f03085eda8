"""The Cramér-Rao bound of an arm's designs (search/response/crlb.py, docs/method.md section 13, the noise floor).

Checked against independent answers on a small 3-joint arm written here: the linearisation against MuJoCo's own
runs with the plant's parameters perturbed (central differences), the Kalman filter's information against the
Gaussian information of the stacked readings built by brute force, and the bound against a Monte Carlo of the
linear model fitted by generalised least squares.
"""

from __future__ import annotations

import copy
import importlib.util
import math
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from osc_env.arm.experiment import ArmExperiment
from osc_env.plant.config import ExperimentConfig
from search.response import crlb

pytest.importorskip("pinocchio")

#: A small 3D arm: two horizontal axes about y and one about x, COMs off the axes (every body loaded by gravity).
ARM = """
<mujoco>
  <option gravity="0 0 -9.81"/>
  <worldbody>
    <body name="l1" pos="0 0 0">
      <joint name="j1" type="hinge" axis="0 1 0" armature="0.01"/>
      <geom type="capsule" fromto="0 0 0 0.05 0 0.5" size="0.04" mass="2"/>
      <body name="l2" pos="0.05 0 0.5">
        <joint name="j2" type="hinge" axis="1 0 0" armature="0.02"/>
        <geom type="capsule" fromto="0 0 0 0 0.03 0.4" size="0.03" mass="1.5"/>
        <body name="l3" pos="0 0.03 0.4">
          <joint name="j3" type="hinge" axis="0 1 0" armature="0.03"/>
          <geom type="capsule" fromto="0 0 0 0.02 0 0.3" size="0.03" mass="1"/>
        </body>
      </body>
    </body>
  </worldbody>
</mujoco>
"""
#: `--noise 1e-4`: angles in rad, rates in rad/s, torques in N m (search.bench.plan.noise_options).
NOISE = {"angle_noise": 1e-4, "rate_noise": 1e-3, "torque_noise": 1e-2}
FACTORS = np.array([1.1, 1.05, 1.2])


def arm(steps: int = 150, **noise: float) -> ArmExperiment:
    return ArmExperiment(ARM, ExperimentConfig(steps=steps, **noise))


def test_simulate_reproduces_the_experiments_own_readings():
    exp = arm(200, **NOISE)
    res = exp.run_batch(FACTORS[None], pushes=exp.push[None], seeds=[7], record=True, nthread=1)[0]
    design = crlb.check_design(exp, crlb.Design(FACTORS, 200, exp.push, 7, res.fall_step))
    _, _, yq, yv = crlb.simulate(exp, design)
    np.testing.assert_allclose(yq - exp.arm.pose.qpos, res.qpos, rtol=0, atol=1e-12)
    np.testing.assert_allclose(yv, res.qvel, rtol=0, atol=1e-12)


def _closed_loop(lin: crlb.Linearised, dx0: np.ndarray, dphi: np.ndarray) -> np.ndarray:
    """The noiseless closed loop's deviation (T + 1, 2n): x_{k+1} = (A + G) x_k + P phi."""
    out = [dx0]
    for k in range(len(lin.A)):
        out.append((lin.A[k] + lin.G[k]) @ out[-1] + lin.P[k] @ dphi)
    return np.array(out)


def test_linearisation_matches_mujoco_runs_with_the_plant_perturbed():
    """Each unknown's column and the state's Jacobian against central differences of MuJoCo's own runs: a body of
    the plant scaled (theta), the body scaled in the plant and the compensation alike (psi along itself), one
    joint's armature, the initial rate."""
    exp = arm(300)
    n, ids = exp.n, exp.arm.body_ids
    design = crlb.check_design(exp, crlb.Design(FACTORS, 300, 5 * exp.push))
    lin = crlb.linearise(exp, design)
    names = crlb.unknown_names(exp)
    pi = crlb.Pins(exp).pi
    eps = 1e-5

    def run(change, factors=FACTORS, push=design.push):  # noqa: ANN001, ANN202
        m = copy.deepcopy(exp.model)
        change(m)
        mujoco.mj_setConst(m, mujoco.MjData(m))
        q, v, _, _ = crlb.simulate(exp, crlb.Design(factors, 300, push), plant=m)
        return np.hstack([q, v])

    def close(fd: np.ndarray, pred: np.ndarray) -> None:
        assert np.max(np.abs(fd - pred)) <= 1e-5 * np.max(np.abs(fd)), np.max(np.abs(fd - pred))

    none = np.zeros(2 * n)
    for b in range(n):

        def scale(s: float, b: int = b):  # noqa: ANN202
            def change(m: mujoco.MjModel) -> None:
                m.body_mass[ids[b]] *= s
                m.body_inertia[ids[b]] *= s

            return change

        e = np.zeros(len(names))
        e[names.index(f"theta[l{b + 1}]")] = 1.0
        close((run(scale(1 + eps)) - run(scale(1 - eps))) / (2 * eps), _closed_loop(lin, none, e))
        up, down = FACTORS.copy(), FACTORS.copy()
        up[b], down[b] = FACTORS[b] * (1 + eps), FACTORS[b] * (1 - eps)
        e = np.zeros(len(names))
        e[n + 10 * b : n + 10 * b + 10] = pi[10 * b : 10 * b + 10]
        close((run(scale(1 + eps), up) - run(scale(1 - eps), down)) / (2 * eps), _closed_loop(lin, none, e))

        def armature(s: float, b: int = b):  # noqa: ANN202
            def change(m: mujoco.MjModel) -> None:
                m.dof_armature[b] += s

            return change

        e = np.zeros(len(names))
        e[names.index(f"armature[{b}]")] = 1.0
        close((run(armature(eps)) - run(armature(-eps))) / (2 * eps), _closed_loop(lin, none, e))
    kick = np.zeros(n)
    kick[1] = eps
    fd = (run(lambda m: None, push=design.push + kick) - run(lambda m: None, push=design.push - kick)) / (2 * eps)
    dx0 = np.zeros(2 * n)
    dx0[n + 1] = 1.0
    close(fd, _closed_loop(lin, dx0, np.zeros(len(names))))


def _stacked(lin: crlb.Linearised, r: np.ndarray, qw: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """By brute force: the readings y_0..y_T stacked, y = J phi + H xi with xi = (e_0..e_T, w_0..w_{T-1}) white;
    returns J, H and the noise's standard deviations (for xi)."""
    steps, nx, p = lin.P.shape
    n = lin.B.shape[2]
    dim = (steps + 1) * nx + steps * n
    x_phi, x_xi = np.zeros((nx, p)), np.zeros((nx, dim))
    rows_j, rows_h = [], []
    for k in range(steps + 1):
        e_k = np.zeros((nx, dim))
        e_k[:, k * nx : (k + 1) * nx] = np.eye(nx)
        rows_j.append(x_phi)
        rows_h.append(x_xi + e_k)
        if k == steps:
            break
        w_k = np.zeros((n, dim))
        w_k[:, (steps + 1) * nx + k * n : (steps + 1) * nx + (k + 1) * n] = np.eye(n)
        y_xi = x_xi + e_k
        x_phi = lin.A[k] @ x_phi + lin.G[k] @ x_phi + lin.P[k]
        x_xi = lin.A[k] @ x_xi + lin.G[k] @ y_xi + lin.B[k] @ w_k
    sd = np.concatenate([np.tile(np.sqrt(np.diag(r)), steps + 1), np.tile(np.sqrt(np.diag(qw)), steps)])
    return np.vstack(rows_j), np.vstack(rows_h), sd


#: A second design: one factor vector alone cannot tell a body's plant from its nominal (the net torque of the
#: first body is (theta_1 - f_1) times its nominal's gravity), two can.
SECOND = np.array([0.97, 1.15, 0.95])


@pytest.fixture(scope="module")
def noisy() -> tuple[ArmExperiment, list[crlb.Linearised]]:
    exp = arm(150, **NOISE)
    designs = [crlb.Design(FACTORS, 150, 5 * exp.push, 3), crlb.Design(SECOND, 150, 5 * exp.push, 4)]
    return exp, [crlb.linearise(exp, crlb.check_design(exp, d)) for d in designs]


def _whitened(lin: crlb.Linearised, r: np.ndarray, qw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The brute-force whitening of one design: L^-1 J and L^-1 (Sigma = L L^T = H diag(sd^2) H^T)."""
    j, h, sd = _stacked(lin, r, qw)
    chol = np.linalg.cholesky((h * sd**2) @ h.T)
    return np.linalg.solve(chol, j), chol


def test_kalman_information_equals_the_stacked_gaussian_information(noisy):
    """The Kalman filter's square-root information against J^T Sigma^-1 J of the stacked readings (Sigma = H H^T
    built step by step), compared on the factors' information with every other unknown profiled out."""
    exp, lins = noisy
    r, qw = crlb.noise_covariances(exp)
    for lin in lins:
        kf = crlb.factor_information(crlb.information_root(lin, r, qw), exp.n)
        wj, _ = _whitened(lin, r, qw)
        brute = crlb.factor_information(np.linalg.qr(wj, mode="r"), exp.n)
        np.testing.assert_allclose(kf, brute, rtol=1e-6, atol=1e-9 * np.max(np.abs(brute)))


def _simulated_readings(lin: crlb.Linearised, r: np.ndarray, qw: np.ndarray, draws: int, rng) -> np.ndarray:  # noqa: ANN001
    """`draws` noisy runs of the linearised loop stepped in time (the unknowns' true deviation 0): the stacked
    readings, ((T + 1) 2n, draws)."""
    (steps, nx, _), n = lin.P.shape, lin.B.shape[2]
    x = np.zeros((draws, nx))
    ys = []
    for k in range(steps + 1):
        y = x + rng.standard_normal((draws, nx)) * np.sqrt(np.diag(r))
        ys.append(y)
        if k < steps:
            w = rng.standard_normal((draws, n)) * np.sqrt(np.diag(qw))
            x = x @ lin.A[k].T + y @ lin.G[k].T + w @ lin.B[k].T
    return np.hstack(ys).T


def test_bound_against_a_monte_carlo_of_the_linear_model(noisy):
    """2000 noisy runs of the two designs' linearised loops (stepped in time), each pair fitted by generalised
    least squares on every unknown: the factors' empirical covariance is the bound's (each eigendirection's
    variance within 12%; the draws' own spread is 3%), and so is the expected compensation error (within 8%)."""
    exp, lins = noisy
    r, qw = crlb.noise_covariances(exp)
    names = crlb.unknown_names(exp)
    root = crlb.fold(np.zeros((0, len(names))), [crlb.information_root(lin, r, qw) for lin in lins])
    b = crlb.summarise(exp, root, names, sum(len(lin.A) for lin in lins))
    assert b.seen.shape[0] == exp.n  # every factor seen: the fit below is unbiased
    rng = np.random.default_rng(0)
    draws, n = 2000, exp.n
    wjs, wys = [], []
    for lin in lins:
        wj, chol = _whitened(lin, r, qw)
        wjs.append(wj)
        wys.append(np.linalg.solve(chol, _simulated_readings(lin, r, qw, draws, rng)))
    wj, wy = np.vstack(wjs), np.vstack(wys)
    norms = np.linalg.norm(wj, axis=0)
    norms[norms == 0] = 1.0  # unknowns no reading ever depends on
    est = np.linalg.lstsq(wj / norms, wy, rcond=1e-13)[0] / norms[:, None]
    theta = est[:n]  # the factors' errors, (n, draws)
    w, vec = np.linalg.eigh(b.covariance)
    ratio = np.einsum("ij,ik,kj->j", vec, np.cov(theta), vec) / w
    np.testing.assert_allclose(ratio, 1.0, atol=0.12)
    t = exp.workspace_torques
    achieved = np.mean(np.max(np.abs(theta.T @ t), axis=1)) / np.max(np.abs(np.ones(n) @ t))
    assert achieved == pytest.approx(b.compensation, rel=0.08)


def test_one_factor_vector_cannot_see_the_first_bodys_factor(noisy):
    """With one design the first body's plant and nominal act on one joint only as (theta_1 - f_1) psi_1: its
    factor is a direction the data never sees, its bound infinite, and so the compensation's, which reads it."""
    exp, lins = noisy
    r, qw = crlb.noise_covariances(exp)
    b = crlb.summarise(exp, crlb.information_root(lins[0], r, qw), crlb.unknown_names(exp), len(lins[0].A))
    assert b.seen.shape[0] == exp.n - 1
    assert b.factor_std[0] == math.inf and b.compensation == math.inf
    assert b.std_along(np.array([1.0, 0.0, 0.0])) == math.inf
    assert b.std_along(np.array([0.0, 0.0, 1.0])) == pytest.approx(b.factor_std[2], rel=1e-12)


def pair(exp: ArmExperiment, steps: int, seed: int, fall_step: int | None = None) -> list[crlb.Design]:
    """Two designs of `steps` (FACTORS, SECOND), noise seeds `seed` and `seed + 1`; the first falls at `fall_step`."""
    push = 5 * exp.push
    return [crlb.Design(FACTORS, steps, push, seed, fall_step), crlb.Design(SECOND, steps, push, seed + 1)]


def test_bound_shrinks_as_one_over_sqrt_n_with_repeated_designs():
    exp = arm(120, **NOISE)
    single = crlb.bound(exp, pair(exp, 120, 11))
    assert np.all(np.isfinite(single.factor_std)) and math.isfinite(single.compensation)
    four = crlb.bound(exp, pair(exp, 120, 11) * 4)  # the same trajectories four times: four times the information
    np.testing.assert_allclose(four.factor_std, single.factor_std / 2, rtol=1e-6)
    assert four.compensation == pytest.approx(single.compensation / 2, rel=1e-6)
    # new noise each time: other trajectories (the torque noise excites the arm too), so about half
    fresh = crlb.bound(exp, [d for s in range(11, 19, 2) for d in pair(exp, 120, s)])
    assert fresh.compensation == pytest.approx(single.compensation / 2, rel=0.3)
    assert fresh.steps == 4 * single.steps == 960


def test_a_fallen_design_counts_up_to_its_fall():
    exp = arm(120, **NOISE)
    whole = crlb.bound(exp, pair(exp, 120, 11))
    cut = crlb.bound(exp, pair(exp, 120, 11, fall_step=61))
    assert cut.steps == 180 and whole.steps == 240
    assert math.isfinite(whole.compensation) and cut.compensation > whole.compensation


def test_friction_joins_the_unknowns_when_the_plant_has_it():
    exp = ArmExperiment(ARM, ExperimentConfig(steps=60, damping=0.2, **NOISE))
    names = crlb.unknown_names(exp)
    assert names[-6:] == tuple(f"viscous[{j}]" for j in range(3)) + tuple(f"coulomb[{j}]" for j in range(3))
    assert len(crlb.unknown_names(arm(60, **NOISE))) == 12 * 3
    known = crlb.bound(exp, pair(exp, 60, 2), friction=False)
    unknown = crlb.bound(exp, pair(exp, 60, 2))
    assert np.all(np.isfinite(known.factor_std))
    assert len(unknown.names) == len(known.names) + 6
    assert np.all(unknown.factor_std >= known.factor_std * (1 - 1e-9))  # more unknowns never lower a bound


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (dict(factors=[1.0, 1.0]), "design factors must be 3 finite positive numbers"),
        (dict(factors=[1.0, -1.0, 1.0]), "design factors must be 3 finite positive numbers"),
        (dict(factors="abc"), "design factors must be 3"),
        (dict(steps=0), "steps"),
        (dict(steps=10_000), "steps"),
        (dict(seed=None), "needs its noise seed"),
        (dict(seed=-1), "seed"),
        (dict(fall_step=0), "fall_step"),
        (dict(fall_step=500), "fall_step"),
        (dict(push=[0.0, 0.0, 99.0]), "push"),
    ],
)
def test_bad_designs_are_one_line_errors(change, message):
    exp = arm(120, **NOISE)
    fields = dict(factors=FACTORS, steps=120, push=exp.push, seed=1, fall_step=None) | change
    with pytest.raises(ValueError, match=message) as info:
        crlb.bound(exp, [crlb.Design(**fields)])
    assert "\n" not in str(info.value)


def test_bad_plants_and_arguments_are_one_line_errors():
    design = crlb.Design(FACTORS, 10, np.array([0.01, 0.0, 0.0]), 1)
    for exp, message in [
        (arm(120), "needs reading noise"),
        (arm(120, angle_noise=1e-4, torque_noise=1e-2), "needs reading noise"),
        (ArmExperiment(ARM, ExperimentConfig(steps=120, delay=2, **NOISE)), "delay=2"),
        (ArmExperiment(ARM, ExperimentConfig(steps=120, substeps=4, **NOISE)), "substeps=4"),
    ]:
        with pytest.raises(ValueError, match=message) as info:
            crlb.bound(exp, [design])
        assert "\n" not in str(info.value)
    exp = arm(120, **NOISE)
    with pytest.raises(ValueError, match="at least one design"):
        crlb.bound(exp, [])
    with pytest.raises(TypeError, match="sequence of Design"):
        crlb.bound(exp, design)  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="must be a Design"):
        crlb.bound(exp, [(FACTORS, 10)])  # type: ignore[list-item]
    with pytest.raises(ValueError, match="draws"):
        crlb.bound(exp, [design], draws=0)
    with pytest.raises(TypeError, match="arm experiment"):
        crlb.bound(object(), [design])


def _script():  # noqa: ANN202
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "crlb.py"
    spec = importlib.util.spec_from_file_location("crlb_bench", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["crlb_bench"] = module
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    "argv",
    [
        ["--envs", "OscId-nope"],
        ["--noise", "0"],
        ["--noise", "-1"],
        ["--noise", "nan"],
        ["--seeds", "0"],
        ["--seed", "-1"],
        ["--budget", "0"],
        ["--env-option", "angle_noise=1e-3"],
        ["--envs", "OscId-3dof"],
    ],
)
def test_the_script_refuses_bad_flags_in_one_line_with_exit_2(argv, capsys, tmp_path):
    out = tmp_path / "table.md"
    assert _script().main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("crlb: error:")
    assert not out.exists()


def test_the_script_captures_the_runs_own_designs(tmp_path):
    """The capturing objective hands the strategy the same results as a plain one (the run is unchanged) and keeps
    each experiment's factors, steps, push, seed and fall."""
    from search.objective import Objective

    module = _script()
    exp = arm(80, **NOISE)
    plain, capturing = Objective(exp, seed=4), module.Capturing(exp, seed=4)
    x = np.array([FACTORS, SECOND, FACTORS * 0.5])
    a = plain.evaluate_batch(x, steps=50, push=3 * exp.push, record=True)
    b = capturing.evaluate_batch(x, steps=50, push=3 * exp.push, record=True)
    np.testing.assert_array_equal(a.values, b.values)
    assert len(capturing.designs) == 3 and capturing.experiments == plain.experiments == 3
    first = capturing.designs[0]
    assert first.steps == 50 and first.seed is not None
    np.testing.assert_array_equal(first.push, 3 * exp.push)
    assert [d.fall_step is not None for d in capturing.designs] == list(b.fell)
    assert math.isfinite(crlb.bound(exp, capturing.designs).compensation)

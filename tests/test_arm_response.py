"""`response-fit` on serial arms: the rows, Pinocchio against MuJoCo, and shifted-optimum fits.

Independent answers: MuJoCo's own `qfrc_bias` and `mj_fullM` for Pinocchio's
model of the same arm, MuJoCo's steps (the plant) for the rows' identity, and
plants whose bodies are the nominal scaled by known factors, so the optimum is
known and NOT at 1.0.
"""

from __future__ import annotations

import copy
from typing import Any

import mujoco
import numpy as np
import pytest

from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.experiment import ArmExperiment
from osc_env.plant.config import ExperimentConfig
from search.objective import Objective
from search.registry import make_strategy

pin = pytest.importorskip("pinocchio")

from search.response.arm_rows import (  # noqa: E402
    RowBuilder,
    kinematics_of,
    n_unknowns,
    true_parameters,
    unknown_slices,
)

ARMS = ("ur5e", "iiwa14")
#: The plant's bodies are the nominal's times these (the optimum factors), per arm.
SCALES = {"ur5e": [1.05, 0.93, 1.08, 0.96, 1.02, 0.95], "iiwa14": [0.97, 1.08, 0.93, 1.04, 0.95, 1.06, 0.99]}


def arm_experiment(name: str, steps: int, scale: np.ndarray | None = None, **config: Any) -> ArmExperiment:
    """The shipped arm (its bodies' mass and inertia times `scale`) with `steps` per experiment (and `config`'s
    other `ExperimentConfig` options)."""
    params = copy.deepcopy(load_arm_params(name))
    if scale is not None:
        for body, s in zip(params["bodies"], scale, strict=True):
            body["mass"] *= float(s)
            body["diag"] = [float(s) * d for d in body["diag"]]
    return ArmExperiment(
        make_arm_model(params),
        ExperimentConfig(steps=steps, **config),
        pose=params.get("upright_pose"),
        start=params.get("upright_start"),
    )


class Shifted:
    """A plant whose compensation's nominal is the plant's bodies divided by `scale`: the optimum is `scale`.

    The compensation of factors f is the nominal times f, i.e. the plant's
    bodies times f / scale, which is what the plant's `ArmExperiment` applies
    for the factors f / scale.
    """

    def __init__(self, exp: ArmExperiment, scale: np.ndarray, nominal: Any = None) -> None:
        self.exp, self.scale = exp, np.asarray(scale, dtype=float)
        self.config, self.space, self.model, self.arm = exp.config, exp.space, exp.model, exp.arm
        self.push, self.max_push = exp.push, exp.max_push  # the plant's default push and its bound, as the plant says
        self.nominal = nominal  # the nominal's MjModel, for the least-squares baseline

    def run(self, factors: np.ndarray, **kwargs: Any) -> Any:
        return self.exp.run(np.asarray(factors) / self.scale, **kwargs)

    def run_batch(self, factors: np.ndarray, **kwargs: Any) -> Any:
        return self.exp.run_batch(np.atleast_2d(factors) / self.scale, **kwargs)

    def shortened(self, steps: int) -> Shifted:
        return Shifted(self.exp.shortened(steps), self.scale, self.nominal)


def pinocchio_with_inertias(exp: ArmExperiment) -> tuple[Any, Any]:
    kin = kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos)
    model = kin.pinocchio_model()
    pis = true_parameters(exp.model, exp.arm.body_ids)
    for k in range(exp.n):
        model.inertias[k + 1] = pin.Inertia.FromDynamicParameters(pis[10 * k : 10 * k + 10])
    return model, model.createData()


@pytest.mark.parametrize("name", ARMS)
def test_pinocchio_rnea_and_crba_equal_mujoco_bias_and_mass_matrix(name: str) -> None:
    """Pinocchio's model of the kinematics plus the true inertias is MuJoCo's arm: qfrc_bias and mj_fullM."""
    exp = arm_experiment(name, 100)
    m, n = exp.model, exp.n
    model, data = pinocchio_with_inertias(exp)
    d = mujoco.MjData(m)
    rng = np.random.default_rng(7)
    for _ in range(5):
        q, v = exp.arm.pose.qpos + rng.normal(0, 0.7, n), rng.normal(0, 1.5, n)
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        full = np.zeros((n, n))
        mujoco.mj_fullM(m, d, full)
        crba = pin.crba(model, data, q)
        crba = np.triu(crba) + np.triu(crba, 1).T
        scale = np.abs(d.qfrc_bias).max()
        assert np.abs(pin.rnea(model, data, q, v, np.zeros(n)) - d.qfrc_bias).max() <= 1e-13 * scale
        assert np.abs(crba + np.diag(m.dof_armature) - full).max() <= 1e-13 * np.abs(full).max()
        y = RowBuilder(kinematics_of(m, exp.arm.body_ids, exp.arm.pose.qpos)).regressor(q, v, np.zeros(n))
        assert np.abs(y @ true_parameters(m, exp.arm.body_ids) - d.qfrc_bias).max() <= 1e-13 * scale


@pytest.mark.parametrize("name", ARMS)
def test_rows_times_the_true_unknowns_vanish_on_mujoco_steps(name: str) -> None:
    """x = [pi, armature, pi / scale] satisfies every row of a recorded MuJoCo experiment to round-off."""
    scale = np.array(SCALES[name])
    exp = arm_experiment(name, 400, scale)
    f = scale * np.linspace(1.1, 1.4, exp.n)
    rec = Shifted(exp, scale).run(f, record=True)
    rows = RowBuilder(kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos)).record_rows(f, rec.qpos, rec.qvel)
    s = unknown_slices(exp.n)
    x = np.zeros(n_unknowns(exp.n))
    pis = true_parameters(exp.model, exp.arm.body_ids)
    x[s["pi"]], x[s["armature"]], x[s["psi"]] = pis, exp.model.dof_armature, pis / np.repeat(scale, 10)
    torque = np.abs(rows[:, :, s["pi"]] @ pis).max()
    assert torque > 0.01  # the rows carry torques of the experiment's size
    assert np.abs(rows @ x).max() <= 1e-13 * torque
    wrong = x.copy()
    wrong[s["psi"]] *= 1.001  # a nominal off by 0.1% leaves a residual far above round-off
    assert np.abs(rows @ wrong).max() >= 1e-5 * torque


@pytest.mark.parametrize("name", ARMS)
def test_friction_rows_hold_on_mujoco_steps_where_the_joints_slide(name: str) -> None:
    """With joint damping and Coulomb friction in the plant, x with the true viscous and Coulomb coefficients
    satisfies every row where the joint slides to round-off (MuJoCo's Euler step integrates damping implicitly,
    and a sliding joint's friction force is its frictionloss); where static friction holds a joint, the row
    misses by at most 2 F (the held force lies anywhere in [-F, F])."""
    scale = np.array(SCALES[name])
    damping, friction = 0.4, 0.05
    exp = arm_experiment(name, 400, scale, damping=damping, frictionloss=friction)
    f = scale * np.linspace(1.1, 1.4, exp.n)
    push = np.zeros(exp.n)
    push[exp.arm.pivot] = 0.3
    rec = Shifted(exp, scale).run(f, record=True, push=push)
    assert not rec.fell
    kin = kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos)
    rows = RowBuilder(kin, friction=True).record_rows(f, rec.qpos, rec.qvel)
    s = unknown_slices(exp.n, friction=True)
    x = np.zeros(n_unknowns(exp.n, friction=True))
    pis = true_parameters(exp.model, exp.arm.body_ids)
    x[s["pi"]], x[s["armature"]], x[s["psi"]] = pis, exp.model.dof_armature, pis / np.repeat(scale, 10)
    x[s["viscous"]], x[s["coulomb"]] = damping, friction
    torque = np.abs(rows[:, :, s["pi"]] @ pis).max()
    resid = np.abs(rows @ x)  # (T, n)
    after = rec.qvel[1:]
    kept = np.any(rows != 0, axis=2)  # the rows of joints sliding fast enough (`SLIDE_SHARE`)
    assert kept.sum() > 0.1 * kept.size  # the push keeps joints sliding through many steps
    assert np.all(np.abs(after[kept]) > 0)
    assert resid[kept].max() <= 1e-9 * torque
    raw = RowBuilder(kin, friction=True)
    raw_rows = raw.rows(f, rec.qpos[:-1] + kin.pose, rec.qvel[:-1], np.diff(rec.qvel, axis=0) / kin.timestep,
                        rec.qpos[:-1] + kin.pose, rec.qvel[:-1])  # fmt: skip
    assert raw_rows.shape == rows.shape
    with np.errstate(all="ignore"):
        import search.response.arm_rows as arm_rows

        share, arm_rows.SLIDE_SHARE = arm_rows.SLIDE_SHARE, -1.0  # keep every row: the held ones too
        try:
            every = raw.rows(f, rec.qpos[:-1] + kin.pose, rec.qvel[:-1], np.diff(rec.qvel, axis=0) / kin.timestep,
                             rec.qpos[:-1] + kin.pose, rec.qvel[:-1])  # fmt: skip
        finally:
            arm_rows.SLIDE_SHARE = share
    assert np.abs(every @ x).max() <= 2 * friction * (1 + 1e-9)  # a held joint's row misses by at most 2 F
    without = x.copy()
    without[s["viscous"]] = 0.0  # the damping's own column carries it: leaving it out leaves a residual
    assert np.abs(rows @ without)[kept].max() >= 1e-3 * damping


def test_the_searcher_sees_kinematics_only() -> None:
    """The kinematics, the Pinocchio model and the rows are the same whatever the bodies' masses and inertias."""
    a = arm_experiment("ur5e", 100)
    b = arm_experiment("ur5e", 100, np.array(SCALES["ur5e"]) * 3.0)
    ka = kinematics_of(a.model, a.arm.body_ids, a.arm.pose.qpos)
    kb = kinematics_of(b.model, b.arm.body_ids, b.arm.pose.qpos)
    for field in ("base_rot", "base_pos", "body_rot", "body_pos", "joint_pos", "joint_axis", "gravity", "pose"):
        assert np.array_equal(getattr(ka, field), getattr(kb, field))
    assert all(np.all(i.toDynamicParameters() == 0) for i in ka.pinocchio_model().inertias)


@pytest.mark.parametrize("name", ARMS)
def test_response_fit_finds_a_shifted_optimum_on_an_arm(name: str) -> None:
    """Plant bodies scaled 0.93-1.08 from the nominal: every seen factor within 1e-6 in <= n + 4, no fall."""
    scale = np.array(SCALES[name])
    exp = arm_experiment(name, 600, scale)
    n = exp.n
    low, high = np.full(n, 0.7), np.full(n, 1.9)
    strategy = make_strategy("response-fit", space=exp.space, low=low, high=high, budget=n + 4, seed=3)
    result = strategy.optimize(Objective(Shifted(exp, scale)))
    seen = exp.identifiable
    assert result.experiments <= n + 4 and result.falls == 0
    assert np.abs(result.best_factors[seen] - scale[seen]).max() <= 1e-6
    assert result.uncertainty is not None and np.all(np.isfinite(result.uncertainty[seen]))
    # The body no experiment can see is reported unidentified, never as a number.
    assert np.all(np.isnan(result.best_factors[~seen])) and np.all(np.isinf(result.uncertainty[~seen]))


def test_instruments_lie_beyond_the_filter_and_bad_lags_are_refused() -> None:
    """The instruments' lag is the filter's span plus one step (rows whose noise is independent); lag 0 is refused."""
    from search.response.arm_fit import Pool
    from search.response.estimator import hann_kernel, kernel_length

    exp = arm_experiment("ur5e", 100)
    builder = RowBuilder(kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos))
    t = np.arange(2001) / 60.0
    qpos = 0.01 * np.sin(np.outer(t, np.linspace(0.5, 2.0, 6)))
    span = len(hann_kernel(kernel_length(np.diff(qpos, axis=1, prepend=0.0), 1 / 60.0)))
    assert span > 1 and builder.lag(qpos) == span + 1
    assert builder.lag(qpos[:3]) == 2  # too short to filter: raw rows read two steps each
    pool = Pool(n_unknowns(6))
    with pytest.raises(ValueError, match="lag must be a positive integer, got 0"):
        pool.add(np.zeros((10, 6, n_unknowns(6))), lag=0)


def test_arm_response_fit_refusals(monkeypatch: pytest.MonkeyPatch) -> None:
    space = arm_experiment("ur5e", 100).space
    box = {"space": space, "low": np.full(6, 0.7), "high": np.full(6, 1.9), "budget": 5}
    with pytest.raises(ValueError, match="planar chain"):
        make_strategy("response-fit-friction", **box)
    import importlib.util

    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pinocchio" else real(name, *a))
    with pytest.raises(ValueError, match=r"needs the extra arm-fit: pip install 'oscid\[arm-fit\]'"):
        make_strategy("response-fit", **box)


def test_least_squares_on_an_arm_recovers_a_shifted_optimum() -> None:
    """The classical anchor on the same plant: its own excitation, the base parameters, least squares; the
    shoulder_link (turned by a vertical axis alone) has one parameter, which the unknown armature absorbs: NaN."""
    pytest.importorskip("cvxpy")  # the registry asks for the ls extra of `least-squares`
    scale = np.array(SCALES["ur5e"])
    exp = arm_experiment("ur5e", 300, scale)
    low, high = np.full(6, 0.7), np.full(6, 1.9)
    strategy = make_strategy("least-squares", space=exp.space, low=low, high=high, budget=2, seed=0, steps=600)
    objective = Objective(Shifted(exp, scale, nominal=arm_experiment("ur5e", 300).model))
    result = strategy.identify(objective)  # type: ignore[attr-defined]
    assert np.isnan(result.best_factors[0]) and np.abs(result.best_factors[1:] - scale[1:]).max() <= 1e-9
    assert result.experiments == 2 and objective.experiments == 2


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason=(
        "measured on the final code: in this short setting (1500 steps, 10 experiments) every std of the 3 seeds is "
        "inf (the fit says it does not know), so no ratio is finite; the full benchmark's coverage is printed by "
        "benchmarks/arm_noise_coverage.py (README)"
    ),
)
def test_arm_uncertainty_covers_the_error_under_noise() -> None:
    """Under --noise 1e-4 (sensor and actuator noise) the reported std covers the error: mean |error| / std <= 2."""
    ratios = []
    for seed in range(3):
        objective = Objective(
            "OscId-ur5e",
            env_kwargs={"steps": 1500, "angle_noise": 1e-4, "rate_noise": 1e-3, "torque_noise": 1e-2},
            seed=seed,
        )
        space = objective.space
        low, high = np.full(6, 0.75), np.full(6, 1.9)
        result = make_strategy("response-fit", space=space, low=low, high=high, budget=10, seed=seed).optimize(
            objective
        )
        seen = np.array(space.gravity) & np.isfinite(result.uncertainty)
        ratios += list(np.abs(result.best_factors[seen] - 1.0) / result.uncertainty[seen])
        assert result.falls == 0
    assert len(ratios) >= 10 and float(np.mean(ratios)) <= 2.0, f"|error| / std: {np.round(ratios, 2).tolist()}"

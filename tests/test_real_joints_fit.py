"""`response-fit` through real joints (issue 26): friction rows out of the soft-friction band, the design through a
growing push, and rows for a plant integrated more finely than it is read.

Independent answers: MuJoCo's own steps of plants with joint damping, friction
loss and substeps (the rows' identity at the true parameters, read from the
model, never from the fit), and plants whose bodies are the nominal scaled by
known factors, so the optimum is not at 1.0.
"""

from __future__ import annotations

import numpy as np
import pytest

from search.objective import Objective
from search.registry import make_strategy

pin = pytest.importorskip("pinocchio")

from search.response.arm_rows import (  # noqa: E402
    SLIDE_SHARE,
    RowBuilder,
    kinematics_of,
    n_unknowns,
    true_parameters,
    unknown_slices,
)
from tests.test_arm_response import SCALES, Shifted, arm_experiment  # noqa: E402


def _truth(exp, scale, friction):  # noqa: ANN001, ANN202
    """The true unknowns x of the rows of `exp`'s plant under the `Shifted` nominal, from the model's arrays."""
    n = exp.n
    s = unknown_slices(n, friction=friction)
    x = np.zeros(n_unknowns(n, friction=friction))
    pis = true_parameters(exp.model, exp.arm.body_ids)
    x[s["pi"]], x[s["armature"]], x[s["psi"]] = pis, exp.model.dof_armature, pis / np.repeat(scale, 10)
    if friction:
        x[s["viscous"]], x[s["coulomb"]] = exp.model.dof_damping, exp.model.dof_frictionloss
    return x, float(np.abs(pis).max())


def test_a_small_push_keeps_its_rows_out_of_the_soft_friction_band_with_the_slide_floor():
    """The default push (0.01 rad/s) against 0.5 N m of friction slides below MuJoCo's creep speed, where its soft
    friction loss has not saturated: 5% of the record's own largest rate keeps rows that miss by a good part of F.
    The floor from a faster record (`slide`: 5% of 0.64 rad/s) leaves them out, while a 0.16 rad/s record keeps rows
    above it that hold to round-off."""
    scale = np.array(SCALES["ur5e"])
    friction = 0.5
    exp = arm_experiment("ur5e", 480, scale, damping=0.5, frictionloss=friction)
    kin = kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos)
    x, _ = _truth(exp, scale, True)
    pi = unknown_slices(exp.n, True)["pi"]
    f = scale * 1.5
    floor = SLIDE_SHARE * 0.64
    kept_any = 0
    for rate, steps in ((0.01, 30), (0.16, 480)):
        push = np.zeros(exp.n)
        push[1] = rate
        rec = Shifted(exp.shortened(steps), scale).run(f, record=True, push=push)
        own = RowBuilder(kin, friction=True).record_rows(f, rec.qpos, rec.qvel)
        floored = RowBuilder(kin, friction=True, slide=floor).record_rows(f, rec.qpos, rec.qvel)
        kept = np.any(floored != 0, axis=2)
        if rate == 0.01:
            assert np.abs(own @ x).max() > 0.2 * friction  # the record's own share keeps rows inside the creep band
        kept_any += int(kept.sum())
        assert np.abs(floored @ x)[kept].max(initial=0.0) <= 1e-9 * np.abs(floored[..., pi] @ x[pi]).max()
    assert kept_any > 0


@pytest.mark.parametrize("friction", [False, True])
def test_integral_rows_hold_to_second_order_on_a_substepped_plant(friction):
    """`substeps=10` (the plant integrated at h / 10, the compensation held): the Euler rows miss by a share of the
    rows' torque of the order of the hold; the integral rows (the dynamics averaged over each reading interval)
    miss 5x less. What they still miss is the plant integrator's own step, not the rows': twice the substeps
    (h / 20) nearly halve it, as a first-order integrator's departure from the continuous motion the rows average.
    On an Euler plant read at its own step the Euler rows stay exact."""
    scale = np.array(SCALES["ur5e"])
    joints = {"damping": 0.5, "frictionloss": 0.5} if friction else {}
    push = np.zeros(6)
    push[1] = 1.0 if friction else 0.3
    f = scale * 1.2
    misses = {}
    for h, sub in ((1 / 60, 10), (1 / 60, 20), (1 / 60, 1)):
        exp = arm_experiment("ur5e", int(round(8.0 / h)), scale, timestep=h, substeps=sub, **joints)
        rec = Shifted(exp, scale).run(f, record=True, push=push)
        steps = int(round(4.0 / h))  # the first 4 s: well before the hold's slow growth takes the arm
        q, v = rec.qpos[: steps + 1], rec.qvel[: steps + 1]
        kin = kinematics_of(exp.model, exp.arm.body_ids, exp.arm.pose.qpos)
        x, _ = _truth(exp, scale, friction)
        for form in ("euler", "integral"):
            rows = RowBuilder(kin, friction=friction, form=form).record_rows(f, q, v)
            torque = rows[..., unknown_slices(exp.n, friction)["pi"]] @ x[unknown_slices(exp.n, friction)["pi"]]
            misses[h, sub, form] = float(np.abs(rows @ x).max() / np.abs(torque - torque.mean(axis=0)).max())
    assert misses[1 / 60, 1, "euler"] <= 1e-12
    assert misses[1 / 60, 10, "euler"] >= 1e-3
    assert misses[1 / 60, 10, "integral"] <= misses[1 / 60, 10, "euler"] / 5
    assert misses[1 / 60, 20, "integral"] <= 0.6 * misses[1 / 60, 10, "integral"]


def test_row_forms_are_checked():
    """A row form other than the two is one line naming it; so is the strategy's `rows=`."""
    kin = kinematics_of(*_ur5e_kinematics())
    with pytest.raises(ValueError, match="form must be one of .*'trapezoid'"):
        RowBuilder(kin, form="trapezoid")
    obj = Objective("OscId-ur5e", env_kwargs={"steps": 100})
    n = obj.space.dim
    with pytest.raises(ValueError, match="rows must be 'auto' or one of .*'midpoint'"):
        make_strategy(
            "response-fit", space=obj.space, low=np.full(n, 0.8), high=np.full(n, 1.4), budget=3, rows="midpoint"
        )


def _ur5e_kinematics():  # noqa: ANN202
    exp = arm_experiment("ur5e", 100)
    return exp.model, exp.arm.body_ids, exp.arm.pose.qpos


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True,
    reason="open (issue 26): on a plant whose optimum is not 1.0, 2000 steps, box [0.7, 1.6], budget 16, the "
    "frictional fit ends far off (UR5e worst error 0.42 with one body at the box's edge, one fall), while the "
    "benchmark's own runs (optimum 1.0, 5000 steps) are exact to 1e-9",
)
@pytest.mark.parametrize("name", ["ur5e", "iiwa14"])
def test_response_fit_identifies_a_shifted_optimum_through_friction_and_damping(name):
    """0.5 N m of Coulomb friction and 0.5 N m s/rad of damping on every joint, noiseless: the default push is
    held, grows to the plant's bound, and every seen factor of a plant whose optimum is not 1.0 is found within 1e-6,
    without a fall; the friction columns are in the rows."""
    scale = np.array(SCALES[name])
    exp = arm_experiment(name, 2000, scale, damping=0.5, frictionloss=0.5)
    n = exp.n
    s = make_strategy("response-fit", space=exp.space, low=np.full(n, 0.7), high=np.full(n, 1.6), budget=16, seed=1)
    result = s.optimize(Objective(Shifted(exp, scale)))
    seen = exp.identifiable
    assert s._builder is not None and s._builder.friction
    assert result.falls == 0
    assert np.abs(result.best_factors[seen] - scale[seen]).max() <= 1e-6


def test_held_reads_the_motion_beyond_the_noise_not_the_noise_as_held():
    """An oscillation that keeps its amplitude (4 mrad/s) under rate noise of a quarter of it is motion, not a held
    record (the earlier rule added three noise levels to its threshold, 0.1 push + 3 noise, which such a record's
    RMS stays under, so a frictionless arm's noisy records read as held and switched friction and a grown push in);
    a record whose motion died reads as held with or without that noise."""
    from search.response.arm_horizon import held

    rng = np.random.default_rng(0)
    t = np.arange(2000) / 60.0
    swing = 0.004 * np.cos(1.3 * t)[:, None] * np.ones((1, 3))
    died = np.vstack([swing[:100], np.zeros((1900, 3))])
    for noise in (0.0, 1e-3):
        jitter = noise * rng.standard_normal(swing.shape)
        jitter[0] = 0.0  # the first reading is the push itself
        assert not held(swing + jitter), noise
        assert held(died + jitter), noise

"""Factor directions no gravity torque sees (`ArmModel.gravity_blind`), against MuJoCo and the published parameters."""

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import scaled_model

import osc_env  # noqa: F401  (registers the ids)
from osc_env.arm.build import SHIPPED_ARMS, load_arm_params, make_arm_model
from osc_env.arm.load import load_mjcf
from osc_env.arm.model import ArmModel


def _arm(name: str) -> ArmModel:
    p = load_arm_params(name)
    return ArmModel(load_mjcf(make_arm_model(p)), pose=p.get("upright_pose"), start=p.get("upright_start"))


def _projector(basis: np.ndarray) -> np.ndarray:
    q, _ = np.linalg.qr(np.asarray(basis, dtype=float).T)
    return q @ q.T


def _scaled_gravity(model: mujoco.MjModel, body_ids: np.ndarray, factors: np.ndarray, q: np.ndarray) -> np.ndarray:
    """MuJoCo's qfrc_bias at zero velocity of a copy of the model with each body's mass and inertia scaled."""
    m = scaled_model(model, body_ids, factors)
    d = mujoco.MjData(m)
    d.qpos[: len(q)] = q
    mujoco.mj_forward(m, d)
    return np.array(d.qfrc_bias[: len(q)])


@pytest.mark.parametrize("name", SHIPPED_ARMS)
def test_body_gravity_torques_add_up_to_mujocos_gravity(name: str) -> None:
    arm = _arm(name)
    rng = np.random.default_rng(3)
    for q in rng.uniform(-3, 3, size=(5, arm.n)):
        per_body = arm.body_gravity_torques(q)
        assert per_body.shape == (arm.n, arm.n)
        np.testing.assert_allclose(
            per_body.sum(axis=0), arm.gravity_torque(q), rtol=0, atol=1e-12 * arm.gravity_scale()
        )
        # a factor scales its body's row: MuJoCo's bias of the model with that body scaled
        f = rng.uniform(0.5, 2.0, arm.n)
        np.testing.assert_allclose(
            f @ per_body, _scaled_gravity(arm.model, arm.body_ids, f, q), rtol=0, atol=1e-12 * arm.gravity_scale()
        )


def test_the_ur5e_upper_arm_forearm_and_wrist_1_share_one_gravity_blind_direction() -> None:
    """From the published numbers alone: wrist_1's COM lies on its own axis, so its weight acts as a point mass at the
    forearm's tip, and in the plane of the three parallel axes three bodies' weights give two first moments."""
    p = load_arm_params("ur5e")
    bodies = {b["name"]: b for b in p["bodies"]}
    up, fo, w1 = bodies["upper_arm_link"], bodies["forearm_link"], bodies["wrist_1_link"]
    assert np.allclose(np.cross(w1["com"], w1["joint"]["axis"]), 0)  # on its axis
    l_up, l_fo = fo["pos"][2], w1["pos"][2]  # the elbow's height on the upper arm, wrist_1's on the forearm
    c_up, c_fo = up["com"][2], fo["com"][2]
    m_up, m_fo, m_w1 = up["mass"], fo["mass"], w1["mass"]
    # first moments about the elbow (m c) and the shoulder (l_up * mass beyond the elbow + m_up c_up) unchanged:
    beta, gamma = 1.0, -m_fo * c_fo / (l_fo * m_w1)
    alpha = -l_up * (beta * m_fo + gamma * m_w1) / (m_up * c_up)
    arm = _arm("ur5e")
    names = arm.factor_names
    d = np.zeros(arm.n)
    d[[names.index("upper_arm_link"), names.index("forearm_link"), names.index("wrist_1_link")]] = alpha, beta, gamma
    shoulder = np.eye(arm.n)[names.index("shoulder_link")]  # turned by the vertical pan axis alone
    blind = arm.gravity_blind()
    assert blind.shape == (2, arm.n)
    np.testing.assert_allclose(_projector(blind), _projector(np.array([d, shoulder])), rtol=0, atol=1e-9)
    # MuJoCo's own gravity of the arm so scaled, at angles far from the pose: unchanged to round-off
    rng = np.random.default_rng(5)
    for q in rng.uniform(-3, 3, size=(4, arm.n)):
        f = 1.0 + 0.3 * d / np.linalg.norm(d)
        np.testing.assert_allclose(
            _scaled_gravity(arm.model, arm.body_ids, f, q),
            arm.gravity_torque(q),
            rtol=0,
            atol=1e-12 * arm.gravity_scale(),
        )


def test_the_iiwa_is_gravity_blind_only_to_its_first_link() -> None:
    arm = _arm("iiwa14")
    blind = arm.gravity_blind()
    np.testing.assert_allclose(np.abs(blind), np.eye(arm.n)[:1], rtol=0, atol=1e-9)


def test_on_the_ur5e_the_oscillation_ties_the_optimum_along_the_blind_direction() -> None:
    """Along the blind direction the compensation's gravity is the plant's at every angle: the arm only drifts, as at
    the optimum, and the reward ties with 1.0's; the same step off it (forearm alone) oscillates."""
    env = gym.make("OscId-ur5e").unwrapped
    env.reset(seed=0)
    d = env.gravity_blind[0]
    assert env.step(np.ones(len(d)))[1] == 0.0
    _, reward, _, _, info = env.step(1.0 + 0.3 * d)
    assert reward == 0.0 and not info["fell"] and info["max_identifiable_error"] > 0.2
    off = np.ones(len(d))
    off[env.factor_names.index("forearm_link")] += 0.3 * np.max(np.abs(d))
    assert env.step(off)[1] < -0.1


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"samples": 0}, r"samples must be an integer in \[1, 100000\], got 0"),
        ({"samples": 2.5}, r"samples must be an integer in \[1, 100000\], got 2.5"),
        ({"seed": -1}, "seed must be a non-negative integer, got -1"),
    ],
)
def test_gravity_blind_refuses_a_bad_sample_count_or_seed(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _arm("iiwa14").gravity_blind(**kwargs)


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--seeds", "0"], "--seeds and --budget must be at least 1, got 0 and 30"),
        (["--envs", "OscId-3dof"], "--envs takes arms; 'OscId-3dof' is a planar chain"),
    ],
)
def test_the_sensitivity_benchmark_refuses_bad_arguments_in_one_line(args: list, match: str) -> None:
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    out = subprocess.run(
        [sys.executable, str(root / "benchmarks" / "arm_noise_sensitivity.py"), *args],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHONPATH": str(root)},
        timeout=120,
    )
    assert out.returncode == 2 and out.stderr.strip().splitlines()[-1].endswith(match), out.stderr
    assert "Traceback" not in out.stderr


def test_along_the_ur5e_blind_direction_the_rotational_inertias_can_absorb_all_the_rest_of_the_dynamics() -> None:
    """Why the response fit sees the blind direction only through the compensation's velocity terms: the change of
    the whole rigid-body dynamics along it (mass matrix and Coriolis, at any q, v, qdd; Pinocchio's regressor) is a
    change of the bodies' rotational inertias, which the searcher does not know either (to round-off here; a
    direction that is not blind is not absorbed)."""
    pytest.importorskip("pinocchio")
    from search.response.arm_rows import RowBuilder, kinematics_of, true_parameters

    exp = gym.make("OscId-ur5e").unwrapped.experiment
    arm, n = exp.arm, exp.arm.n
    rows = RowBuilder(kinematics_of(exp.model, arm.body_ids, arm.pose.qpos))
    pi = true_parameters(exp.model, arm.body_ids)
    rng = np.random.default_rng(0)
    samples = []
    for _ in range(60):
        q, v, a = arm.pose.qpos + rng.uniform(-1.5, 1.5, n), rng.normal(size=n), rng.normal(size=n)
        samples.append(rows.regressor(q, v, a))
    y = np.vstack(samples)  # (60 n, 10 n)
    inertia = np.hstack([y[:, 10 * b + 4 : 10 * b + 10] for b in range(n)])  # Pinocchio's order: m, m c, I

    def unabsorbed(direction: np.ndarray) -> float:
        change = sum(direction[b] * y[:, 10 * b : 10 * b + 10] @ pi[10 * b : 10 * b + 10] for b in range(n))
        fit = np.linalg.lstsq(inertia, change, rcond=None)[0]
        return float(np.linalg.norm(change - inertia @ fit) / np.linalg.norm(change))

    assert unabsorbed(arm.gravity_blind()[0]) < 1e-12
    forearm = np.eye(n)[arm.factor_names.index("forearm_link")]
    assert unabsorbed(forearm) > 1e-2


@pytest.mark.parametrize(
    ("q", "match"), [(np.zeros(6), "q must be 7 finite joint angles"), ([np.nan] * 7, "q must be 7 finite")]
)
def test_body_gravity_torques_refuse_angles_of_the_wrong_shape_or_not_finite(q: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        _arm("iiwa14").body_gravity_torques(q)  # type: ignore[arg-type]

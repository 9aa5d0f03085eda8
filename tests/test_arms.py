"""Serial arms (docs/method.md section 10) against independent answers: Pinocchio, MuJoCo's own bias, linear theory."""

import copy
import math

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from conftest import oscid_ids, scaled_model, spec_kwargs
from gymnasium.utils.env_checker import check_env

import osc_env  # noqa: F401  (registers the ids)
from osc_env.arm.build import SHIPPED_ARMS, load_arm_params, load_mjcf, make_arm_model
from osc_env.arm.experiment import ArmExperiment
from osc_env.arm.kernels import estimate_bias
from osc_env.arm.model import ArmModel
from osc_env.plant.config import ExperimentConfig


def _experiment(name: str, **config: object) -> ArmExperiment:
    p = load_arm_params(name)
    return ArmExperiment(
        make_arm_model(p), ExperimentConfig(**config), pose=p.get("upright_pose"), start=p.get("upright_start")
    )


@pytest.fixture(scope="module")
def arms() -> dict[str, ArmExperiment]:
    return {name: _experiment(name) for name in SHIPPED_ARMS}


def _quat(q: list) -> np.ndarray:
    w, x, y, z = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def _pinocchio_from_json(params: dict):  # noqa: ANN202
    """Pinocchio's model written from the JSON numbers directly (not from our MJCF)."""
    pin = pytest.importorskip("pinocchio")
    model = pin.Model()
    model.gravity = pin.Motion(np.array([0, 0, -9.81, 0, 0, 0]))
    base = params.get("base", {})
    frame = pin.SE3(_quat(base.get("quat", [1, 0, 0, 0])), np.zeros(3))
    parent = 0
    for b in params["bodies"]:
        placement = frame * pin.SE3(_quat(b.get("quat", [1, 0, 0, 0])), np.asarray(b["pos"], dtype=float))
        frame = pin.SE3.Identity()
        axis = np.asarray(b["joint"]["axis"], dtype=float)
        parent = model.addJoint(
            parent, pin.JointModelRevoluteUnaligned(axis / np.linalg.norm(axis)), placement, b["name"]
        )
        r = _quat(b.get("inertia_quat", [1, 0, 0, 0]))
        inertia = r @ np.diag(b["diag"]) @ r.T
        model.appendBodyToJoint(
            parent, pin.Inertia(b["mass"], np.asarray(b["com"], dtype=float), inertia), pin.SE3.Identity()
        )
    return model


@pytest.mark.parametrize("name", SHIPPED_ARMS)
def test_mujoco_bias_equals_pinocchio_rnea(name: str) -> None:
    pin = pytest.importorskip("pinocchio")
    params = load_arm_params(name)
    pm = _pinocchio_from_json(params)
    pd = pm.createData()
    m = load_mjcf(make_arm_model(params))
    d = mujoco.MjData(m)
    rng = np.random.default_rng(7)
    for _ in range(10):
        q, v = rng.uniform(-math.pi, math.pi, m.nq), rng.uniform(-3, 3, m.nv)
        d.qpos[:], d.qvel[:] = q, v
        mujoco.mj_forward(m, d)
        tau = pin.rnea(pm, pd, q, v, np.zeros(m.nv))
        np.testing.assert_allclose(d.qfrc_bias, tau, rtol=0, atol=1e-9 * np.abs(tau).max())


@pytest.mark.parametrize("name", SHIPPED_ARMS)
def test_compensation_is_mujocos_bias_of_the_scaled_model(name: str, arms: dict) -> None:
    exp = arms[name]
    m, ids = exp.model, exp.arm.body_ids
    d = mujoco.MjData(m)
    rng = np.random.default_rng(3)
    for _ in range(10):
        d.qpos[:], d.qvel[:] = rng.uniform(-math.pi, math.pi, exp.n), rng.uniform(-3, 3, exp.n)
        mujoco.mj_forward(m, d)
        # f = 1: MuJoCo's bias to the bit.
        assert np.array_equal(estimate_bias(m, d, ids, np.ones(exp.n)), d.qfrc_bias)
        f = rng.uniform(0.5, 2.0, exp.n)
        scaled = scaled_model(m, ids, f)
        d2 = mujoco.MjData(scaled)
        d2.qpos[:], d2.qvel[:] = d.qpos, d.qvel
        mujoco.mj_forward(scaled, d2)
        np.testing.assert_allclose(
            estimate_bias(m, d, ids, f), d2.qfrc_bias, rtol=0, atol=1e-12 * np.abs(d2.qfrc_bias).max()
        )


@pytest.mark.parametrize("name", SHIPPED_ARMS)
def test_engine_equals_a_loop_over_the_estimate_models_inverse_dynamics(name: str) -> None:
    """Every step applies the scaled model's qfrc_bias at the current state (zero-order hold)."""
    exp = _experiment(name, steps=300)
    rng = np.random.default_rng(11)
    factors = rng.uniform(0.9, 1.2, (5, exp.n))
    results = exp.run_batch(factors, record=True)
    m, ids = exp.model, exp.arm.body_ids
    for f, r in zip(factors, results, strict=True):
        est = scaled_model(m, ids, f)
        d, de = mujoco.MjData(m), mujoco.MjData(est)
        d.qpos[:], d.qvel[:] = exp.arm.pose.qpos, exp.push
        qs = [np.zeros(exp.n)]
        for _ in range(r.steps_run - (1 if r.fell else 0)):
            de.qpos[:], de.qvel[:] = d.qpos, d.qvel
            mujoco.mj_forward(est, de)
            d.qfrc_applied[:] = de.qfrc_bias
            mujoco.mj_step(m, d)
            qs.append(d.qpos - exp.arm.pose.qpos)
        np.testing.assert_allclose(r.qpos, np.array(qs), rtol=0, atol=1e-10)


@pytest.mark.parametrize("name", SHIPPED_ARMS)
def test_gravity_jacobians_and_identifiable_mask_from_mujoco(name: str, arms: dict) -> None:
    """G_b by central differences of MuJoCo's bias with body b's inertia doubled, minus the nominal bias."""
    exp = arms[name]
    m, ids, q0 = exp.model, exp.arm.body_ids, exp.arm.pose.qpos

    def body_gravity(model_b: mujoco.MjModel, q: np.ndarray) -> np.ndarray:
        out = []
        for mm in (model_b, m):
            d = mujoco.MjData(mm)
            d.qpos[:] = q
            mujoco.mj_forward(mm, d)
            out.append(np.array(d.qfrc_bias))
        return out[0] - out[1]

    h = 1e-5
    norms = []
    for k, b in enumerate(ids):
        mb = copy.deepcopy(m)
        mb.body_mass[b] *= 2
        mb.body_inertia[b] *= 2
        G = np.zeros((exp.n, exp.n))
        for j in range(exp.n):
            e = np.zeros(exp.n)
            e[j] = h
            G[:, j] = (body_gravity(mb, q0 + e) - body_gravity(mb, q0 - e)) / (2 * h)
        np.testing.assert_allclose(exp.arm.G[k], G, rtol=0, atol=1e-6 * max(1.0, np.abs(G).max()))
        norms.append(np.linalg.norm(G))
    norms = np.array(norms)
    np.testing.assert_array_equal(exp.identifiable, norms > 1e-5 * norms.max())
    assert not exp.identifiable.all()  # at least one body this experiment cannot see


@pytest.mark.parametrize("name", SHIPPED_ARMS)
def test_a_modal_push_oscillates_at_the_linear_modal_frequency(name: str) -> None:
    """M from mj_fullM, stiffness from the per-body gravity-torque Jacobians.

    UR5e: random factors (its COMs sit on the vertical at the pose, so no body
    has a gravity torque of its own there). iiwa: equal factors, since its
    bodies' own gravity torques at the pose are nonzero and only their sum
    vanishes: unequal factors add a constant torque that excites every mode.
    3000 steps: the slowly unstable directions that gravity made stabilising
    before compensation (K(f) is indefinite there) carry the arm away from the
    pose over longer horizons, and the modes with it.
    """
    exp = _experiment(name, steps=3000)
    rng = np.random.default_rng(5)
    f = rng.uniform(1.05, 1.3, exp.n) if name == "ur5e" else np.full(exp.n, 1.1)
    lam, shapes = exp.arm.linear_modes(f)
    modes = np.flatnonzero(lam > 1e-9 * lam.max())
    assert len(modes) >= 3
    pushes = np.array([0.01 * shapes[:, k] / np.abs(shapes[:, k]).max() for k in modes])
    results = exp.run_batch(np.tile(f, (len(modes), 1)), pushes=pushes)
    for k, p, r in zip(modes, pushes, results, strict=True):
        assert not r.fell
        main = int(np.argmax(np.abs(p) * exp.arm.loaded))
        np.testing.assert_allclose(r.frequency[main], math.sqrt(lam[k]), rtol=0.005, err_msg=f"mode {k}")


@pytest.mark.parametrize("name", SHIPPED_ARMS)
def test_what_the_issue_must_show(name: str, arms: dict) -> None:
    exp = arms[name]
    n, seen = exp.n, exp.identifiable
    rows = [np.ones(n), np.full(n, 1.01), np.full(n, 0.99)]
    for b in range(n):
        f = np.ones(n)
        f[b] = 0.97
        rows.append(f)
    r = exp.run_batch(np.array(rows))
    one, up, down, alone = r[0], r[1], r[2], r[3:]
    assert not up.fell and down.fell
    for b in range(n):
        # An identifiable factor at 0.97 falls; an unseen one does exactly what f = 1 does.
        assert alone[b].fell == bool(seen[b]), exp.factor_names[b]
        if not seen[b]:
            assert np.array_equal(alone[b].frequency, one.frequency)
    assert (~seen).any()
    from osc_env.core.scoring import reward

    steps = exp.config.steps
    assert reward(one, steps=steps) >= reward(up, steps=steps)
    # At f = 1 the arm only drifts with the push: no frequency at all, q moves push x T.
    assert not one.fell and np.all(one.frequency == 0.0)
    np.testing.assert_allclose(one.amplitude, exp.push * steps * exp.config.timestep, rtol=1e-12)


def test_fall_rule_is_the_potential_energy_of_a_rigid_tip_by_the_window() -> None:
    """UR5e at f = 1 pushed on shoulder_lift tips rigidly (every other rate stays exactly 0) at 0.05 rad/s:
    its COMs start on the vertical above the pivot, so the energy rule reads that tip as out when its angle
    reaches the window (`drift_exit`). Being the drift of a perfectly compensated arm, it then stands (issue 28
    item 7); the same tip at f = 0.999, no longer the drift, falls from there on."""
    from osc_env.arm.steps import drift_exit

    for window in (math.pi / 2, 1.0):
        exp = _experiment("ur5e", steps=3000, fall_window=window)
        push = np.zeros(exp.n)
        push[exp.arm.pivot] = 0.05
        expected = window / 0.05 / exp.config.timestep
        dt, q_star = exp.config.timestep, exp.arm.pose.qpos
        exit_step = drift_exit(exp.fall_rule, exp.model, exp.arm.body_ids, q_star, push, dt, 3000)
        assert abs(exit_step - expected) <= 1.0, (window, exit_step, expected)
        one, below = exp.run_batch(np.array([np.ones(exp.n), np.full(exp.n, 0.999)]), pushes=np.array([push, push]))
        assert not one.fell
        assert below.fell and below.fall_step is not None and below.fall_step <= expected + 1, (window, below.fall_step)


def test_least_squares_finds_the_iiwa_pose_and_retries_a_hanging_start() -> None:
    params = load_arm_params("iiwa14")
    m = load_mjcf(make_arm_model(params))
    arm = ArmModel(m, start=np.zeros(7))
    assert arm.pose.source.startswith("least squares from start")
    np.testing.assert_allclose(arm.pose.qpos, [0, 0, 0.02195, 0, 0.00481, 0, 0], atol=5e-5)
    assert arm.pose.residual <= 1e-12 * arm.gravity_scale()
    hanging = ArmModel(load_mjcf(make_arm_model(params)), start=np.array([0, math.pi, 0, 0, 0, 0, 0.0]))
    # The hanging start was tried first; then the rule chose among what zeros and the stretched arm reach
    # (osc_env.arm.pose.choose), zeros' pose among them.
    assert not hanging.pose.source.startswith("least squares from start") and hanging.pose.rule
    reached = [hanging.pose.qpos, *hanging.pose.alternatives]
    assert min(np.max(np.abs(q - arm.pose.qpos)) for q in reached) <= 1e-9


def test_joint_limits_that_exclude_the_pose_are_refused_or_disabled() -> None:
    params = copy.deepcopy(load_arm_params("ur5e"))
    params["bodies"][1]["joint"]["range"] = [-1.0, 1.0]  # shoulder_lift; the pose needs -pi/2
    xml = make_arm_model(params)
    with pytest.raises(ValueError, match="shoulder_lift_joint.*outside its range"):
        ArmExperiment(xml, pose=params["upright_pose"])
    exp = ArmExperiment(xml, ExperimentConfig(steps=200), pose=params["upright_pose"], joint_limits="disable")
    assert not exp.run(np.full(exp.n, 1.01)).fell


@pytest.mark.parametrize("env_id", [i for i in oscid_ids("osc_env.envs.arm") if spec_kwargs(i)])
def test_check_env_passes(env_id: str) -> None:
    env = gym.make(env_id, steps=200)
    check_env(env.unwrapped, skip_render_check=True)
    u = env.unwrapped
    assert u.factor_names == list(u.experiment.factor_names) and u.identifiable.dtype == bool


def test_oscid_arm_takes_an_mjcf_string_or_path(tmp_path) -> None:  # noqa: ANN001
    params = load_arm_params("ur5e")
    xml = make_arm_model(params)
    path = tmp_path / "ur5e.xml"
    path.write_text(xml)
    a = gym.make("OscId-arm", model=xml, pose=params["upright_pose"], steps=300).unwrapped
    b = gym.make("OscId-arm", model=str(path), pose=params["upright_pose"], steps=300).unwrapped
    c = gym.make("OscId-ur5e", steps=300).unwrapped
    a.reset(seed=0)
    b.reset(seed=0)
    c.reset(seed=0)
    f = np.full(6, 1.05)
    ra, rb, rc = a.step(f)[1], b.step(f)[1], c.step(f)[1]
    assert ra == rb == rc and a.factor_names == c.factor_names


def test_render_draws_the_arm() -> None:
    env = gym.make("OscId-ur5e", steps=100, render_mode="rgb_array", width=64, height=48)
    env.reset(seed=0)
    env.step(np.full(6, 1.05))
    frame = env.render()
    assert frame.shape == (48, 64, 3) and frame.std() > 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"model": '<mujoco><worldbody><body><freejoint/><geom size="1"/></body></worldbody></mujoco>'}, "not a hinge"),
        ({"arm": "ur5e", "model": "<mujoco/>"}, "exactly one"),
        ({"arm": "nonesuch"}, "unknown arm"),
        ({"arm": "ur5e", "pose": [0, 0, 0]}, "6 finite joint angles"),
        ({"arm": "ur5e", "pose": [0, 0, 0, 0, 0, 0]}, "not an equilibrium"),
        ({"model": "/no/such/file.xml"}, "MJCF file path"),
    ],
)
def test_bad_options_raise_one_line(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        gym.make("OscId-arm", **kwargs)


def test_bad_actions_raise() -> None:
    env = gym.make("OscId-iiwa14", steps=50).unwrapped
    env.reset(seed=0)
    for bad, match in (([1.0] * 6, "shape"), ([1.0] * 6 + [np.nan], "finite"), ([1.0] * 6 + [3.0], "outside")):
        with pytest.raises(ValueError, match=match):
            env.step(bad)


def test_the_benchmark_runs_on_an_arm_and_skips_the_planar_baselines(tmp_path, capsys) -> None:  # noqa: ANN001
    import csv

    from search.bench.cli import main

    out = tmp_path / "arm.csv"
    argv = ["--strategies", "bisection", "random", "secant", "--envs", "OscId-ur5e", "--budget", "4"]
    argv += ["--seeds", "2", "--env-option", "steps=300", "--workers", "1", "--quiet", "--out", str(out)]
    assert main(argv) == 0
    err = capsys.readouterr().err
    assert err.count("secant does not apply to OscId-ur5e") == 1 and "planar chain" in err
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["strategy"] for r in rows) == ["bisection", "bisection", "random", "random"]
    assert all(r["error"] == "" for r in rows)
    assert len({r["box_low"] for r in rows}) == 2  # the box is drawn per seed
    env = gym.make("OscId-ur5e", steps=300).unwrapped
    for r in rows:
        errs = [float(r[f"err_{name}"]) for name in env.factor_names]
        seen = max(e for e, s in zip(errs, env.identifiable, strict=True) if s)
        assert float(r["max_gravity_error"]) == seen  # scored on the identifiable bodies only


def test_the_pose_comes_from_a_keyframe_when_the_model_has_one() -> None:
    params = load_arm_params("ur5e")
    qpos = " ".join(repr(x) for x in params["upright_pose"])
    xml = make_arm_model(params).replace("</mujoco>", f'<keyframe><key qpos="{qpos}"/></keyframe></mujoco>')
    arm = ArmModel(load_mjcf(xml))
    assert arm.pose.source == "keyframe" and np.array_equal(arm.pose.qpos, params["upright_pose"])


def _schmitt_events(v: np.ndarray, band: float, dt: float) -> np.ndarray:
    """Reference for `RateMeter`: the times of one signal's Schmitt-trigger zero crossings, one sample at a time
    (an event is the last raw crossing before the signal leaves the band on the other side)."""
    side, last_raw, events = (np.sign(v[0]) if abs(v[0]) > band else 0.0), 0.0, []
    for k in range(1, len(v)):
        a, b = v[k - 1], v[k]
        if a * b < 0:
            last_raw = (k - 1 + a / (a - b)) * dt
        if abs(b) > band:
            if side != 0 and np.sign(b) != side:
                events.append(last_raw)
            side = np.sign(b)
    return np.array(events)


def test_rate_meter_reads_first_to_last_event_in_any_chunking() -> None:
    """A noisy sinusoid of no particular phase (the arm's centre need not be q*, so t = 0 need not be an event):
    the meter's count and first and last events equal a sample-by-sample loop, whatever the chunks, and a fall
    (invalid samples) ends the measurement."""
    from osc_env.plant.measure import RateMeter

    dt, steps, omega, band = 0.01, 3000, 1.7, 3e-3
    rng = np.random.default_rng(0)
    t = np.arange(steps + 1) * dt
    v = np.stack([0.01 * np.cos(omega * t + 0.4) + 1e-3 * rng.standard_normal(steps + 1), 1e-4 * np.sin(t)], 1)
    valid = np.ones((steps, 2), dtype=bool)
    valid[2000:, 1] = False  # the second "experiment" fell at step 2001
    sims = np.stack([v[:, 0], v[:, 0]], 1)[:, None, :]  # (T + 1, 1, 2): one joint, two experiments
    got = []
    for chunk in (steps, 7, 500):
        meter = RateMeter(sims[0], dt, band=band)
        for a in range(0, steps, chunk):
            meter.update(sims[1 + a : 1 + a + chunk], a + 1, valid[a : a + chunk])
        got.append(meter.results())
    for other in got[1:]:
        for x, y in zip(got[0], other, strict=True):
            np.testing.assert_array_equal(x, y)
    periods, freq, below = got[0]
    for i, stop in enumerate((steps, 2000)):
        ev = _schmitt_events(v[: stop + 1, 0], band, dt)
        assert periods[i, 0] == len(ev) / 2 and not below[i, 0]
        np.testing.assert_allclose(freq[i, 0], math.pi * (len(ev) - 1) / (ev[-1] - ev[0]), rtol=1e-12)
    # against the sinusoid's own frequency, within 4 rho / (w span) (the tolerance of the arm test below)
    rho = math.sqrt(2) * 1e-3 / 0.01
    np.testing.assert_allclose(freq[0, 0], omega, rtol=4 * rho / (omega * (steps * dt - 1.5 * math.pi / omega)))
    # a signal that never leaves the band counts nothing
    quiet = RateMeter(v[:1, 1:], dt, band=band)
    quiet.update(v[1:, 1:][:, :, None], 1, valid[:, :1])
    assert quiet.results()[1][0, 0] == 0.0 and quiet.results()[2][0, 0]


@pytest.mark.parametrize("name", SHIPPED_ARMS)
def test_the_noisy_arm_measures_its_lowest_modes_frequency_as_without_noise(name: str) -> None:
    """Each noise alone (angle 1e-4 rad, rate 1e-3 rad/s, torque 1e-4 N m) on a push along the lowest linear mode:
    the frequency of its main joint equals the noiseless run's and the linear theory's within what the noise
    allows (used to chatter to 15-40 rad/s, or halve under rate noise).

    The tolerance: a rate off by e at a zero crossing moves the crossing by e / (A w) (amplitude A, frequency
    w), and the estimate pi (J - 1) / (t_J - t_1) by the first and last crossings' shifts over the span. e is
    the reading noise s_v at each crossing, plus the motion the torque noise (and the angle noise through the
    compensation) drives: a random walk of s per step (`ArmModel.rate_jitter`) that the oscillation holds at
    about s sqrt(N / 2) after N steps. So rho = sqrt(2 s_v^2 + s^2 N / 2) / A, and the relative error stays
    within 4 rho / (w span), span >= T - 3 pi / (2 w). The levels are those where rho <= 0.2 (checked), so
    that the noise-driven motion stays small beside the push's and cannot add crossings of its own.
    """
    steps = 3000
    clean = _experiment(name, steps=steps)
    f = np.full(clean.n, 1.1)
    lam, shapes = clean.arm.linear_modes(f)
    k = int(np.flatnonzero(lam > 1e-9 * lam.max())[0])
    w_lin = math.sqrt(lam[k])
    push = 0.01 * shapes[:, k] / np.abs(shapes[:, k]).max()
    main = int(np.argmax(np.abs(push) * clean.arm.loaded))
    (base,) = clean.run_batch(f[None], pushes=push[None])
    dt = clean.config.timestep
    span = steps * dt - 1.5 * math.pi / w_lin
    for noise in ({"angle_noise": 1e-4}, {"rate_noise": 1e-3}, {"torque_noise": 1e-4}):
        exp = _experiment(name, steps=steps, **noise)
        (r,) = exp.run_batch(f[None], pushes=push[None], seeds=[7])
        s = clean.arm.rate_jitter(
            f, angle_noise=noise.get("angle_noise", 0.0), torque_noise=noise.get("torque_noise", 0.0), timestep=dt
        )[0, main]
        rho = math.sqrt(2 * noise.get("rate_noise", 0.0) ** 2 + s**2 * steps / 2) / abs(push[main])
        assert rho <= 0.2, (noise, rho)
        tol = 4 * rho / (w_lin * span)
        assert not r.fell
        np.testing.assert_allclose(r.frequency[main], base.frequency[main], rtol=tol, err_msg=str(noise))
        np.testing.assert_allclose(r.frequency[main], w_lin, rtol=0.005 + tol, err_msg=str(noise))


@pytest.mark.parametrize("name", SHIPPED_ARMS)
def test_under_noise_the_reward_orders_the_factors(name: str) -> None:
    """With angle_noise 1e-4, rate_noise 1e-3 and torque_noise 1e-2 together (the issue's levels), the env's
    reward still ranks factors closer to the truth higher: 1.02 > 1.05 > 1.2 > 0.97 (fallen). Before, the
    chattering step differences gave 1.2 the best reward of the three standing ones."""
    from osc_env.core.scoring import reward

    exp = _experiment(name, angle_noise=1e-4, rate_noise=1e-3, torque_noise=1e-2)
    rows = np.array([np.full(exp.n, x) for x in (1.02, 1.05, 1.2, 0.97)])
    got = [reward(r, steps=exp.config.steps) for r in exp.run_batch(rows, seeds=[11, 12, 13, 14])]
    assert got[0] > got[1] > got[2] > got[3], got

"""The optimum scores best: at exactly f = 1.0 no joint moves measurably (osc_env.plant.measure's motion floor)."""

import gymnasium as gym
import numpy as np
import pytest
from conftest import oscid_ids

import osc_env
from osc_env.plant.measure import MEASURABLE, Meter, motion_bands


def factors(n: int, level: float) -> np.ndarray:
    f = np.ones(2 * n - 1)
    f[:n] = level
    return f


@pytest.mark.parametrize("engine", ["mujoco", "compiled"])
@pytest.mark.parametrize("env_id", oscid_ids("osc_env.envs.chain"))
def test_reward_at_one_is_at_least_the_reward_just_above(env_id: str, engine: str) -> None:
    env = gym.make(env_id, engine=engine).unwrapped
    n = env.n_links
    rewards = {}
    for level in (1.0, 1.001, 1.01):
        env.reset(seed=0)
        _, rewards[level], *_ = env.step(factors(n, level))
    assert rewards[1.0] >= rewards[1.001] >= rewards[1.01], rewards
    # At 1.0 the arm is neutral: joint 1 drifts with the push, the outer joints stay at rest up to
    # round-off (amplitudes ~4e-12 rad), and none of them crosses zero measurably.
    env.reset(seed=0)
    _, r, _, _, info = env.step(factors(n, 1.0))
    assert r == 0.0 and np.all(info["frequency"] == 0.0) and not info["fell"], info
    assert info["amplitude"][0] > 0.5  # the drift of joint 1: 0.83 rad in 83 s at 0.01 rad/s


def test_round_off_wobble_is_below_the_floor_and_real_oscillations_far_above() -> None:
    """The floor sits orders of magnitude between round-off and the smallest oscillation seen."""
    exp = osc_env.Experiment(osc_env.ChainParams.make(3))
    band_q, _ = motion_bands(exp.push[:, None], exp.config.timestep, angle_noise=0.0, rate_noise=0.0, hysteresis=3.0)
    wobble = exp.run(factors(3, 1.0)).amplitude[1:]
    assert np.all(wobble < 1e-3 * band_q[0, 0]), (wobble, band_q)
    for level in (1.001, 1.1, 2.5):
        r = exp.run(factors(3, level))
        assert np.all(r.amplitude > 1e3 * band_q[0, 0]) and np.all(r.frequency > 0), (level, r.amplitude)


def test_motion_bands_follow_push_and_noise() -> None:
    push = np.array([[0.01, 0.0, -0.2], [0.0, 0.0, 0.05]])  # (n = 2, N = 3)
    dt = 1 / 60
    bq, bv = motion_bands(push, dt, angle_noise=0.0, rate_noise=0.0, hysteresis=3.0)
    np.testing.assert_array_equal(bq, MEASURABLE * np.array([[0.01, 0.0, 0.2]]) * dt / np.pi)
    np.testing.assert_array_equal(bv, MEASURABLE * np.array([[0.01, 0.0, 0.2]]))
    bq, bv = motion_bands(push, dt, angle_noise=1e-4, rate_noise=1e-3, hysteresis=3.0)
    np.testing.assert_array_equal(bq, np.full((1, 3), 3 * 1e-4))  # the noise band dominates
    np.testing.assert_array_equal(bv, np.full((1, 3), 3 * 1e-3))


def test_a_wiggle_inside_the_band_counts_no_event() -> None:
    """A sinusoid of amplitude a counts its crossings iff a exceeds the band (one channel, one experiment)."""
    dt = 0.01
    t = np.arange(1, 2001) * dt
    for amplitude, expected in ((1e-9, 0), (1e-6, 2 * 2000 * dt / np.pi)):
        q = amplitude * np.sin(t)
        v = amplitude * np.cos(t)
        m = Meter(np.zeros((1, 1)), np.full((1, 1), amplitude), dt, band_q=1e-8, band_v=1e-8)
        m.update(q[:, None, None], v[:, None, None], 1, np.ones((len(t), 1), dtype=bool))
        periods, freq, _, _ = m.results()
        if expected == 0:
            assert periods[0, 0] == 0 and freq[0, 0] == 0.0
        else:
            assert abs(freq[0, 0] - 1.0) < 0.02, freq


def test_the_clean_channel_shortcut_changes_no_bit(monkeypatch) -> None:
    """Channels that never enter the band skip the trigger's state machine; on random signals (smooth,
    noisy, drifting, with exact zeros, falls mid-chunk, scalar and per-experiment bands) the results
    equal the whole trigger's to the bit."""
    from osc_env.plant import measure

    rng = np.random.default_rng(0)
    for trial in range(200):
        n, N, K = int(rng.integers(1, 4)), int(rng.integers(1, 7)), int(rng.integers(1, 40))
        chunks = int(rng.integers(1, 5))
        steps = K * chunks
        t = np.arange(1, steps + 1) * 0.05
        q = 10.0 ** rng.uniform(-12, -1, (1, n, N)) * np.sin(rng.uniform(0.1, 5, (1, n, N)) * t[:, None, None])
        if trial % 4 == 1:
            q = q + rng.normal(0, 1e-4, q.shape)
        elif trial % 4 == 2:
            q = q + 1e-3 * t[:, None, None] * rng.choice([0, 1], (1, n, N))
        elif trial % 4 == 3:
            q[rng.random(q.shape) < 0.05] = 0.0
        v = np.diff(q, axis=0, prepend=q[:1])
        q0 = np.where(rng.random((n, N)) < 0.5, 0.0, rng.normal(0, 1e-3, (n, N)))
        v0 = rng.normal(0, 1e-2, (n, N))
        valid = np.arange(steps)[:, None] < rng.integers(0, steps + 2, N)[None, :]
        band = rng.choice([1e-8, 1e-4, 3e-3]) * (rng.uniform(0.5, 2, (1, N)) if trial % 2 else 1.0)
        out = []
        for full in (False, True):
            monkeypatch.setattr(measure, "_FULL_TRIGGER", full)
            m = Meter(q0, v0, 0.05, band_q=band, band_v=3 * band)
            for c in range(chunks):
                m.update(q[c * K : (c + 1) * K], v[c * K : (c + 1) * K], c * K + 1, valid[c * K : (c + 1) * K])
            out.append(m.results())
        for a, b in zip(*out, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"trial {trial}")

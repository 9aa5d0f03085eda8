"""The closed-form model against MuJoCo's own bias force and against linear algebra."""

import mujoco
import numpy as np
import pytest

from osc_env.chain.dynamics import Lumped, compensation, factor_names, n_factors
from osc_env.chain.robot import ChainParams, load_model


def random_chain(rng: np.random.Generator, n: int) -> ChainParams:
    lengths = rng.uniform(0.3, 2.0, n)
    return ChainParams.make(
        n,
        lengths=lengths,
        masses=rng.uniform(0.2, 3.0, n),
        coms=rng.uniform(0.0, 1.0, n) * lengths,
        inertias=rng.uniform(0.01, 1.0, n),
    )


@pytest.mark.parametrize("n", range(1, 7))
def test_closed_form_equals_qfrc_bias(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    for _ in range(5):
        params = random_chain(rng, n)
        model = load_model(params)
        data = mujoco.MjData(model)
        lumped = Lumped.of(params)
        q = rng.uniform(-np.pi, np.pi, (20, n))
        qdot = rng.uniform(-5.0, 5.0, (20, n))
        ours = compensation(lumped, q, qdot, np.ones(n_factors(n)))
        for k in range(len(q)):
            data.qpos[:], data.qvel[:] = q[k], qdot[k]
            mujoco.mj_forward(model, data)
            np.testing.assert_allclose(ours[k], data.qfrc_bias, rtol=0, atol=1e-9)


@pytest.mark.parametrize("n", range(1, 5))
def test_upright_mass_matrix_equals_mujoco(n: int) -> None:
    params = random_chain(np.random.default_rng(n), n)
    model = load_model(params)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    full = np.zeros((n, n))
    mujoco.mj_fullM(model, data, full)
    np.testing.assert_allclose(Lumped.of(params).mass_matrix_upright(), full, atol=1e-12)


def test_factors_scale_the_documented_terms() -> None:
    """f_g[a] scales only the gravity of link a; f_c[b] only couplings with link b."""
    params = random_chain(np.random.default_rng(7), 3)
    lumped = Lumped.of(params)
    q = np.array([0.3, -0.5, 0.8])
    qdot = np.array([1.0, -2.0, 0.5])
    base = compensation(lumped, q, qdot, np.ones(5))
    gravity_only = compensation(lumped, q, np.zeros(3), np.ones(5))
    theta = np.cumsum(q)
    for a in range(3):
        f = np.ones(5)
        f[a] = 1.5
        # Gravity of link a enters joints 1..a with -g phi_a sin(theta_a).
        expected = base.copy()
        expected[: a + 1] += 0.5 * -lumped.g * lumped.phi[a] * np.sin(theta[a])
        np.testing.assert_allclose(compensation(lumped, q, qdot, f), expected, atol=1e-12)
    # Coriolis factors do nothing at rest.
    np.testing.assert_allclose(compensation(lumped, q, np.zeros(3), np.array([1, 1, 1, 3.0, 0.2])), gravity_only)
    assert factor_names(3) == ["f_g1", "f_g2", "f_g3", "f_c2", "f_c3"]


def test_one_link_linear_theory_matches_method() -> None:
    """docs/method.md section 5: f = 1.10 gives omega = 1.213 rad/s for the default rod."""
    lumped = Lumped.of(ChainParams.make(1))
    omega = lumped.linear_frequencies([1.10])[0]
    assert omega == pytest.approx(np.sqrt(0.10 * 3 * 9.81 / 2), rel=1e-12)
    assert omega == pytest.approx(1.213, abs=5e-4)


def test_stability_iff_every_gravity_factor_above_one() -> None:
    lumped = Lumped.of(ChainParams.make(3))
    rng = np.random.default_rng(3)
    for _ in range(50):
        f = np.concatenate([rng.uniform(0.8, 1.3, 3), rng.uniform(0.5, 2.0, 2)])
        omega2, _ = lumped.linear_modes(f)
        assert (omega2.min() > 0) == bool(np.all(f[:3] > 1.0))
        # Coriolis factors drop out of the linearisation.
        g = f.copy()
        g[3:] = 1.0
        np.testing.assert_allclose(lumped.linear_modes(g)[0], omega2, rtol=1e-12)


def test_linear_modes_solve_the_generalised_eigenproblem() -> None:
    lumped = Lumped.of(random_chain(np.random.default_rng(11), 3))
    f = np.array([1.2, 1.05, 1.4, 1.0, 1.0])
    omega2, shapes = lumped.linear_modes(f)
    a_mat, k_mat = lumped.mass_matrix_upright(), lumped.stiffness(f)
    for i in range(3):
        np.testing.assert_allclose(k_mat @ shapes[:, i], omega2[i] * a_mat @ shapes[:, i], atol=1e-10)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"masses": [1.0, -1.0]}, "masses must be positive"),
        ({"lengths": [1.0, 0.0]}, "lengths must be positive"),
        ({"lengths": [1.0, 1.0, 1.0]}, "lengths must have 2 entries"),
        ({"inertias": [1.0, float("nan")]}, "inertias must be finite"),
        ({"coms": "abc"}, "coms must be a number"),
    ],
)
def test_bad_chain_parameters(kwargs: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        ChainParams.make(2, **kwargs)


@pytest.mark.parametrize("n", [0, -1, 2.5, True])
def test_bad_link_count(n: object) -> None:
    with pytest.raises(ValueError, match=r"n_links must be an integer in \[1, 64\]"):
        ChainParams.make(n)  # type: ignore[arg-type]


@pytest.mark.parametrize("n", range(1, 7))
def test_scalar_hot_path_equals_batched_kernel_to_the_bit(n: int) -> None:
    """The generated single-experiment compensator mirrors kernel_columns operation for operation."""
    from osc_env.chain.batch import cumulative
    from osc_env.chain.dynamics import kernel_columns, scalar_compensator, scaled_terms

    rng = np.random.default_rng(50 + n)
    lumped = Lumped.of(random_chain(rng, n))
    factors = rng.uniform(0.5, 2.5, (64, n_factors(n)))
    q = rng.uniform(-np.pi, np.pi, (n, 64))
    qdot = rng.uniform(-5, 5, (n, 64))
    theta, rate = cumulative(q), cumulative(qdot)
    gphi, coupling = scaled_terms(lumped, factors)
    batched = kernel_columns(np.sin(theta), np.cos(theta), rate * rate, gphi, coupling)
    for i in range(64):
        torque = scalar_compensator(n)(*scaled_terms(lumped, factors[i]))
        assert np.array_equal(np.array(torque(q[:, i].tolist(), qdot[:, i].tolist())), batched[:, i])

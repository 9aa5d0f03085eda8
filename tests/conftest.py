"""Test-session set-up: import osc_env first, so its headless OpenGL choice (`osc_env.core.gl`) is made
before any test module imports mujoco (MuJoCo reads MUJOCO_GL once, on its first import)."""

import gymnasium as gym  # noqa: E402  (after osc_env: its import hook registers the ids)

import osc_env  # noqa: F401

osc_env.register_envs()


def oscid_ids(*modules: str) -> list[str]:
    """The registered OscId ids whose entry point lives in one of `modules` (e.g. "osc_env.envs.chain"),
    read from Gymnasium's registry, so that tests follow the ids as registered, not a hand-written list."""
    return sorted(
        env_id
        for env_id, spec in gym.registry.items()
        if env_id.startswith("OscId") and str(spec.entry_point).partition(":")[0] in modules
    )


def spec_kwargs(env_id: str) -> dict:
    """The options an id fixes (e.g. {"n_links": 3} or {"arm": "ur5e"})."""
    return dict(gym.registry[env_id].kwargs)


def mujoco_batch(exp, factors, *, seeds=None, record=False, pushes=None):  # noqa: ANN001, ANN201
    """`exp`'s batched MuJoCo engine (`osc_env.chain.batch.run_checked`) even for fewer than `MIN_BATCH` experiments,
    to compare it with the single path."""
    from osc_env.chain.batch import run_checked

    f, p, s = exp.check_batch(factors, pushes, seeds, None, record)
    return run_checked(exp, f, p, s, record, None, min_batch=1)


def scaled_model(model, body_ids, factors):  # noqa: ANN001, ANN201
    """A copy of `model` with each of `body_ids`' mass and rotational inertia scaled by its factor (its COM stays):
    MuJoCo's own model of the bodies as a factor vector scales them, for tests to compare against."""
    import copy

    import numpy as np

    ids, f = np.asarray(body_ids, dtype=int), np.asarray(factors, dtype=float)
    scaled = copy.deepcopy(model)
    scaled.body_mass[ids] *= f
    scaled.body_inertia[ids] *= f[:, None]
    return scaled

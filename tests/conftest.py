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


#: The README's two-link arm (it hangs at q = 0), body names and the upper body's mass to fill in.
TWO_LINK_ARM = """<mujoco><worldbody><body name="base" pos="0 0 1">
  <body name="{a}"><joint name="shoulder" axis="0 1 0"/>
    <inertial pos="0 0 -0.2" mass="{mass}" diaginertia="0.03 0.03 0.002"/>
    <body name="{b}" pos="0 0 -0.4"><joint name="elbow" axis="0 1 0"/>
      <inertial pos="0 0 -0.15" mass="1" diaginertia="0.01 0.01 0.001"/></body></body>
</body></worldbody></mujoco>"""


def two_link_arm(a: str = "upper", b: str = "lower", mass: float = 2.0) -> str:
    """`TWO_LINK_ARM` with its body names and upper mass filled in."""
    return TWO_LINK_ARM.format(a=a, b=b, mass=mass)


def figures_module():  # noqa: ANN201
    """`scripts/figures.py` imported as the module `figures` (it is a script, not a package module)."""
    import importlib.util
    import sys
    from pathlib import Path

    spec = importlib.util.spec_from_file_location(
        "figures", Path(__file__).resolve().parents[1] / "scripts" / "figures.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["figures"] = module
    spec.loader.exec_module(module)
    return module

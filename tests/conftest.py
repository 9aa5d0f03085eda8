"""Test-session set-up: import osc_env first, so its headless OpenGL choice (`osc_env.core.gl`) is made
before any test module imports mujoco (MuJoCo reads MUJOCO_GL once, on its first import)."""

import osc_env  # noqa: F401

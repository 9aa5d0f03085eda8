"""Headless by default: a plain shell (no MUJOCO_GL, no display) checks, renders and pickles every env.

Each check runs in a fresh interpreter, because MuJoCo picks its OpenGL
backend once, when it is first imported (`osc_env.core.gl`).
"""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import gymnasium as gym
import pytest

from osc_env.core import gl as _gl

ROOT = Path(__file__).resolve().parents[1]
PLAIN = {
    k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY", "WAYLAND_DISPLAY")
}


def plain_python(code: str, *, timeout: float = 300) -> subprocess.CompletedProcess:
    """Run `code` in a fresh interpreter with the GL and display variables removed."""
    env = {**PLAIN, "PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        env=env,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@pytest.mark.slow  # 13 s; keeps the default suite under 3 minutes on a fresh 2-core clone (195 s with it)
def test_plain_shell_passes_check_env_on_every_id_and_renders_a_scene() -> None:
    proc = plain_python(
        """
        import os, pickle, warnings
        import gymnasium as gym
        import numpy as np
        from gymnasium.utils.env_checker import check_env
        import osc_env

        print("backend", os.environ.get("MUJOCO_GL"))
        def ids(module):  # the ids as registered, by the module of their entry point
            spec = gym.registry
            return sorted(i for i in spec if i.startswith("OscId") and spec[i].entry_point.startswith(module + ":"))

        for env_id in ids("osc_env.envs.chain"):
            check_env(gym.make(env_id, steps=300, render_mode="rgb_array").unwrapped)
            print("checked", env_id)
        for env_id in ids("osc_env.envs.search"):
            check_env(gym.make(env_id, steps=300, session_length=2).unwrapped, skip_render_check=True)
            print("checked", env_id)
        for env_id in ids("osc_env.envs.wrappers"):
            check_env(gym.make(env_id, steps=300, render_mode="rgb_array"))
            print("checked", env_id)
        for env_id in ids("osc_env.envs.arm"):
            if not gym.registry[env_id].kwargs:  # OscId-arm itself needs a model= argument
                continue
            arm = gym.make(env_id, steps=100, render_mode="rgb_array")
            check_env(arm.unwrapped)
            arm.reset(seed=0)
            print("checked", env_id, "arm frame std", round(float(arm.render().std()), 1))
        env = gym.make("OscId-3dof", render_mode="rgb_array", width=240, height=240, steps=300)
        env.reset(seed=0)
        frame = env.render()
        # The arm on a floor under a sky: many distinct colours, no black or flat frame.
        colours = len(np.unique(frame.reshape(-1, 3), axis=0))
        print("frame", frame.shape[0], frame.shape[1], float(frame.mean()), float(frame.std()), colours)
        copy = pickle.loads(pickle.dumps(env.unwrapped))  # after rendering: the renderer is dropped
        again = copy.render()
        print("pickled", bool(np.array_equal(frame, again)))
        """
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    print("\n".join(lines))  # shown with -s: the backend and the frame's statistics
    assert lines[0] in ("backend egl", "backend osmesa"), lines
    checked = [line.split()[1] for line in lines if line.startswith("checked")]
    every = [i for i in gym.registry if i.startswith("OscId") and i != "OscId-arm"]
    assert sorted(checked) == sorted(every)
    assert all(float(line.split()[-1]) > 15 for line in lines if "arm frame std" in line), lines
    _, height, width, mean, std, colours = next(line for line in lines if line.startswith("frame")).split()
    assert (int(height), int(width)) == (240, 240)
    assert float(mean) > 40 and float(std) > 15 and int(colours) > 100, lines
    assert "pickled True" in lines, lines


def test_no_usable_backend_is_one_clear_error_not_an_abort() -> None:
    proc = plain_python(
        """
        import ctypes
        real = ctypes.CDLL
        def hidden(name, *args, **kwargs):
            if name and ("EGL" in name or "OSMesa" in name):
                raise OSError(name + ": hidden by the test")
            return real(name, *args, **kwargs)
        ctypes.CDLL = hidden
        import os
        import gymnasium as gym
        import osc_env
        ctypes.CDLL = real
        print("backend", os.environ.get("MUJOCO_GL"))
        env = gym.make("OscId-1dof", render_mode="rgb_array", steps=30)
        env.reset(seed=0)
        try:
            env.render()
        except RuntimeError as exc:
            print("error", exc)
        env.step([1.1])  # the experiment itself needs no OpenGL
        print("alive")
        """
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = proc.stdout.splitlines()
    assert lines[0] == "backend None" and lines[-1] == "alive", lines
    error = next(line for line in lines if line.startswith("error"))
    assert "cannot render: MUJOCO_GL is unset, there is no display, and none of egl" in error
    assert "Install EGL (libegl1) or OSMesa (libosmesa6), or set MUJOCO_GL" in error


def test_choice_respects_the_user_and_the_display() -> None:
    assert _gl.choose_backend({"MUJOCO_GL": "glfw", "DISPLAY": ""}) == "glfw"
    assert _gl.choose_backend({"DISPLAY": ":0"}) is None  # GLFW, MuJoCo's default, on the display
    env: dict[str, str] = {"PYOPENGL_PLATFORM": "osmesa"}
    chosen = _gl.choose_backend(env)  # PyOpenGL is fixed to OSMesa: MuJoCo would refuse EGL
    assert chosen in ("osmesa", None) and env.get("MUJOCO_GL") == chosen
    if chosen is None:
        pytest.skip("no OSMesa library on this machine")


def test_human_render_mode_is_refused_in_one_line() -> None:
    import gymnasium as gym

    with pytest.raises(ValueError, match="unknown render_mode 'human': OscId has no on-screen viewer"):
        gym.make("OscId-1dof", render_mode="human")


def test_record_option_reaches_the_plot_and_the_animation(tmp_path) -> None:
    import gymnasium as gym
    import numpy as np
    from PIL import Image

    from osc_env.plotting import plot_joint_angles, save_animation

    env = gym.make("OscId-2dof", record=True, render_mode="rgb_array", width=96, height=96, steps=240)
    env.reset(seed=0)
    env.step(np.array([1.3, 1.2, 1.0]))
    result = env.unwrapped.last_result
    assert result.qpos.shape == (241, 2)
    gif = save_animation(env.unwrapped, tmp_path / "run.gif", every=40)
    with Image.open(gif) as image:
        assert image.n_frames == 7 and image.size == (96, 96)
    folder = save_animation(env.unwrapped, tmp_path / "frames", every=120)
    assert sorted(p.name for p in folder.iterdir()) == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    figure = plot_joint_angles(result, tmp_path / "q.png", timestep=env.unwrapped.config.timestep)
    assert figure.stat().st_size > 10_000
    plain = gym.make("OscId-2dof", render_mode="rgb_array", steps=50)
    plain.reset(seed=0)
    plain.step(np.array([1.3, 1.2, 1.0]))
    with pytest.raises(ValueError, match="no recorded experiment: make the env with record=True"):
        save_animation(plain.unwrapped, tmp_path / "none.gif")
    assert not (tmp_path / "none.gif").exists()

"""Figures of one experiment: the joint angles over time (like the paper's Figure 3), and its frames."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from osc_env.chain.experiment import ExperimentResult
from osc_env.core.checks import is_integer

if TYPE_CHECKING:
    from osc_env.envs.chain import OscIdEnv


def plot_joint_angles(result: ExperimentResult, path: str | Path, *, timestep: float, title: str | None = None) -> Path:
    """Write a PNG (or any matplotlib format, by suffix) of q_k(t) for every joint.

    Args:
        result: a result recorded with `record=True`.
        path: the file to write.
        timestep: seconds per step (the experiment's `config.timestep`).
        title: figure title; by default the factors and the outcome.

    Returns:
        The path written.
    """
    if result.qpos is None:
        raise ValueError("the result holds no trajectory; run the experiment with record=True")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    q = result.qpos
    t = np.arange(len(q)) * timestep
    fig, axes = plt.subplots(q.shape[1], 1, sharex=True, figsize=(8, 1.8 + 1.6 * q.shape[1]), squeeze=False)
    for k, ax in enumerate(axes[:, 0]):
        ax.plot(t, q[:, k], lw=0.9)
        ax.axhline(0.0, color="0.6", lw=0.5)
        ax.set_ylabel(f"q{k + 1} (rad)")
        ax.set_title(
            f"joint {k + 1}: {result.periods[k]:g} periods, {result.frequency[k]:.4f} rad/s", fontsize=9, loc="left"
        )
    axes[-1, 0].set_xlabel("time (s)")
    outcome = f"fell at step {result.fall_step}" if result.fell else f"stood for {result.steps_run} steps"
    factors = ", ".join(f"{x:.4g}" for x in result.factors)
    fig.suptitle(title or f"factors [{factors}]: {outcome}", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out


def render_frames(env: OscIdEnv, *, every: int = 10) -> list[np.ndarray]:
    """Frames of the env's last experiment, one every `every` steps, each (height, width, 3) uint8.

    The env must have been made with `record=True` and `render_mode="rgb_array"`
    and have run an experiment (`env.step`). The frames show the recorded
    joint-angle readings (noisy when sensor noise is on), up to the fall.
    """
    if not is_integer(every, 1):
        raise ValueError(f"every must be an integer >= 1 step, got {every!r}")
    result = env.last_result
    if result is None or result.qpos is None:
        raise ValueError("no recorded experiment: make the env with record=True and call step first")
    if env.render_mode != "rgb_array":
        raise ValueError(f"frames need render_mode='rgb_array', got {env.render_mode!r}")
    return [env.render_state(q) for q in result.qpos[::every]]


def save_animation(env: OscIdEnv, path: str | Path, *, every: int = 10) -> Path:
    """Write the env's last experiment as an animated GIF (`.gif`) or a folder of PNG frames (any other path).

    One call after `env.step(action)` on `gym.make(id, record=True,
    render_mode="rgb_array")`: `save_animation(env.unwrapped, "run.gif")`.
    The GIF plays in real time (`every` steps of `config.timestep` per frame).

    Returns:
        The path written (the GIF, or the folder holding frame_00000.png ...).
    """
    from PIL import Image

    frames = render_frames(env, every=every)
    out = Path(path)
    if out.suffix.lower() == ".gif":
        out.parent.mkdir(parents=True, exist_ok=True)
        images = [Image.fromarray(f) for f in frames]
        ms = max(20, round(1000 * every * env.config.timestep))
        images[0].save(out, save_all=True, append_images=images[1:], duration=ms, loop=0)
        return out
    out.mkdir(parents=True, exist_ok=True)
    for i, frame in enumerate(frames):
        Image.fromarray(frame).save(out / f"frame_{i:05d}.png")
    return out

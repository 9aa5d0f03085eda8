"""Figures of one experiment: the joint angles over time, like the paper's Figure 3."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from osc_env.experiment import ExperimentResult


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

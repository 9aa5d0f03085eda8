"""Experiments per second: naive loop, `env.step`, the batched engine, and MuJoCo's ceiling.

Prints one `name: value` line per figure, all measured in this run, for 1-, 2-
and 3-DOF 5000-step experiments:

  (a) `naive_*`: a plain per-step Python loop of mj_step plus a numpy
      compensation written the obvious way (the reference);
  (b) `env_step_*`: the project's single `env.step`;
  (c) `batched_*_n{N}`: `Experiment.run_batch` at N = 64, 256, 1024;
  (d) `ceiling_*_n{N}`: `mujoco.batch.Batch` stepping the same model with zero
      control, one `step()` call per step like (c): the most (c) could reach;
  then the peak memory of an N = 1024 3-DOF batch without trajectories, in
  a fresh process: its peak RSS (imports included) and the peak of the
  allocations the run itself made (tracemalloc); and last `batched_3dof_exp_per_s` (best N) and
  `ratio_batched_vs_ceiling` (3-DOF, at that N); then the serial arms'
figures of `benchmarks/throughput_arms.py` (`batched_ur5e_exp_per_s`,
`ratio_batched_vs_ceiling_ur5e`, ...).

Each figure is the best of `--repeats` runs (the machine is shared; the best
is the least disturbed). `--quick` uses N = 64 and 256, one repeat, and a
500-step memory run (memory does not grow with the horizon), to finish in
under 45 s.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import gymnasium as gym
import mujoco
import numpy as np
from mujoco.batch import Batch

import osc_env
from osc_env.dynamics import scaled_terms
from osc_env.experiment import Experiment
from osc_env.robot import ChainParams


def factors_for(n: int, count: int) -> np.ndarray:
    """Standing factor vectors (no falls, so nothing is skipped), slightly different each."""
    f = np.ones((count, 2 * n - 1))
    f[:, :n] = 1.1 + 0.2 * np.linspace(0.0, 1.0, count)[:, None]
    return f


def naive_experiment(exp: Experiment, factors: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The reference: per step, numpy compensation from the matrix form, mj_step, record, measure at the end."""
    m = exp.model
    d = mujoco.MjData(m)
    d.qvel[:] = exp.push
    gphi, coupling = scaled_terms(exp.lumped, factors)
    gphi, coupling = np.array(gphi), np.array(coupling)
    steps, window = exp.config.steps, exp.config.fall_window
    qs = np.zeros((steps + 1, exp.n))
    vs = np.zeros((steps + 1, exp.n))
    vs[0] = exp.push
    last = steps
    for k in range(1, steps + 1):
        theta = np.cumsum(d.qpos)
        w = np.cumsum(d.qvel)
        q_abs = (coupling * np.sin(theta[:, None] - theta[None, :])) @ (w * w) - gphi * np.sin(theta)
        d.ctrl[:] = np.cumsum(q_abs[::-1])[::-1]
        mujoco.mj_step(m, d)
        if np.any(np.abs(np.cumsum(d.qpos)) > window):
            last = k - 1
            break
        qs[k], vs[k] = d.qpos, d.qvel
    meter = exp.config.meter(qs[0, :, None], vs[0, :, None], exp.push[:, None])
    valid = np.zeros((steps, 1), dtype=bool)
    valid[:last] = True
    meter.update(qs[1:, :, None], vs[1:, :, None], 1, valid)
    return meter.results()


def best_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def ceiling(exp: Experiment, count: int) -> None:
    batch = Batch(exp.model, nsim=count, nthread=0)
    ctrl, qvel = batch.bind("ctrl"), batch.bind("qvel")
    batch.reset()
    qvel[:] = exp.push
    for _ in range(exp.config.steps):
        ctrl[:] = 0.0
        batch.step()


MEMORY_CHILD = """
import json, resource, sys, tracemalloc
import numpy as np
from osc_env.experiment import Experiment, ExperimentConfig
from osc_env.robot import ChainParams
count, steps = int(sys.argv[1]), int(sys.argv[2])
exp = Experiment(ChainParams.make(3), ExperimentConfig(steps=steps))
f = np.ones((count, 5)); f[:, :3] = 1.1
tracemalloc.start()
exp.run_batch(f)
traced = tracemalloc.get_traced_memory()[1]
print(json.dumps([resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, traced]))
"""


def peak_memory_mb(count: int, steps: int) -> tuple[float, float]:
    """(peak RSS of a fresh process that ran the batch, peak of the allocations the run traced), MB."""
    out = subprocess.run(
        [sys.executable, "-c", MEMORY_CHILD, str(count), str(steps)], check=True, capture_output=True, text=True
    )
    rss_kib, traced = json.loads(out.stdout.strip().splitlines()[-1])  # ru_maxrss is in KiB on Linux
    return rss_kib / 1024.0, traced / 2**20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="N = 64, 256 only, one repeat (under 45 s)")
    parser.add_argument("--repeats", type=int, default=2, help="runs per figure, best taken (default 2)")
    args = parser.parse_args()
    sizes = (64, 256) if args.quick else (64, 256, 1024)
    repeats = 1 if args.quick else args.repeats

    best_3dof = (0.0, 0.0)  # (exp/s, ratio)
    for env_id, n in sorted(osc_env.ENV_IDS.items()):
        exp = Experiment(ChainParams.make(n))
        one = factors_for(n, 1)[0]
        t_naive = best_time(lambda: naive_experiment(exp, one), repeats)  # noqa: B023
        env = gym.make(env_id)
        env.reset(seed=0)
        t_env = best_time(lambda: env.step(one), repeats)  # noqa: B023
        print(f"naive_{n}dof_exp_per_s: {1 / t_naive:.2f}")
        print(f"env_step_{n}dof_exp_per_s: {1 / t_env:.2f}")
        print(f"ratio_env_step_vs_naive_{n}dof: {t_naive / t_env:.2f}")
        for count in sizes:
            f = factors_for(n, count)
            t_batch = best_time(lambda: exp.run_batch(f), repeats)  # noqa: B023
            t_ceil = best_time(lambda: ceiling(exp, count), repeats)  # noqa: B023
            rate, ratio = count / t_batch, t_ceil / t_batch
            print(f"batched_{n}dof_n{count}_exp_per_s: {rate:.1f}")
            print(f"ceiling_{n}dof_n{count}_exp_per_s: {count / t_ceil:.1f}")
            print(f"ratio_batched_vs_ceiling_{n}dof_n{count}: {ratio:.3f}")
            if n == 3 and rate > best_3dof[0]:
                best_3dof = (rate, ratio)
        sys.stdout.flush()

    mem_steps = 500 if args.quick else 5000
    rss, traced = peak_memory_mb(1024, mem_steps)
    print(f"peak_rss_mb_3dof_n1024: {rss:.1f}")
    print(f"peak_traced_alloc_mb_3dof_n1024: {traced:.1f}")
    print(f"batched_3dof_exp_per_s: {best_3dof[0]:.1f}")
    print(f"ratio_batched_vs_ceiling: {best_3dof[1]:.3f}")
    sys.stdout.flush()

    from throughput_arms import report as report_arms  # benchmarks/throughput_arms.py: the serial arms

    report_arms((64,) if args.quick else (64, 256), repeats)


if __name__ == "__main__":
    main()

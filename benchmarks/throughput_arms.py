"""Experiments per second on the serial arms (UR5e, iiwa 14): the two engines, and MuJoCo's open-loop ceiling.

First, for each arm and N = 1, 64, 1024 simulations of 5000 steps (`engines()`):

  `mujoco_{arm}_n{N}_exp_per_s`: `ArmExperiment.run_batch` on the MuJoCo engine;
  `compiled_{arm}_n{N}_exp_per_s`: the same on engine="compiled" (`osc_env.arm.compiled`);
  `ratio_compiled_vs_mujoco_{arm}_n{N}`: their ratio (the same factors, standing; each engine's default threads);
  `cpu_ratio_compiled_vs_mujoco_{arm}_n{N}`: the ratio of their process CPU times (all threads), the work
      each does, which other processes on the machine disturb less than the wall clock.

Then (`report()`, skipped with `--engines`), for each arm and N simulations of 5000 steps:

  `batched_{arm}_n{N}_exp_per_s`: `ArmExperiment.run_batch` (standing factors);
  `ceiling_{arm}_n{N}_exp_per_s`: the same model stepped open loop by one
      `Batch.step(nstep=steps)` call (no compensation, no per-step Python;
      gravity off so the arm drifts rather than falls), the faster of one
      thread and all CPUs;
  `estimate_models_{arm}_n{N}_exp_per_s`: the other design, a second batch of
      per-simulation estimate models (body masses and inertias expanded and
      scaled) whose `forward` to the velocity stage gives each compensation;
and last `batched_{arm}_exp_per_s` (best N) and `ratio_batched_vs_ceiling_{arm}`
(at that N). `main()` runs it alone; `benchmarks/throughput.py` calls
`report()` after its planar figures. Best of `repeats` runs each.
"""

from __future__ import annotations

import argparse
import copy
import sys

import mujoco
import numpy as np
from mujoco.batch import Batch
from timing import best_time, best_times  # benchmarks/timing.py

from osc_env.arm.build import load_arm_params, make_arm_model
from osc_env.arm.experiment import ArmExperiment
from osc_env.plant.config import ExperimentConfig


def _experiment(name: str, engine: str = "mujoco") -> ArmExperiment:
    p = load_arm_params(name)
    cfg = ExperimentConfig(engine=engine)
    return ArmExperiment(make_arm_model(p), cfg, pose=p.get("upright_pose"), start=p.get("upright_start"))


def _factors(n: int, count: int) -> np.ndarray:
    """Standing factor vectors, each slightly different."""
    return np.ones((count, n)) * (1.05 + 0.1 * np.linspace(0.0, 1.0, count))[:, None]


def ceiling(exp: ArmExperiment, count: int, nthread: int = 0) -> None:
    """The same arm, open loop: one multi-step call, MuJoCo's fastest way through the horizon.

    Gravity is switched off in this copy so that the uncompensated arm drifts
    with the push instead of falling and blowing up (gravity costs nothing
    measurable in the pipeline).
    """
    model = copy.deepcopy(exp.model)
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_GRAVITY)
    batch = Batch(model, nsim=count, nthread=nthread)
    batch.bind("qpos")[:] = exp.arm.pose.qpos
    batch.bind("qvel")[:] = exp.push
    batch.step(nstep=exp.config.steps)


def estimate_models(exp: ArmExperiment, factors: np.ndarray) -> None:
    """The alternative compensation: per-simulation estimate models, one forward per step (no fall rule, no meter)."""
    count, ids = len(factors), exp.arm.body_ids
    plant = Batch(exp.model, nsim=count, nthread=0)
    est = Batch(exp.model, nsim=count, nthread=0)
    est.expand("body_mass")[:, ids] *= factors
    est.expand("body_inertia")[:, ids] *= factors[:, :, None]
    qpos, qvel, applied = plant.bind("qpos"), plant.bind("qvel"), plant.bind("qfrc_applied")
    eq, ev, eb = est.bind("qpos"), est.bind("qvel"), est.bind("qfrc_bias")
    qpos[:] = exp.arm.pose.qpos
    qvel[:] = exp.push
    vel = int(mujoco.mjtStage.mjSTAGE_VEL)
    for _ in range(exp.config.steps):
        eq[:] = qpos
        ev[:] = qvel
        est.forward(stage=vel)
        applied[:] = eb
        plant.step()


def engines(
    sizes: tuple[int, ...] = (1, 64, 1024), repeats: int = 1, arms: tuple[str, ...] = ("ur5e", "iiwa14")
) -> None:
    """Print the MuJoCo and the compiled engine's experiments/s and their ratio (see the module docstring).

    Best of `repeats` runs each, one run for N above 64 on the MuJoCo engine (tens of seconds a run).
    """
    for name in arms:
        ref, fast = _experiment(name), _experiment(name, "compiled")
        fast.run_batch(_factors(fast.n, 2))  # compile (or load) the kernels outside the timings
        ref.run_batch(_factors(ref.n, 2))
        for count in sizes:
            f = _factors(ref.n, count)
            t_ref, c_ref = best_times(lambda: ref.run_batch(f), repeats if count <= 64 else 1)  # noqa: B023
            t_fast, c_fast = best_times(lambda: fast.run_batch(f), repeats)  # noqa: B023
            print(f"mujoco_{name}_n{count}_exp_per_s: {count / t_ref:.1f}")
            print(f"compiled_{name}_n{count}_exp_per_s: {count / t_fast:.1f}")
            print(f"ratio_compiled_vs_mujoco_{name}_n{count}: {t_ref / t_fast:.1f}")
            print(f"cpu_ratio_compiled_vs_mujoco_{name}_n{count}: {c_ref / c_fast:.1f}")
            sys.stdout.flush()


def report(sizes: tuple[int, ...] = (64, 256), repeats: int = 1, arms: tuple[str, ...] = ("ur5e", "iiwa14")) -> None:
    """Print the arm figures (see the module docstring)."""
    for name in arms:
        exp = _experiment(name)
        exp.run_batch(_factors(exp.n, 2))  # compile the kernel outside the timings
        best = (0.0, 0.0)
        for count in sizes:
            f = _factors(exp.n, count)
            t_batch = best_time(lambda: exp.run_batch(f), repeats)  # noqa: B023
            # The ceiling on its faster thread count (one thread can win on a loaded machine).
            t_ceil = min(best_time(lambda: ceiling(exp, count, t), repeats) for t in (0, 1))  # noqa: B023
            t_est = best_time(lambda: estimate_models(exp, f), repeats)  # noqa: B023
            print(f"batched_{name}_n{count}_exp_per_s: {count / t_batch:.1f}")
            print(f"ceiling_{name}_n{count}_exp_per_s: {count / t_ceil:.1f}")
            print(f"estimate_models_{name}_n{count}_exp_per_s: {count / t_est:.1f}")
            if count / t_batch > best[0]:
                best = (count / t_batch, t_ceil / t_batch)
            sys.stdout.flush()
        print(f"batched_{name}_exp_per_s: {best[0]:.1f}")
        print(f"ratio_batched_vs_ceiling_{name}: {best[1]:.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="N = 1 and 64 for the engines, N = 64 for the ceiling")
    parser.add_argument("--engines", action="store_true", help="the two engines only (no ceiling figures)")
    parser.add_argument("--repeats", type=int, default=2, help="runs per figure, best taken (default 2)")
    args = parser.parse_args()
    repeats = 1 if args.quick else args.repeats
    engines((1, 64) if args.quick else (1, 64, 1024), repeats)
    if not args.engines:
        report((64,) if args.quick else (64, 256), repeats)


if __name__ == "__main__":
    main()

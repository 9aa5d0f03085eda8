"""Experiments per second of both engines, and MuJoCo's true open-loop ceiling.

Prints one `name: value` line per figure, all measured in this run (5000-step
experiments unless said otherwise; standing factors, so nothing is skipped):

  (a) the first call's cost of the compiled engine, in fresh processes:
      `compiled_compile_s` (an empty numba cache: compilation) and
      `compiled_cache_load_s` (the same cache again: what every later process
      pays), each the whole first `run_batch` of N = 1 and N = 64;
  (b) 3-DOF at N = 1, 64, 1024: `compiled_3dof_n{N}_exp_per_s` and
      `mujoco_3dof_n{N}_exp_per_s` (N = 1 is `Experiment.run`, the path of
      bisection and `env.step`), then `compiled_3dof_exp_per_s` and
      `ratio_compiled_vs_mujoco_3dof` at N = 1024;
      and beside them the speed yardstick (`../shared/prototypes/chain3_speed.py`
      from the project root, or `--yardstick PATH`: the same chain written for
      speed, measured in this run, interleaved with the compiled engine, on the
      same 1024 factor vectors): `yardstick_3dof_n1024_exp_per_s` and
      `ratio_compiled_vs_yardstick_3dof` (compiled / yardstick; "not found"
      when the file is absent);
  (c) MuJoCo's open-loop ceiling: `mujoco.batch.Batch` stepping the same model
      with zero control in one `step(nstep=steps)` call (no per-step Python),
      `ceiling_3dof_n1024_exp_per_s`, and `ratio_mujoco_vs_ceiling_3dof`: the
      closed-loop engine's share of it;
  (d) cost versus N (compiled, 3-DOF), versus n_links (1, 2, 3, 6; both
      engines) and versus steps (compiled, N = 64), as microseconds per
      simulated step;
  (e) memory per simulation (3-DOF, N = 1024, no trajectories) of both
      engines: the peak of the allocations the run made (tracemalloc) / N,
      in a fresh process.
  (f) the serial arms' figures of `benchmarks/throughput_arms.py`
      (`batched_ur5e_exp_per_s`, `ratio_batched_vs_ceiling_ur5e`, ...).

Each figure is the best of `--repeats` runs (the machine is shared; the best
is the least disturbed). `--quick` takes one repeat and smaller sweeps (under
a minute on 2 cores).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType

import numpy as np
from mujoco.batch import Batch
from timing import best_time  # benchmarks/timing.py

from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams


def factors_for(n: int, count: int) -> np.ndarray:
    """Standing factor vectors (no falls, so nothing is skipped), slightly different each."""
    f = np.ones((count, 2 * n - 1))
    f[:, :n] = 1.1 + 0.2 * np.linspace(0.0, 1.0, count)[:, None]
    return f


#: The speed yardstick, from the project root: the 3-link chain written for speed (a measure, not the engine).
YARDSTICK = Path(__file__).resolve().parents[1] / ".." / "shared" / "prototypes" / "chain3_speed.py"


def load_yardstick(path: Path) -> ModuleType | None:
    """The yardstick's module (its `chain` and `run`), or None when the file is absent."""
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("chain3_speed", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def yardstick_run(yard: ModuleType, f: np.ndarray, steps: int, push: float) -> None:
    """The yardstick's `run` on the gravity factors of `f` (N, 5), as its own script calls it (blocks of 32)."""
    count = len(f)
    lengths, phi, inertia, coupling = yard.chain(3)
    cross, fall = np.zeros((3, count)), np.zeros(count, dtype=np.int64)
    fg, fc = np.ascontiguousarray(f[:, :3].T), np.ones((3, count))
    pushes = np.array([push, 0.0, 0.0])
    yard.run(lengths, phi, inertia, coupling, fg, fc, pushes, 1 / 60, steps, math.pi / 2, cross, fall, 32)


def mujoco_engine(exp: Experiment, f: np.ndarray) -> None:
    if len(f) == 1:
        exp.run(f[0])
    else:
        exp.run_batch(f)


def ceiling(exp: Experiment, count: int) -> None:
    """Zero control, all steps in one `Batch.step(nstep=...)` call: MuJoCo's open-loop limit."""
    batch = Batch(exp.model, nsim=count, nthread=0)
    batch.bind("qvel")[:] = exp.push
    batch.step(nstep=exp.config.steps)


FIRST_CALL_CHILD = """
import time, numpy as np
t0 = time.perf_counter()
from osc_env.chain import compiled
from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams
exp = Experiment(ChainParams.make(3), ExperimentConfig(engine="compiled"))
f = np.ones((64, 5)); f[:, :3] = 1.1
exp.run_batch(f[:1])
exp.run_batch(f)
print(time.perf_counter() - t0)
"""


def first_call_s() -> tuple[float, float]:
    """(compile, cache load) seconds of a fresh process's first calls, with a fresh numba cache."""
    out = []
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache)
        for _ in range(2):
            res = subprocess.run(
                [sys.executable, "-c", FIRST_CALL_CHILD], check=True, capture_output=True, text=True, env=env
            )
            out.append(float(res.stdout.strip().splitlines()[-1]))
    return out[0], out[1]


MEMORY_CHILD = """
import json, sys, tracemalloc
import numpy as np
from osc_env.chain.experiment import Experiment, ExperimentConfig
from osc_env.chain.robot import ChainParams
engine, count, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
exp = Experiment(ChainParams.make(3), ExperimentConfig(steps=steps))
fast = exp.with_engine("compiled")
f = np.ones((count, 5)); f[:, :3] = 1.1
fast.run_batch(f[:8])  # load the kernels before tracing
tracemalloc.start()
if engine == "compiled":
    fast.run_batch(f)
else:
    exp.run_batch(f)
print(json.dumps(tracemalloc.get_traced_memory()[1]))
"""


def memory_per_sim_kb(engine: str, count: int, steps: int) -> float:
    res = subprocess.run(
        [sys.executable, "-c", MEMORY_CHILD, engine, str(count), str(steps)], check=True, capture_output=True, text=True
    )
    return json.loads(res.stdout.strip().splitlines()[-1]) / count / 1024


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--quick", action="store_true", help="one repeat, smaller sweeps (under a minute)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per figure, best taken (default 3)")
    parser.add_argument("--yardstick", type=Path, default=YARDSTICK, help="the speed yardstick's file")
    args = parser.parse_args()
    repeats = 1 if args.quick else args.repeats

    compile_s, load_s = first_call_s()
    print(f"compiled_compile_s: {compile_s:.2f}")
    print(f"compiled_cache_load_s: {load_s:.2f}")

    exp3 = Experiment(ChainParams.make(3))
    fast3 = exp3.with_engine("compiled")
    fast3.run_batch(factors_for(3, 8))  # warm: kernels loaded, threads started
    rates: dict[tuple[str, int], float] = {}
    for count in (1, 64, 1024):
        f = factors_for(3, count)
        t_c = best_time(lambda: fast3.run_batch(f), max(repeats, 3 if count == 1 else 1))  # noqa: B023
        t_m = best_time(lambda: mujoco_engine(exp3, f), repeats)  # noqa: B023
        rates["compiled", count], rates["mujoco", count] = count / t_c, count / t_m
        print(f"compiled_3dof_n{count}_exp_per_s: {count / t_c:.1f}")
        print(f"mujoco_3dof_n{count}_exp_per_s: {count / t_m:.1f}")
        print(f"ratio_compiled_vs_mujoco_3dof_n{count}: {t_m / t_c:.2f}")
        sys.stdout.flush()
    # The yardstick beside the compiled engine: interleaved runs (the machine's load changes from run to run),
    # the best of each, on the same factors; compiled outside the timings.
    yard = load_yardstick(args.yardstick)
    t_yard = math.nan
    if yard is None:
        print(f"yardstick_3dof_n1024_exp_per_s: not found ({args.yardstick})")
    else:
        f = factors_for(3, 1024)
        push = float(exp3.push[0])
        yardstick_run(yard, f, 50, push)
        t_fast = t_yard = math.inf
        for _ in range(max(repeats, 3)):
            t_fast = min(t_fast, best_time(lambda: fast3.run_batch(f), 1))  # noqa: B023
            t_yard = min(t_yard, best_time(lambda: yardstick_run(yard, f, exp3.config.steps, push), 1))  # noqa: B023
        rates["compiled", 1024] = max(rates["compiled", 1024], 1024 / t_fast)
        print(f"yardstick_3dof_n1024_exp_per_s: {1024 / t_yard:.1f}")
        print(f"ratio_compiled_vs_yardstick_3dof: {rates['compiled', 1024] * t_yard / 1024:.2f}")
    sys.stdout.flush()
    t_ceil = best_time(lambda: ceiling(exp3, 1024), repeats)
    print(f"ceiling_3dof_n1024_exp_per_s: {1024 / t_ceil:.1f}")
    print(f"ratio_mujoco_vs_ceiling_3dof: {rates['mujoco', 1024] * t_ceil / 1024:.3f}")
    print(f"ratio_compiled_vs_ceiling_3dof: {rates['compiled', 1024] * t_ceil / 1024:.2f}")

    steps = exp3.config.steps
    for count in (1, 8, 64, 256, 1024) if not args.quick else (8, 256):
        f = factors_for(3, count)
        t = best_time(lambda: fast3.run_batch(f), repeats)  # noqa: B023
        print(f"compiled_3dof_n{count}_us_per_sim_step: {1e6 * t / (count * steps):.4f}")
    for n in (1, 2, 3, 6):
        exp = Experiment(ChainParams.make(n))
        f_c, f_m = factors_for(n, 1024), factors_for(n, 64 if args.quick else 256)
        fast = exp.with_engine("compiled")
        fast.run_batch(f_c[:1])  # the kernel is compiled (or loaded) once per n: not part of the timing
        t_c = best_time(lambda: fast.run_batch(f_c), repeats)  # noqa: B023
        t_m = best_time(lambda: exp.run_batch(f_m), repeats)  # noqa: B023
        print(f"links_compiled_{n}dof_n1024_exp_per_s: {1024 / t_c:.1f}")
        print(f"links_mujoco_{n}dof_n{len(f_m)}_exp_per_s: {len(f_m) / t_m:.1f}")
        sys.stdout.flush()
    for steps_k in (500, 5000, 20000) if not args.quick else (500, 20000):
        fast = Experiment(ChainParams.make(3), ExperimentConfig(steps=steps_k, engine="compiled"))
        f = factors_for(3, 64)
        t = best_time(lambda: fast.run_batch(f), repeats)  # noqa: B023
        print(f"compiled_3dof_n64_steps{steps_k}_us_per_sim_step: {1e6 * t / (64 * steps_k):.4f}")

    mem_steps = 500 if args.quick else 5000
    for engine in ("compiled", "mujoco"):
        print(f"{engine}_memory_kb_per_sim_3dof_n1024: {memory_per_sim_kb(engine, 1024, mem_steps):.2f}")
    print(f"compiled_3dof_exp_per_s: {rates['compiled', 1024]:.1f}")
    print(f"ratio_compiled_vs_mujoco_3dof: {rates['compiled', 1024] / rates['mujoco', 1024]:.2f}")
    if yard is not None:  # the yardstick's figure beside the chain ratio (issue 29: at least 0.9 of it)
        print(f"yardstick_3dof_exp_per_s: {1024 / t_yard:.1f}")
        print(f"ratio_compiled_vs_yardstick_3dof: {rates['compiled', 1024] * t_yard / 1024:.2f}")
    sys.stdout.flush()

    from throughput_arms import report as report_arms  # benchmarks/throughput_arms.py: the serial arms

    report_arms((64,) if args.quick else (64, 256), repeats)


if __name__ == "__main__":
    main()

"""The compiled engine: N experiments of one planar chain in numba, on the MuJoCo engine's equations.

The plant is the chain itself in closed form (docs/method.md section 3): with
absolute angles theta and D_ab = H_ab cos(theta_a - theta_b), D_aa = J_a, the
mass matrix is M = T^T D T (T lower-triangular ones; these models have no
armature) and the bias is the closed-form `qfrc_bias`. One step is MuJoCo's
semi-implicit Euler (`mj_step` with integrator Euler) in MuJoCo's order:

1. the torque: the compensation from the current readings (zero-order hold,
   the operations of `dynamics.kernel_columns`), the control delay, the
   actuator noise, then the ctrlrange clamp (`torque_limit`);
2. f = (-damping qdot - bias) + torque (MuJoCo's `qfrc_smooth`);
3. qacc = (M + h damping I)^-1 f: MuJoCo's Euler integrates joint damping
   implicitly (its `eulerdamp` default); without damping qacc = M^-1 f;
4. qdot += h qacc, then q += h qdot.

MuJoCo's warnings (a value that is NaN or beyond 1e10 in qpos, qvel, the
clamped ctrl or the explicit qacc M^-1 f) mark a fall at that step, as in the
MuJoCo engine; so do the fall rule's absolute angles outside the window and a
non-finite rate. Each fall keeps its reason as both MuJoCo paths do
(`batch.FALL_REASONS`: "nonfinite" for a warning or a non-finite rate, which
wins, else "window"). The measurement is `osc_env.plant.measure.Meter` computed inline,
sample by sample (the same floating-point operations and the same 256-step
chunk boundaries as `osc_env.chain.batch`), with the same per-experiment bands
(`ExperimentConfig.bands`: the noise band or the motion floor the push sets,
whichever is larger), and the noise comes from the same seeded
streams, drawn in numpy chunk by chunk, so results agree with
`Experiment.run_batch` up to the round-off of the closed form (frequencies
within about 1e-14 relative; a fall decided by round-off is a knife edge).

Covered: euler (and implicitfast, which for these models is the same
equations: its velocity derivative is the joint damping alone), damping,
torque_limit, angle/rate/torque noise, delay, any fall window, any robot.
Refused with a ValueError: frictionloss > 0 (MuJoCo's constraint solver) and
the rk4 and implicit integrators.

The step runs in `osc_env.chain.kernel`, generated per number of links and
compiled with numba on the first call for that n on a machine (3 to 15 s of
CPU for n = 1 .. 6); later processes load it from numba's disk cache. A batch
from `PARALLEL_FROM` simulations up is shared among threads, one contiguous
range of blocks each (the kernel releases the GIL).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from typing import TYPE_CHECKING

import mujoco
import numba
import numpy as np

from osc_env.chain import kernel
from osc_env.chain.batch import FALL_REASONS, MIN_BATCH, drift
from osc_env.chain.dynamics import scaled_terms
from osc_env.plant.config import check_compiled
from osc_env.plant.measure import nyquist
from osc_env.plant.protocol import CHUNK, NoiseStreams, sensor_streams, torque_streams
from osc_env.plant.result import ExperimentResult, make_results

if TYPE_CHECKING:
    from osc_env.chain.experiment import Experiment
#: The largest difference between MuJoCo's joint-space inertia and the closed form's (relative to the diagonal,
#: max |dM_ij| / sqrt(M_ii M_jj) at upright) for which the engines are held to agree: their frequencies then
#: differ by about as much (1e-10 gave 1e-10 to 3e-11 over chains of link-length ratios up to 1e4).
MASS_AGREEMENT = 1e-10
PARALLEL_FROM = 8  # fewer simulations run on one thread (thread start-up outweighs the work)
BLOCK = 32  # simulations a thread advances together, step by step (their state fits the L1 cache)


def _draw(streams: NoiseStreams | None, rows: int, live: np.ndarray, empty: tuple[int, ...]) -> np.ndarray:
    """(N, rows, *shape) draws of the live simulations' streams, simulations first; `empty` without the noise."""
    if streams is None:
        return np.zeros(empty)
    return np.ascontiguousarray(np.moveaxis(streams.draw(rows, np.flatnonzero(live)), -1, 0))


def check_reproducible(exp: Experiment) -> None:
    """Refuse, in one ValueError, a chain whose MuJoCo model this engine cannot follow to `MASS_AGREEMENT`.

    MuJoCo forms the joint-space inertia from the bodies' inertias moved to
    their subtrees' centres of mass; with links of very different lengths
    (a 1 km link carrying a 1 mm one) that loses digits of the short link's
    inertia: at lengths [1e3, 1e-3] MuJoCo's M_22 differs by 6e-6 from the
    rod's I + m c^2, which the closed form reproduces to round-off. The
    engines then differ by about as much, so such a chain runs on
    engine='mujoco' only.
    """
    data = mujoco.MjData(exp.model)
    mujoco.mj_forward(exp.model, data)  # upright at rest
    full = np.zeros((exp.n, exp.n))
    mujoco.mj_fullM(exp.model, data, full)
    closed = exp.lumped.mass_matrix_upright()
    scale = np.sqrt(np.diag(closed))
    gap = float(np.max(np.abs(full - closed) / np.outer(scale, scale)))
    if not gap <= MASS_AGREEMENT:
        lengths = exp.params.lengths
        raise ValueError(
            f"the compiled engine cannot follow the MuJoCo engine on a chain of lengths {lengths.tolist()} "
            f"(link-length ratio {lengths.max() / lengths.min():.3g}): MuJoCo's mass matrix differs from the closed "
            f"form by {gap:.2g} relative to its diagonal (at most {MASS_AGREEMENT:g}), its round-off on links of "
            "very different lengths; use engine='mujoco'"
        )


def _threads(nthread: int | None, count: int) -> int:
    """Threads for `count` simulations: `nthread`, with None one below `PARALLEL_FROM` and all CPUs from it, 0 all."""
    cpus = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # all CPUs, or NUMBA_NUM_THREADS
    if nthread is None:
        return 1 if count < PARALLEL_FROM else cpus
    return cpus if nthread == 0 else min(int(nthread), cpus)


def run_checked(
    exp: Experiment, factors: np.ndarray, pushes: np.ndarray, seeds: list[int | None], record: bool, nthread: int | None
) -> list[ExperimentResult]:
    """N experiments of `exp` on the compiled engine, on inputs `PlantExperiment.check_batch` has checked.

    `exp.run_batch` calls it when `exp.config.engine == "compiled"`, and
    `exp.run` with one experiment and one thread; to run a MuJoCo-engine
    experiment here, take `exp.with_engine("compiled")`.

    Args:
        exp: the experiment (its robot, config and default push); its config
            must pass `config.check_compiled`.
        factors: (N, 2n - 1) one factor vector per experiment.
        pushes: (N, n) initial joint velocities.
        seeds: N noise seeds (ints when noise is on).
        record: keep the (steps_run + 1, n) readings in each result.
        nthread: threads; None for all CPUs from `PARALLEL_FROM` simulations
            up and one below; 0 for all CPUs.

    Returns:
        N results, equal to the MuJoCo engine's up to the closed form's
        round-off (see the module docstring).
    """
    cfg, n = exp.config, exp.n
    check_compiled(cfg)
    check_reproducible(exp)
    count = factors.shape[0]

    steps = cfg.steps
    chunk = min(CHUNK, steps)
    lumped = exp.lumped
    gphi, coupling = scaled_terms(lumped, factors)
    ps = np.ascontiguousarray(np.concatenate([gphi.T[:, None], coupling.transpose(2, 0, 1)], axis=1))
    mc = np.ascontiguousarray(np.vstack([lumped.g * lumped.phi, lumped.diag, lumped.coupling]))

    xs = np.zeros((count, n, kernel.N_FIELDS))
    fall = np.zeros(count, dtype=np.int64)
    why = np.zeros(count, dtype=np.int64)  # the fall reason's code (`batch.FALL_REASONS`)
    xs[:, :, kernel.V] = pushes
    sq, sv = cfg.angle_noise, cfg.rate_noise
    sensor, torque = sensor_streams(cfg, seeds, n), torque_streams(cfg, seeds, n)
    xs[:, :, kernel.QR], xs[:, :, kernel.VR] = xs[:, :, kernel.Q], xs[:, :, kernel.V]
    if sensor is not None:  # reading 0
        z0 = _draw(sensor, 1, fall == 0, ())[:, 0]
        xs[:, :, kernel.QR] += sq * z0[:, 0]
        xs[:, :, kernel.VR] += sv * z0[:, 1]
    # The measurement's bands, per experiment: the noise band (reading and process noise) or the motion floor
    # the push sets (`ExperimentConfig.bands`, what `cfg.meter` gives the MuJoCo engine's `Meter`).
    bands = np.ascontiguousarray(
        np.hstack([b[0][:, None] for b in cfg.bands(pushes.T, process=exp.process_noise(factors))])
    )  # (N, 2)
    # A `Meter` counts every sign change (its strict path) when all of its bands are zero. The MuJoCo
    # engine measures a batch of `MIN_BATCH` or more in one Meter and a smaller one experiment by
    # experiment (`Experiment.run`, a Meter each), so the same rule decides here.
    strict = bands == 0.0 if count < MIN_BATCH else np.tile(~bands.any(axis=0), (count, 1))
    # The meters' confirmed sides start as `measure._Crossings` starts them.
    for g in range(2):
        start, side = xs[:, :, kernel.QR + g], kernel.METER + 6 * g + kernel.SIDE
        xs[:, :, side] = np.where(np.abs(start) > bands[:, g, None], np.sign(start), 0.0)
    traj = np.zeros((count if record else 0, steps + 1, 2, n))
    if record:
        traj[:, 0] = xs[:, :, kernel.QR : kernel.VR + 1].transpose(0, 2, 1)
    pending = np.zeros((count, cfg.delay, n))
    limit = math.inf if cfg.torque_limit is None else float(cfg.torque_limit)
    h = exp.model.opt.timestep
    opts = np.array([h, cfg.uniform("damping"), limit, cfg.fall_window, sq, sv, cfg.torque_noise])

    kern = kernel.block_kernel(n)
    threads = _threads(nthread, count)
    block = max(1, min(BLOCK, -(-count // threads)))
    blocks = -(-count // block)
    edges = [min(count, block * (blocks * t // threads)) for t in range(threads + 1)]
    ranges = [(lo, hi) for lo, hi in zip(edges, edges[1:], strict=False) if lo < hi]  # whole blocks per thread
    exits, speeds = drift(pushes, h, cfg.fall_window, steps)
    drifts = np.ascontiguousarray(np.hstack([exits[:, None], speeds]))  # (N, 1 + n): `batch.drift`
    arrays = (opts, xs, fall, why, ps, mc, bands, strict, pending, drifts)
    # Without noise the whole horizon is one call; with noise, one call per drawn chunk.
    span = chunk if (sensor is not None or torque is not None) else steps
    with ThreadPoolExecutor(threads) if threads > 1 else nullcontext() as pool:
        first = 1
        while first <= steps and (fall == 0).any():
            rows = min(span, steps - first + 1)
            alive = fall == 0
            zs = _draw(sensor, rows, alive, (count, 0, 2, n))
            zt = _draw(torque, rows, alive, (count, 0, n))
            clock = np.array([first, rows, steps, chunk, block], dtype=np.int64)
            if pool is None:
                kern(0, count, clock, *arrays, zs, zt, traj)
            else:  # one contiguous range of whole blocks per thread; the kernel releases the GIL
                for task in [pool.submit(kern, lo, hi, clock, *arrays, zs, zt, traj) for lo, hi in ranges]:
                    task.result()
            first += rows

    # `Meter.results`, on (N, n) arrays.
    count_q, count_v = (xs[:, :, kernel.METER + 6 * g + kernel.COUNT].astype(np.int64) for g in range(2))
    events = count_q + count_v
    last = np.maximum(xs[:, :, kernel.METER + kernel.EVENT], xs[:, :, kernel.METER + 6 + kernel.EVENT])
    with np.errstate(invalid="ignore", divide="ignore"):
        freq = np.minimum(np.where(events > 0, np.pi * events / (2.0 * last), 0.0), nyquist(exp.config.timestep))
    measured = (count_q / 2.0, freq, count_q < 2, xs[:, :, kernel.AMP].copy())
    traj_q, traj_v = (traj[:, :, 0], traj[:, :, 1]) if record else (None, None)
    return make_results(measured, factors, pushes, fall, steps, traj_q, traj_v, reasons=[FALL_REASONS[c] for c in why])

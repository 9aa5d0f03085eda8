"""Where benchmark runs execute: this machine (in-process or a spawn pool) or a Ray cluster."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from search.bench.record import RunRow, RunSpec
from search.bench.run import run_one

OnDone = Callable[[RunRow, dict[str, Any]], None]


def run_local(todo: list[RunSpec], workers: int, on_done: OnDone) -> None:
    """Run `todo` here: in-process for one worker, else a pool of `workers` spawned processes."""
    if workers == 1:
        for spec in todo:
            on_done(*run_one(spec, nthread=1))
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    # The workers ignore Ctrl-C (it reaches the whole process group): the driver handles it, once.
    pool = ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx, initializer=_ignore_sigint)
    try:
        pending = {pool.submit(run_one, spec, 1) for spec in todo}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                on_done(*fut.result())
    except BaseException:  # Ctrl-C or a failed write: stop the runs still going, keep what finished
        for proc in list(getattr(pool, "_processes", {}).values()):
            proc.terminate()
        pool.shutdown(wait=True, cancel_futures=True)
        raise
    pool.shutdown(wait=True)


def _ignore_sigint() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


#: Seconds `ray.init` may take to join a cluster before the benchmark gives up.
RAY_INIT_TIMEOUT_S = 60.0


def _init_within(ray: Any, timeout: float, **kwargs: Any) -> None:
    """`ray.init(**kwargs)` in a daemon thread, bounded: Ray waits minutes for an address that answers
    TCP but is not a cluster. A timeout or a failure is a `BenchError` (one line, exit code 2)."""
    import threading

    from search.bench.store import BenchError

    failure: list[BaseException] = []

    def target() -> None:
        try:
            ray.init(**kwargs)
        except BaseException as exc:  # noqa: BLE001  (reported below, in the main thread)
            failure.append(exc)

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    thread.join(timeout)
    if thread.is_alive():
        raise BenchError(f"--ray-address {kwargs.get('address')!r}: no Ray cluster answered within {timeout:g} s")
    if failure:
        message = " ".join(str(failure[0]).split())[:300]
        raise BenchError(f"--ray-address {kwargs.get('address')!r}: ray.init failed: {message}")


def _ray_task(spec: RunSpec) -> tuple[RunRow, dict[str, Any]]:
    return run_one(spec, nthread=1)


def run_ray(todo: list[RunSpec], workers: int, address: str | None, on_done: OnDone, *, quiet: bool = False) -> None:
    """Run `todo` as Ray tasks, at most `workers` at a time, capped at the CPUs the cluster has.

    On the cluster at `address`, or on a local one (Ray counts this machine's
    CPUs). A cap is said in one line on stderr; `quiet` silences Ray's own
    logging (its start-up lines and warnings).
    """
    import logging
    import sys

    import ray

    root = str(Path(__file__).resolve().parents[2])
    level = logging.ERROR if quiet else logging.INFO
    started = False
    saved = {k: os.environ.get(k) for k in ("PYTHONPATH", "RAY_BACKEND_LOG_LEVEL")}
    try:
        if not ray.is_initialized():
            if address:
                import osc_env
                import search

                modules = [str(Path(osc_env.__file__).parent), str(Path(search.__file__).parent)]
                _init_within(
                    ray,
                    RAY_INIT_TIMEOUT_S,
                    address=address,
                    runtime_env={"py_modules": modules},
                    log_to_driver=False,
                    logging_level=level,
                )
            else:
                # Local workers import the project from the same tree as the driver.
                path = saved["PYTHONPATH"]
                os.environ["PYTHONPATH"] = root + (os.pathsep + path if path else "")
                ray.init(include_dashboard=False, log_to_driver=False, logging_level=level)
            started = True
    finally:  # the cluster has taken its copy of the environment
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
    try:
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        if workers > cpus:
            print(f"oscid bench: --workers {workers} capped at the {cpus} CPUs Ray sees", file=sys.stderr)
        task = ray.remote(num_cpus=1)(_ray_task)
        queue = list(todo)
        running = [task.remote(queue.pop(0)) for _ in range(min(workers, cpus, len(queue)))]
        while running:
            done, running = ray.wait(running, num_returns=1)
            on_done(*ray.get(done[0]))
            if queue:
                running.append(task.remote(queue.pop(0)))
    finally:
        if started:
            ray.shutdown()

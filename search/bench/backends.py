"""Where benchmark runs execute: this machine (in-process or a spawn pool) or a Ray cluster."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from search.bench.record import RunRecord, RunSpec
from search.bench.run import run_one

OnDone = Callable[[RunRecord, dict[str, Any]], None]


def run_local(todo: list[RunSpec], workers: int, on_done: OnDone) -> None:
    """Run `todo` here: in-process for one worker, else a pool of `workers` spawned processes."""
    if workers == 1:
        for spec in todo:
            on_done(*run_one(spec, nthread=1))
        return
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=min(workers, len(todo)), mp_context=ctx) as pool:
        pending = {pool.submit(run_one, spec, 1) for spec in todo}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                on_done(*fut.result())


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


def _ray_task(spec: RunSpec) -> tuple[RunRecord, dict[str, Any]]:
    return run_one(spec, nthread=1)


def run_ray(todo: list[RunSpec], workers: int, address: str | None, on_done: OnDone) -> None:
    """Run `todo` as Ray tasks: on the cluster at `address`, or on a local cluster of `workers` CPUs."""
    import ray

    root = str(Path(__file__).resolve().parents[2])
    started = False
    if not ray.is_initialized():
        if address:
            import osc_env
            import search

            modules = [str(Path(osc_env.__file__).parent), str(Path(search.__file__).parent)]
            _init_within(
                ray, RAY_INIT_TIMEOUT_S, address=address, runtime_env={"py_modules": modules}, log_to_driver=False
            )
        else:
            # Local workers import the project from the same tree as the driver.
            path = os.environ.get("PYTHONPATH")
            os.environ["PYTHONPATH"] = root + (os.pathsep + path if path else "")
            try:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
            finally:  # the local cluster has taken its copy of the environment
                if path is None:
                    del os.environ["PYTHONPATH"]
                else:
                    os.environ["PYTHONPATH"] = path
        started = True
    try:
        task = ray.remote(num_cpus=1)(_ray_task)
        refs = [task.remote(spec) for spec in todo]
        while refs:
            done, refs = ray.wait(refs, num_returns=1)
            on_done(*ray.get(done[0]))
    finally:
        if started:
            ray.shutdown()

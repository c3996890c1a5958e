"""Engines that run an experiment's tasks: ``local`` (a process pool) and ``ray``.

Both call the same :func:`execute` in a worker whose numeric libraries run single-threaded
(:func:`init_worker`), so a task's record does not depend on the engine, the number of workers or
the machine's core count (timings aside). Results arrive in completion order through
``on_done(task, record)``; the caller stores them.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from typing import Any

from gcs_loc.errors import InputError
from gcs_loc.experiments.base import RunTask

__all__ = ["execute", "init_worker", "LocalEngine", "RayEngine", "build_engine", "ENGINES"]

ENGINES = ("local", "ray")
OnDone = Callable[[RunTask, dict[str, Any]], None]


def init_worker() -> None:
    """One thread for torch and numba in this worker (determinism, no oversubscription)."""
    import torch

    torch.set_num_threads(1)
    try:
        import numba

        numba.set_num_threads(1)
    except (ImportError, ValueError):  # pragma: no cover - numba is a dependency
        pass


def execute(task: RunTask) -> dict[str, Any]:
    """Run one task in this process (workers call this)."""
    from gcs_loc.experiments.definitions import get_experiment

    return get_experiment(task.experiment).run(task)


def _execute_in_ray(task: RunTask) -> tuple[dict[str, Any], str]:
    """The task's record and the id of the Ray node that ran it."""
    import ray

    init_worker()
    return execute(task), str(ray.get_runtime_context().get_node_id())


class LocalEngine:
    """A :class:`concurrent.futures.ProcessPoolExecutor` (spawned workers).

    Used as a context manager, one pool serves several experiments (warm workers); otherwise
    each :meth:`run` starts and ends its own pool.

    Parameters
    ----------
    workers : int, optional
        Default: one per core.
    """

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        self.workers = int(workers) if workers else (os.cpu_count() or 1)
        self._pool: Any = None

    def _new_pool(self, n: int) -> Any:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("spawn")
        return ProcessPoolExecutor(max_workers=n, mp_context=ctx, initializer=init_worker)

    def __enter__(self) -> LocalEngine:
        self._pool = self._new_pool(self.workers)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def run(self, tasks: Sequence[RunTask], on_done: OnDone) -> None:
        from concurrent.futures import as_completed

        if not tasks:
            return
        own = self._pool is None
        pool = self._new_pool(max(1, min(self.workers, len(tasks)))) if own else self._pool
        try:
            futures = {pool.submit(execute, t): t for t in tasks}
            try:
                for fut in as_completed(futures):
                    on_done(futures[fut], fut.result())
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
        finally:
            if own:
                pool.shutdown(wait=True, cancel_futures=True)


class RayEngine:
    """Ray tasks (one CPU each) on a local Ray started here, or on a cluster at ``address``.

    A Ray already initialised in this process (a test fixture, a notebook) is used as it is and
    left running; one started here is shut down at the end.

    Parameters
    ----------
    workers : int, optional
        CPUs of the local Ray (default: all cores); ignored with ``address``.
    address : str, optional
        ``ray://host:10001`` or ``auto`` for an existing cluster.
    """

    name = "ray"

    def __init__(self, workers: int | None = None, address: str | None = None) -> None:
        self.workers = int(workers) if workers else None
        self.address = address
        #: node id -> tasks it ran, over every :meth:`run` of this engine
        self.tasks_per_node: dict[str, int] = {}

    def run(self, tasks: Sequence[RunTask], on_done: OnDone) -> None:
        try:
            import ray
        except ImportError as exc:
            raise InputError(
                "the ray engine needs the 'ray' package (pip install ray==2.60.0)") from exc
        if not tasks:
            return
        started = False
        if not ray.is_initialized():
            if self.address is not None:
                # a cluster (or ray:// client): its nodes need gcs-loc installed
                ray.init(address=self.address, log_to_driver=False)
            else:
                # a new local instance, never a cluster left running on this machine by
                # ``ray start`` (which a bare ray.init() would join)
                ray.init(address="local", num_cpus=self.workers or (os.cpu_count() or 1),
                         include_dashboard=False, log_to_driver=False)
            started = True
        try:
            remote = ray.remote(num_cpus=1, max_retries=0)(_execute_in_ray)
            refs = {remote.remote(t): t for t in tasks}
            waiting = list(refs)
            while waiting:
                ready, waiting = ray.wait(waiting, num_returns=1)
                for ref in ready:
                    rec, node = ray.get(ref)
                    self.tasks_per_node[node] = self.tasks_per_node.get(node, 0) + 1
                    on_done(refs[ref], rec)
        finally:
            if started:
                ray.shutdown()


def build_engine(name: Any, workers: int | None = None, address: str | None = None):
    """The engine called ``name`` (``local`` | ``ray``); an engine object is returned as is."""
    if hasattr(name, "run") and hasattr(name, "name"):
        return name
    if name == "local":
        if address is not None:
            raise InputError("--address is for the ray engine")
        return LocalEngine(workers)
    if name == "ray":
        return RayEngine(workers, address)
    raise InputError(f"unknown engine {name!r}: choose one of {', '.join(ENGINES)}")

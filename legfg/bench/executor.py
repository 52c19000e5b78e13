"""Where a sweep's tasks run.  One interface, two implementations:

- ``local``: a process pool over this machine's cores (the default; in-process for one
  worker, so a debugger and a profiler see the task);
- ``dask``: a Dask cluster, either a running one (``scheduler="tcp://HOST:PORT"``) or a
  ``distributed.LocalCluster`` of ``workers`` single-threaded processes started here.

A suite hands :meth:`Executor.map_unordered` a picklable function and its task arguments
and gets ``(index, result)`` pairs back as tasks finish; it never knows which executor ran
them.  Tasks should be chunks of many runs so the per-task overhead (pickling, scheduling)
stays small next to the work.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from typing import Any

from legfg.errors import ExecutorError, InvalidParameterError

EXECUTORS = ("local", "dask")


class Executor:
    """Runs independent tasks; a context manager that releases its workers on exit."""

    name = "base"
    workers = 1

    def map_unordered(self, fn: Callable[[Any], Any],
                      tasks: Sequence[Any]) -> Iterator[tuple[int, Any]]:
        """Yield ``(i, fn(tasks[i]))`` for every task, in order of completion."""
        raise NotImplementedError

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalExecutor(Executor):
    """A ``concurrent.futures.ProcessPoolExecutor`` of ``workers`` processes; with one
    worker the tasks run in this process unless ``in_process=False``."""

    name = "local"

    def __init__(self, workers: int | None = None, in_process: bool | None = None):
        self.workers = _positive_workers(workers)
        self.in_process = self.workers == 1 if in_process is None else bool(in_process)
        self._pool = None

    def map_unordered(self, fn, tasks):
        if self.in_process:
            for i, task in enumerate(tasks):
                yield i, fn(task)
            return
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool

        if self._pool is None:
            self._pool = ProcessPoolExecutor(max_workers=self.workers)
        futs = {self._pool.submit(fn, task): i for i, task in enumerate(tasks)}
        try:
            for f in as_completed(futs):
                try:
                    result = f.result()
                except BrokenProcessPool:
                    raise ExecutorError(
                        "a worker process died mid-task (killed, or out of memory); the "
                        "tasks finished before it are stored: run the same command again to "
                        "resume") from None
                yield futs[f], result
        finally:
            for f in futs:
                f.cancel()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


#: Dask settings for the workers of a LocalCluster started here.  Dask's defaults suit
#: long-lived shared clusters, not a benchmark that wants every cycle for its tasks:
#: ``MALLOC_TRIM_THRESHOLD_=65536`` (set before spawning workers) makes glibc hand freed
#: memory back to the OS at once, so every task's large NumPy arrays are page-faulted and
#: zeroed again; the statistical profiler samples every worker's stack every 10 ms.
LOCAL_CLUSTER_CONFIG = {
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,  # glibc's default
    "distributed.worker.profile.enabled": False,
}


class DaskExecutor(Executor):
    """Tasks on a Dask cluster.  With ``scheduler`` it connects to a running cluster (workers
    started by hand, by ``dask-jobqueue`` or any other deployment); without, it starts a
    ``LocalCluster`` of ``workers`` processes with one thread each (the tasks are NumPy and
    GTSAM code that holds the GIL between calls)."""

    name = "dask"

    def __init__(self, workers: int | None = None, scheduler: str | None = None,
                 timeout: float = 10.0):
        try:
            from distributed import Client, LocalCluster
        except ImportError as e:  # pragma: no cover - a dependency of legfg
            raise ExecutorError(f"the dask executor needs dask[distributed] ({e}); "
                                "pip install 'dask[distributed]' or use --executor local") \
                from None
        self._cluster = None
        if scheduler:
            try:
                self._client = Client(scheduler, timeout=timeout)
            except ValueError as e:  # not an address distributed can parse
                raise ExecutorError(
                    f"--scheduler {scheduler!r} is not a Dask scheduler address ({e}); give "
                    "one as tcp://HOST:PORT") from None
            except (OSError, TimeoutError) as e:
                raise ExecutorError(
                    f"cannot reach the Dask scheduler at {scheduler} ({type(e).__name__}); "
                    "start one with `dask scheduler` and workers with `dask worker "
                    f"{scheduler}`, or drop --scheduler to start a local cluster") from None
            self.workers = max(1, len(self._client.scheduler_info().get("workers", {})))
        else:
            import dask

            self.workers = _positive_workers(workers)
            with dask.config.set(LOCAL_CLUSTER_CONFIG):
                self._cluster = LocalCluster(n_workers=self.workers, threads_per_worker=1,
                                             processes=True, dashboard_address=None)
            self._client = Client(self._cluster)

    def map_unordered(self, fn, tasks):
        from distributed import as_completed

        futs = self._client.map(fn, list(tasks), pure=False)
        index = {f.key: i for i, f in enumerate(futs)}
        try:
            for f, result in as_completed(futs, with_results=True):
                yield index[f.key], result
        finally:
            self._client.cancel(futs)

    def close(self) -> None:
        self._client.close()
        if self._cluster is not None:
            self._cluster.close()


def make_executor(name: str = "local", workers: int | None = None,
                  scheduler: str | None = None) -> Executor:
    """The executor called ``name`` ("local" or "dask")."""
    if name not in EXECUTORS:
        raise InvalidParameterError(f"unknown executor {name!r}; use one of {list(EXECUTORS)}",
                                    field="executor")
    if scheduler and name != "dask":
        raise InvalidParameterError("--scheduler needs --executor dask", field="scheduler")
    if name == "local":
        return LocalExecutor(workers)
    return DaskExecutor(workers, scheduler)


def _positive_workers(workers: int | None) -> int:
    if workers is None:
        return max(1, os.cpu_count() or 1)
    if int(workers) < 1:
        raise InvalidParameterError(f"must be >= 1, got {workers}", field="workers")
    return int(workers)

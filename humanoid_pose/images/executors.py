"""Where the extraction stage runs: a process pool here, or a Dask cluster.

An :class:`Executor` runs a picklable :class:`WorkerTask` over a stream of items
and yields the results as they finish, with at most a few items in flight per
worker, so an endless stream costs bounded memory. Each worker builds the task's
state (its estimator) once: :class:`LocalExecutor` per process,
:class:`DaskExecutor` per Dask worker thread.
"""

from __future__ import annotations

import concurrent.futures as cf
import copy
import multiprocessing
import os
import threading
import time
import uuid
from collections.abc import Iterable, Iterator
from typing import Any, Protocol

from humanoid_pose.errors import HumanoidPoseError

__all__ = ["Executor", "WorkerTask", "LocalExecutor", "DaskExecutor"]

_PARENT_POLL = 0.5  # How often pool workers check that their parent lives [s].
_IN_FLIGHT_PER_WORKER = 4  # Futures queued per worker: keeps workers busy, memory bounded.


class WorkerTask(Protocol):
    """Picklable work an executor runs: ``setup()`` once per worker, then calls."""

    def setup(self) -> None:
        """Create the worker's state (e.g. its estimator)."""
        ...

    def __call__(self, item: Any) -> Any:
        """Process one item in the worker."""
        ...

    def teardown(self) -> None:
        """Release the worker's state."""
        ...


class Executor(Protocol):
    """Runs a :class:`WorkerTask` over a stream of items, yielding results as they finish.

    Implementations keep at most ``max_in_flight`` items queued, so an endless
    stream costs bounded memory.
    """

    workers: int

    def map_unordered(
        self, task: WorkerTask, items: Iterable[Any], max_in_flight: int | None = None
    ) -> Iterator[Any]:
        """Yield ``task(item)`` for every item, in completion order."""
        ...


# -- local executor ------------------------------------------------------------------

_WORKER_TASK: WorkerTask | None = None
_WORKER_ERROR: Exception | None = None  # What the task's setup raised in this worker.


def _init_worker(task: WorkerTask) -> None:
    global _WORKER_TASK, _WORKER_ERROR
    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()
    try:
        task.setup()
    except Exception as exc:  # Raised from each call: the caller sees it, not a broken pool.
        _WORKER_ERROR = exc
    _WORKER_TASK = task


def _exit_with_parent(parent: int) -> None:
    # A pool worker whose parent was killed (SIGKILL, OOM) would wait for work forever.
    while os.getppid() == parent:
        time.sleep(_PARENT_POLL)
    os._exit(1)


def _call_worker(item: Any) -> Any:
    if _WORKER_ERROR is not None:
        raise _WORKER_ERROR
    return _WORKER_TASK(item)


class LocalExecutor:
    """A process pool on this machine, one task state (estimator) per process.

    Args:
        workers: Number of worker processes; 0 runs everything in the calling
            process (no pickling, handy for debugging); None uses every core.
        start_method: multiprocessing start method. ``"spawn"`` by default: MediaPipe
            runs threads, and forking a process that holds them is unsafe.
    """

    def __init__(self, workers: int | None = None, *, start_method: str = "spawn") -> None:
        if workers is None:
            workers = os.cpu_count() or 1
        if workers < 0:
            raise ValueError(f"workers must be >= 0. Got {workers}.")
        self.workers = int(workers)
        self.start_method = start_method

    def __repr__(self) -> str:
        return f"LocalExecutor(workers={self.workers})"

    def map_unordered(
        self, task: WorkerTask, items: Iterable[Any], max_in_flight: int | None = None
    ) -> Iterator[Any]:
        if self.workers == 0:
            task.setup()
            try:
                for item in items:
                    yield task(item)
            finally:
                task.teardown()
            return
        limit = max_in_flight or _IN_FLIGHT_PER_WORKER * self.workers
        pool = cf.ProcessPoolExecutor(
            self.workers,
            mp_context=multiprocessing.get_context(self.start_method),
            initializer=_init_worker,
            initargs=(task,),
        )
        try:
            pending: set[cf.Future] = set()
            for item in items:
                pending.add(pool.submit(_call_worker, item))
                if len(pending) >= limit:
                    done, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                    for fut in done:
                        yield fut.result()
            for fut in cf.as_completed(pending):
                yield fut.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)


# -- Dask executor -------------------------------------------------------------------

_DASK_STATE: dict[tuple[str, int], WorkerTask] = {}
_DASK_LOCK = threading.Lock()


def _dask_call(token: str, task: WorkerTask, item: Any) -> Any:
    # One task state per worker thread (estimators are not thread-safe), made on its
    # first item of this run.
    key = (token, threading.get_ident())
    state = _DASK_STATE.get(key)
    if state is None:
        state = copy.copy(task)
        state.setup()
        with _DASK_LOCK:
            for old in [k for k in _DASK_STATE if k[0] != token]:  # Earlier runs' estimators.
                _DASK_STATE.pop(old).teardown()
            _DASK_STATE[key] = state
    return state(item)


class DaskExecutor:
    """Runs the extraction on a Dask cluster (``pip install 'humanoid-pose[distributed]'``).

    Each Dask worker process builds one task state (estimator) on its first item
    and keeps it. Records travel to the workers pickled, so their loaders must
    work there (paths on a shared filesystem, URLs); results come back to the
    caller, which alone writes the pose database.

    Args:
        address_or_client: A scheduler address (``"tcp://host:8786"``) or a
            ``distributed.Client``.
        timeout: How long to wait for the scheduler in [s].

    Raises:
        HumanoidPoseError: When dask.distributed is not installed.
        OSError: When no scheduler answers at the address in time.
    """

    def __init__(self, address_or_client: Any, *, timeout: float = 30.0) -> None:
        try:  # An optional extra, imported only by a Dask run.
            import distributed
        except ImportError as exc:
            raise HumanoidPoseError(
                "DaskExecutor needs dask.distributed: pip install 'humanoid-pose[distributed]'."
            ) from exc
        self._distributed = distributed
        if isinstance(address_or_client, distributed.Client):
            self.client = address_or_client
            self._owns_client = False
        else:
            self.client = distributed.Client(address_or_client, timeout=timeout)
            self._owns_client = True

    @property
    def workers(self) -> int:
        return max(1, sum(self.client.nthreads().values()))

    def __repr__(self) -> str:
        return f"DaskExecutor({self.client.scheduler.address!r}, workers={self.workers})"

    def close(self) -> None:
        """Close the client if this executor opened it."""
        if self._owns_client:
            self.client.close()

    def map_unordered(
        self, task: WorkerTask, items: Iterable[Any], max_in_flight: int | None = None
    ) -> Iterator[Any]:
        limit = max_in_flight or _IN_FLIGHT_PER_WORKER * self.workers
        token = uuid.uuid4().hex
        [task_future] = self.client.scatter([task], broadcast=True)
        pending = set()
        try:
            for item in items:
                pending.add(self.client.submit(_dask_call, token, task_future, item, pure=False))
                if len(pending) >= limit:
                    done, pending = self._distributed.wait(pending, return_when="FIRST_COMPLETED")
                    for fut in done:
                        yield fut.result()
            for fut in self._distributed.as_completed(pending):
                yield fut.result()
        finally:
            for fut in pending:
                fut.cancel()

"""Where the export's batches run: a pool of spawned processes, or this process for one worker.

A job's result is the same wherever it runs, and the results come back in the jobs' order, so
the file the export writes is the same byte for byte whatever the number of workers.
"""

import collections
import concurrent.futures
import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

R = TypeVar("R")


def _ready() -> None:
    """A worker's first job: it has imported this module."""


def _one_thread_each() -> None:
    """A worker's libraries on one thread each: the workers share the cores already."""
    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[name] = "1"
    import cv2

    cv2.setNumThreads(1)


class BatchPool:
    """``workers`` spawned processes (started at once, so they import while the plans are made),
    or this process for one worker; a context manager.

    At most two jobs per worker are in flight, so memory stays bounded.
    """

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._pool: concurrent.futures.ProcessPoolExecutor | None = None
        if self.workers > 1:
            self._pool = concurrent.futures.ProcessPoolExecutor(
                self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=_one_thread_each,
            )
            for _ in range(self.workers):
                self._pool.submit(_ready)

    def __enter__(self) -> "BatchPool":
        return self

    def __exit__(self, *exc: object) -> None:
        if self._pool is not None:
            self._pool.shutdown(cancel_futures=True)

    def submit(self, function: Callable[..., R], *args: Any) -> concurrent.futures.Future[R]:
        """``function(*args)`` on a worker (for one worker: here, now)."""
        if self._pool is not None:
            return self._pool.submit(function, *args)
        future: concurrent.futures.Future[R] = concurrent.futures.Future()
        try:
            future.set_result(function(*args))
        except Exception as err:  # raised by result(), as a worker's would be
            future.set_exception(err)
        return future

    def map_in_order(
        self, function: Callable[..., R], jobs: Iterable[tuple[Any, ...]]
    ) -> Iterator[R]:
        """``function(*job)`` of each job, in the jobs' order."""
        if self._pool is None:
            for job in jobs:
                yield function(*job)
            return
        pending: collections.deque[concurrent.futures.Future[R]] = collections.deque()
        try:
            for job in jobs:
                pending.append(self._pool.submit(function, *job))
                if len(pending) >= 2 * self.workers:
                    yield pending.popleft().result()
            while pending:
                yield pending.popleft().result()
        finally:
            for future in pending:
                future.cancel()

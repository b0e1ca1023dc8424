"""A bounded worker pool: at most ``concurrency`` registrations run (threads), at most ``queue_size`` wait;
one more is refused at once (:class:`Overloaded` -> 503 + Retry-After), one that takes longer than its
timeout is answered 504 (:class:`TimedOut`; a job still waiting is cancelled, a running one finishes and only
then frees its slot, so the bound holds)."""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TypeVar

T = TypeVar("T")


class Overloaded(Exception):
    """All workers busy and the queue full."""


class TimedOut(Exception):
    """The job did not finish within its timeout."""


class WorkerPool:
    def __init__(self, concurrency: int, queue_size: int) -> None:
        self.concurrency = int(concurrency)
        self.capacity = int(concurrency) + int(queue_size)
        self._executor = ThreadPoolExecutor(max_workers=self.concurrency, thread_name_prefix="grip-worker")
        self._lock = threading.Lock()
        self._admitted = 0  # running + waiting
        self._running = 0

    @property
    def in_flight(self) -> int:
        """Jobs running now."""
        return self._running

    @property
    def full(self) -> bool:
        """No room for one more job now (checked again, atomically, by :meth:`run`)."""
        with self._lock:
            return self._admitted >= self.capacity

    @property
    def queue_depth(self) -> int:
        """Jobs admitted and waiting for a worker."""
        with self._lock:
            return self._admitted - self._running

    def _release(self, _: Future) -> None:
        with self._lock:
            self._admitted -= 1

    def _call(self, fn: Callable[[], T]) -> T:
        with self._lock:
            self._running += 1
        try:
            return fn()
        finally:
            with self._lock:
                self._running -= 1

    async def run(self, fn: Callable[[], T], timeout_s: float) -> T:
        """``fn()`` on a worker thread; Overloaded when full, TimedOut after ``timeout_s``."""
        with self._lock:
            if self._admitted >= self.capacity:
                raise Overloaded
            self._admitted += 1
        try:
            future = self._executor.submit(self._call, fn)
        except BaseException:
            with self._lock:
                self._admitted -= 1
            raise
        future.add_done_callback(self._release)
        try:
            return await asyncio.wait_for(asyncio.wrap_future(future), timeout_s)
        except asyncio.TimeoutError:
            future.cancel()  # only a job that has not started yet
            raise TimedOut from None

    def shutdown(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)

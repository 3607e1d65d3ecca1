"""Worker threads the service owns: daemon threads taking work in order.

A :class:`~concurrent.futures.ThreadPoolExecutor` is joined at the interpreter's exit: a
hash at ``nice`` 19 on a loaded machine held the exit of a stopped service for seconds,
and a database read that does not answer would hold it for good. Nobody wants a stopping
service's password checks or STOP's gave-up reads (their transactions end as at a
crash: rolled back), so these threads are daemons, and the exit does not wait for them.
"""

from __future__ import annotations

import contextlib
import os
import queue
import sys
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

from agent.errors import ServiceStoppingError

__all__ = ["LOWEST_PRIORITY", "Workers", "lowest_priority"]

T = TypeVar("T")
LOWEST_PRIORITY = 19  # the password threads' nice value (Linux: per thread)


def lowest_priority() -> None:
    """The calling thread to the lowest CPU priority (Linux, where ``setpriority`` of a
    thread id is that thread's alone; elsewhere it would be the whole process's: left)."""
    if sys.platform == "linux":
        with contextlib.suppress(OSError):  # a sandbox may refuse it: hashing still works
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), LOWEST_PRIORITY)


class Workers:
    """Daemon threads taking work in order (at the lowest priority when ``lowest``).

    Parameters
    ----------
    workers
        How many threads.
    name
        Their names' stem.
    lowest
        Run at ``nice`` :data:`LOWEST_PRIORITY` (the password checks: never ahead of a
        running test's scans).
    """

    def __init__(self, workers: int, name: str, *, lowest: bool = False) -> None:
        self._lowest = lowest
        self._name = name
        self._closed = False
        self._work: queue.SimpleQueue[tuple[Future[Any], Callable[[], Any]] | None] = (
            queue.SimpleQueue()
        )
        self._threads = [
            threading.Thread(target=self._serve, name=f"{name}_{k}", daemon=True)
            for k in range(workers)
        ]
        for thread in self._threads:
            thread.start()

    def _serve(self) -> None:
        if self._lowest:
            lowest_priority()
        while (item := self._work.get()) is not None:
            future, work = item
            if not future.set_running_or_notify_cancel():
                continue  # cancelled while it waited
            try:
                future.set_result(work())
            except BaseException as exc:  # handed to the caller, as an executor does
                future.set_exception(exc)

    def submit(self, work: Callable[[], T]) -> Future[T]:
        """``work()`` in the next free thread; its future (failed at once with
        :class:`~agent.errors.ServiceStoppingError` after :meth:`shutdown`: no thread is
        left to run it, and it would never end)."""
        future: Future[T] = Future()
        if self._closed:
            future.set_exception(
                ServiceStoppingError(f"the {self._name} threads are closed: the service stopped")
            )
            return future
        self._work.put((future, work))
        return future

    def shutdown(self) -> None:
        """Waiting work cancelled, each thread ended after what it runs (not waited for);
        no work taken after it."""
        self._closed = True
        while True:
            try:
                item = self._work.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                item[0].cancel()
        for _ in self._threads:
            self._work.put(None)

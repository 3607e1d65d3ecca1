"""The service's heap kept out of the cyclic garbage collector's way.

A started service holds some 780,000 objects of its own and its libraries (numpy, scipy,
asyncua, SQLAlchemy, FastAPI): one full collection of them takes 0.4 s on the 2-core
test machine, during which the event loop answers nothing, a STOP included. And at the
process's exit the interpreter collects them again while it tears its modules down, for
seconds after the service has stopped (``bench/signin_flood_bench.py``, ``sigterm``).

Both are avoided the way CPython documents for long-lived servers (:func:`gc.freeze`):
once started, what is alive is moved to the collector's permanent generation (never
traversed again; it lives as long as the service anyway), and at the exit everything is
left to the operating system.
"""

from __future__ import annotations

import gc
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["left_to_exit", "settled_heap"]


@contextmanager
def settled_heap() -> Iterator[None]:
    """For the ``with`` block: the garbage of the start collected once, then the live
    heap frozen (full collections traverse only what was made since); unfrozen after
    (a test process goes on as before)."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def left_to_exit() -> None:
    """The process is about to exit: nothing more is collected, the interpreter's final
    collections skip the heap (its memory goes back with the process)."""
    gc.freeze()

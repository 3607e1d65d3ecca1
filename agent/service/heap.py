"""The service's heap kept out of the cyclic garbage collector's way.

A started service holds some 780,000 objects of its own and its libraries (numpy, scipy,
asyncua, SQLAlchemy, FastAPI): one full collection of them takes 0.4 s on the 2-core
test machine, during which the event loop answers nothing, a STOP included. And at the
process's exit the interpreter collects them again while it tears its modules down, for
seconds after the service has stopped (``bench/signin_flood_bench.py``, ``sigterm``).

Both are avoided the way CPython documents for long-lived servers (:func:`gc.freeze`):
once started, what is alive is moved to the collector's permanent generation (never
traversed again; it lives as long as the service anyway), and at the exit of a stopped
service everything is left to the operating system.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import NoReturn

__all__ = ["exit_stopped", "settled_heap"]


@contextmanager
def settled_heap() -> Iterator[None]:
    """For the ``with`` block: the garbage of the start collected once, then the live
    heap frozen (full collections traverse only what was made since); unfrozen after
    (a test process goes on as before).

    A process that froze its heap before (the test workers, between their tests:
    ``tests/conftest.py``) keeps it as it is: it settles its heap itself, and an
    unfreeze here would undo that for all its long-lived objects.
    """
    if gc.get_freeze_count():
        yield
        return
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def exit_stopped() -> NoReturn:
    """End the process of a service that has stopped (every run ended, the database
    closed): its output flushed, exit status 0, without the interpreter's teardown.

    That teardown deallocates the whole heap module by module (numpy, scipy, pyarrow,
    asyncua...) and took from 0.1 s to over 4 s on a loaded 2-core machine after the
    service had stopped (``bench/signin_flood_bench.py``, ``sigterm``); its memory goes
    back with the process anyway, and nothing is left for it to write.
    """
    gc.freeze()  # no collection of it either, while the output is flushed
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):  # closed or gone: nothing to flush
            stream.flush()
    os._exit(0)
